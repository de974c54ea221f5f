"""Failures that used to hang or say nothing, run for real in subprocesses.

* a full disk (a tiny tmpfs in a private mount namespace) and a read-only folder: exit 3 and
  one line naming the path and the OS error, never a traceback, never a hang;
* ``--spawn`` where no viewer can start: one line at once, exit 2 (an option this machine
  cannot honour is refused like bad input: nothing was written or tried);
* Ctrl-C of ``trms sweep``: one line, exit 130, every completed run kept, no table under the
  final name until the sweep is whole, and the same command resumes;
* two ``trms sweep`` on one folder: the second exits 2 naming the first one's pid.

Every subprocess has a generous timeout (a hang fails the test instead of the suite); no
timing is asserted beyond it.
"""

from __future__ import annotations

import glob
import json
import os
import re
import signal
import socket
import subprocess
import sys
from pathlib import Path

import pyarrow.parquet as pq
import pytest

from tests.support.components import require
from tests.support.waiting import HANG_S, wait_until

ROOT = Path(__file__).resolve().parent.parent
TRMS = str(Path(sys.executable).parent / "trms")
STEP = ROOT / "experiments" / "paper_step.toml"
TIMEOUT_S = HANG_S
"""Longest wait for any subprocess here [s]: far above a healthy run, even on a loaded machine."""


def _in_tmpfs(
    size: str, mount: Path, cmd: list[str], options: str = ""
) -> subprocess.CompletedProcess:
    """Run ``cmd`` in a private mount namespace where ``mount`` is a tmpfs of ``size``."""
    script = 'mount -t tmpfs -o "size=$1$2" tmpfs "$3" && shift 3 && exec "$@"'
    return subprocess.run(
        ["unshare", "-m", "sh", "-c", script, "sh", size, options, str(mount), *cmd],
        capture_output=True,
        text=True,
        timeout=TIMEOUT_S,
        cwd=ROOT,
    )


def _one_error_line(res: subprocess.CompletedProcess) -> str:
    assert "Traceback" not in res.stdout + res.stderr, res.stderr
    err = res.stderr.strip()
    assert "\n" not in err, err
    assert err.startswith("error: "), err
    return err


FULL_DISK_RUN = [TRMS, "run", str(STEP), "--set", "run.duration_s=3.0", "-q"]
"""The run the full-disk tests write: both controllers, recorded."""


@pytest.fixture(scope="module")
def full_run_sizes(tmp_path_factory) -> dict[str, int]:
    """The sizes of the files :data:`FULL_DISK_RUN` writes without a limit (one run serves
    every full-disk case: the runs are deterministic and the sizes depend only on the run)."""
    free = tmp_path_factory.mktemp("free")
    res = subprocess.run(
        [*FULL_DISK_RUN, "--out", str(free)],
        capture_output=True,
        text=True,
        timeout=TIMEOUT_S,
        cwd=ROOT,
    )
    assert res.returncode == 0, res.stderr
    return {p.name: p.stat().st_size for p in free.rglob("*") if p.is_file()}


@pytest.mark.system_component("mount_namespace")
@pytest.mark.parametrize(
    "victim",
    # The disk is sized from the same run's files measured without a limit (their sizes move
    # with the libraries' versions): half the first recording, so it does not fit; or every
    # file of the first controller plus half the second's recording, so the failure comes at
    # another moment.
    ["impc.rrd", "dob_mpc.rrd"],
)
def test_a_full_disk_ends_trms_run_at_once_with_the_path_and_the_os_error(
    tmp_path, victim, full_run_sizes
):
    require("mount_namespace")
    mount = tmp_path / "full"
    mount.mkdir()
    cmd, sizes = FULL_DISK_RUN, full_run_sizes
    first_controller = sum(n for name, n in sizes.items() if name.startswith("impc."))
    before = {"impc.rrd": 0, "dob_mpc.rrd": first_controller}[victim]
    size_kib = (before + sizes[victim] // 2) // 1024
    res = _in_tmpfs(f"{size_kib}k", mount, [*cmd, "--out", str(mount)])
    assert res.returncode == 3, res.stderr
    err = _one_error_line(res)
    assert err.endswith(": cannot write: No space left on device"), err
    path = err.removeprefix("error: ").split(": cannot write")[0]
    assert path.startswith(str(mount)) and path.endswith(victim), err


@pytest.mark.system_component("mount_namespace")
def test_a_recorder_on_a_read_only_folder_raises_output_error_before_the_run(tmp_path):
    require("mount_namespace")
    mount = tmp_path / "ro"
    mount.mkdir()
    code = (
        "import sys\n"
        "from trms_sim.errors import OutputError\n"
        "from trms_sim.recording import Recorder\n"
        "try:\n"
        "    Recorder(sys.argv[1] + '/run.rrd', recording_name='ro')\n"
        "except OutputError as exc:\n"
        "    print(exc); sys.exit(3)\n"
    )
    res = _in_tmpfs("1m", mount, [sys.executable, "-c", code, str(mount)], options=",ro")
    assert res.returncode == 3, res.stdout + res.stderr
    assert res.stdout.strip() == f"{mount}/run.rrd: cannot write: Read-only file system"


def test_a_recorder_whose_folder_vanished_raises_output_error_at_close(tmp_path):
    from tests.test_recording import make_traj
    from trms_sim.errors import OutputError
    from trms_sim.recording import Recorder

    folder = tmp_path / "gone"
    path = folder / "run.rrd"
    traj = make_traj()
    rec = Recorder(path, recording_name="gone", min_send_interval_s=0.0)
    rec.start(traj)
    rec.log(traj, 0, 500)
    path.unlink()
    folder.rmdir()
    with pytest.raises(OutputError) as info:
        rec.close()
    assert str(info.value).startswith(f"{path}: cannot write: ")
    assert "removed" in str(info.value)


def _no_display_env(**extra: str) -> dict[str, str]:
    env = {k: v for k, v in os.environ.items() if k not in ("DISPLAY", "WAYLAND_DISPLAY")}
    env.pop("WAYLAND_SOCKET", None)
    env.update(extra)
    return env


def test_spawn_without_a_display_says_so_at_once_and_exits_2(tmp_path):
    # A 60 s run: before, it streamed into gRPC errors for its whole length and exited 0.
    res = subprocess.run(
        [TRMS, "run", str(STEP), "--spawn", "--duration", "60", "--out", str(tmp_path)],
        capture_output=True,
        text=True,
        timeout=TIMEOUT_S,
        env=_no_display_env(),
    )
    assert res.returncode == 2, res.stderr
    err = _one_error_line(res)
    assert "--spawn: the Rerun viewer could not start: no display" in err, err
    assert not list(tmp_path.glob("*/*.rrd"))


def _port_in_use(port: int) -> bool:
    with socket.socket() as s:
        return s.connect_ex(("127.0.0.1", port)) == 0


def test_a_viewer_that_dies_on_start_is_reported_in_one_line(tmp_path):
    from trms_sim.recording import DEFAULT_GRPC_PORT

    if _port_in_use(DEFAULT_GRPC_PORT):
        pytest.skip(f"a viewer already listens on port {DEFAULT_GRPC_PORT}: --spawn would use it")
    # A display that does not exist: the viewer starts and exits at once.
    res = subprocess.run(
        [TRMS, "run", str(STEP), "--spawn", "--duration", "60", "--out", str(tmp_path)],
        capture_output=True,
        text=True,
        timeout=TIMEOUT_S,
        env=_no_display_env(DISPLAY=":97"),
    )
    assert res.returncode == 2, res.stderr
    # The viewer's own log goes to the same stderr; our line is the last and says it all.
    last = res.stderr.strip().splitlines()[-1]
    assert "Traceback" not in res.stderr
    assert last.startswith("error: --spawn: the Rerun viewer could not start: nothing listens")


# ---------------------------------------------------------------------------- sweeps
def _sweep_file(tmp_path: Path, points: int, duration_s: float = 0.4) -> Path:
    path = tmp_path / "study.toml"
    path.write_text(
        f'base = "{STEP}"\nset = ["run.duration_s={duration_s}"]\n[sweep]\nmode = "grid"\n'
        f'[[sweep.vary]]\nkey = "plant.mismatch.mass_factor"\nlow = 0.8\nhigh = 1.2\n'
        f"num = {points}\n"
    )
    return path


def _records(sweep_dir: Path) -> list[str]:
    return sorted(glob.glob(str(sweep_dir / "runs" / "*.json")))


def _ctrl_c_when(cmd: list[str], ready, what: str) -> tuple[int, str, str]:
    """Run ``cmd`` in a session of its own, Ctrl-C it (the whole session) once ``ready()``.

    Returns (exit code, stdout, stderr).
    """
    proc = subprocess.Popen(
        cmd, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, start_new_session=True
    )
    try:
        wait_until(ready, what, alive=lambda: proc.poll() is None)
        os.killpg(proc.pid, signal.SIGINT)
        stdout, stderr = proc.communicate(timeout=TIMEOUT_S)
    finally:
        if proc.poll() is None:
            os.killpg(proc.pid, signal.SIGKILL)
    return proc.returncode, stdout, stderr


def _second_while_first_runs(
    first_cmd: list[str], ready, what: str, second_cmd: list[str]
) -> tuple[subprocess.Popen, subprocess.CompletedProcess, bool]:
    """Start ``first_cmd``; once ``ready()``, run ``second_cmd``; then Ctrl-C the first.

    Returns (the first, finished; the second's result; whether the first was still running
    when the second ended). The first runs in a session of its own, signalled as a whole.
    It is stopped (SIGSTOP) from ``ready()`` until its Ctrl-C is pending: in its own session
    the scheduler may give it a core of its own (autogroups) while the second crawls, and it
    once finished its work just as the Ctrl-C came. Stopped, it holds its state (the lock)
    and costs no CPU however long the second takes.
    """
    first = subprocess.Popen(
        first_cmd, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, start_new_session=True
    )
    try:
        wait_until(ready, what, alive=lambda: first.poll() is None)
        os.killpg(first.pid, signal.SIGSTOP)
        second = subprocess.run(second_cmd, capture_output=True, text=True, timeout=TIMEOUT_S)
        running = first.poll() is None
        if running:
            os.killpg(first.pid, signal.SIGINT)  # pending until it continues
        os.killpg(first.pid, signal.SIGCONT)
        first.communicate(timeout=TIMEOUT_S)
    finally:
        if first.poll() is None:
            os.killpg(first.pid, signal.SIGKILL)
    return first, second, running


def test_ctrl_c_of_a_dask_sweep_keeps_the_runs_done_says_so_and_resumes(tmp_path):
    sweep = _sweep_file(tmp_path, 10)  # 20 runs: 10 points x 2 controllers
    out = tmp_path / "out"
    sweep_dir = out / "study"
    # Run by run (--batch-size 1): in lockstep batches the 20 runs would be two batches of 10,
    # whose records land together, and the sweep could end before the Ctrl-C after the third
    # record (it did so on CI); what this test checks is the interrupt between records.
    cmd = [TRMS, "sweep", str(sweep), "--workers", "2", "--batch-size", "1", "--out", str(out)]
    # A session of its own, signalled as a whole: what Ctrl-C in a terminal does.
    code, stdout, stderr = _ctrl_c_when(
        cmd, lambda: len(_records(sweep_dir)) >= 3, "three run records"
    )
    assert code == 130, stderr
    assert "Traceback" not in stdout + stderr
    line = stderr.strip()
    m = re.fullmatch(
        rf"interrupted: (\d+) of 20 runs done \({re.escape(str(sweep_dir))}\); "
        r"rerun the same command to resume",
        line,
    )
    assert m, line
    kept = _records(sweep_dir)
    assert int(m.group(1)) == len(kept) and 3 <= len(kept) < 20
    for rec in kept:
        assert json.loads(Path(rec).read_text())["status"] == "ok"
    # No table under the final name; the partial one holds exactly the runs done.
    assert not (sweep_dir / "results.parquet").exists()
    assert not (sweep_dir / "results.csv").exists()
    assert len(pq.read_table(sweep_dir / "results.partial.parquet")) == len(kept)
    stamps = {p: os.stat(p).st_mtime_ns for p in kept}

    res = subprocess.run(cmd, capture_output=True, text=True, timeout=TIMEOUT_S)
    assert res.returncode == 0, res.stderr
    assert f"{20 - len(kept)} run(s) now, {len(kept)} already done" in res.stdout
    assert {p: os.stat(p).st_mtime_ns for p in kept} == stamps  # not run again
    assert len(pq.read_table(sweep_dir / "results.parquet")) == 20
    assert not (sweep_dir / "results.partial.parquet").exists()


def test_a_second_sweep_on_the_same_folder_exits_2_naming_the_first(tmp_path):
    # 20 runs of 60 s in one process (an hour or more of work): the first is interrupted once
    # the second has answered, so its length only has to outlast the second's start on any
    # machine, and costs nothing.
    sweep = _sweep_file(tmp_path, 10, duration_s=60.0)
    out = tmp_path / "out"
    owner = out / "study" / ".trms-sweep.owner"
    cmd = [TRMS, "sweep", str(sweep), "--workers", "0", "--out", str(out)]
    first, second, running = _second_while_first_runs(cmd, owner.exists, "the lock", cmd)
    assert running, "the first sweep ended before the second started: make it longer"
    assert second.returncode == 2, second.stderr
    err = _one_error_line(second)
    assert f"another trms sweep (pid {first.pid} on " in err and str(out / "study") in err
    assert first.returncode == 130


# ---------------------------------------------------------------------------- runs
def test_a_second_run_into_the_same_fresh_out_exits_2_naming_the_first(tmp_path):
    # Before: both exited 0 and the second replaced the first's result without a word.
    out = tmp_path / "out"
    owner = out / ".paper_step.trms-run.owner"
    first_cmd = [TRMS, "run", str(STEP), "--duration", "600", "--no-record", "-c", "impc"]
    second_cmd = [TRMS, "run", str(STEP), "--duration", "0.1", "-c", "dob_mpc"]
    first, second, running = _second_while_first_runs(
        [*first_cmd, "--out", str(out)], owner.exists, "the lock", [*second_cmd, "--out", str(out)]
    )
    assert running, "the first run ended before the second started"
    assert second.returncode == 2, second.stderr
    err = _one_error_line(second)
    assert f"{out / 'paper_step'}: another trms run (pid {first.pid} on " in err, err
    assert "wait for it to finish and run again, or give another --out" in err
    assert first.returncode == 130
    # The second wrote nothing; the first's lock files are gone with it.
    assert sorted(p.name for p in out.iterdir()) == []


def test_ctrl_c_of_a_recorded_run_is_one_line_without_a_rerun_warning_after_it(tmp_path):
    # Before: Rerun printed "WARN re_sdk::binary_stream_sink: Dropping data ..." at exit,
    # after the line that said what was interrupted.
    out = tmp_path / "out"
    code, _, stderr = _ctrl_c_when(
        [TRMS, "run", str(STEP), "--duration", "600", "--out", str(out)],
        lambda: bool(glob.glob(str(out / ".paper_step.partial-*" / "impc.rrd"))),
        "the recording",
    )
    assert code == 130, stderr
    assert "WARN" not in stderr and "Dropping data" not in stderr, stderr
    line = stderr.strip()
    assert "\n" not in line, stderr
    assert line.startswith(f"error: {STEP}: interrupted paper_step: impc had reached t = "), line
    assert line.endswith("nothing had finished, nothing was written"), line
    assert not out.exists() or sorted(p.name for p in out.iterdir()) == []
