"""Output folders: nothing lands outside --out, nothing is silently replaced, nothing is lost.

Real runs through the real CLI (in-process with typer's runner, or as a subprocess where a
signal must be sent), on small configs so each run takes well under a second of simulated time.
"""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
from typer.testing import CliRunner

from tests.support.waiting import HANG_S, wait_until
from trms_sim.cli import app
from trms_sim.trajectory import Trajectory

ROOT = Path(__file__).resolve().parent.parent
runner = CliRunner()
TRMS = Path(sys.executable).with_name("trms")


def trms(*args: object):
    return runner.invoke(app, [str(a) for a in args], catch_exceptions=False)


def small_config(folder: Path, duration_s: float = 0.3, extra: str = "", name: str = "small"):
    """Write a two-controller experiment (step on x1) and return its path."""
    path = folder / f"{name}.toml"
    path.write_text(
        f"[run]\nduration_s = {duration_s}\n"
        '[references.x1]\ntype = "constant"\nparameters = { value_rad = 0.1 }\n'
        '[[controllers]]\ntype = "dob_mpc"\n[[controllers]]\ntype = "impc"\n' + extra
    )
    return path


def tree(root: Path) -> dict[str, bytes]:
    """Every file under root by relative path, with its bytes."""
    return {
        str(p.relative_to(root)): p.read_bytes() for p in sorted(root.rglob("*")) if p.is_file()
    }


def one_line_error(res, code: int) -> str:
    assert res.exit_code == code, res.output
    lines = [ln for ln in res.output.splitlines() if ln.strip()]
    assert len(lines) == 1, res.output
    assert lines[0].startswith("error: ") and "Traceback" not in res.output
    return lines[0]


# ---------------------------------------------------------------------------- names and labels
NASTY = ["", ".", "..", "../escaped", "../../x", "a/b", "/tmp/abs", ".hidden", "a\\b", "x" * 65]


@pytest.mark.parametrize("nasty", NASTY, ids=repr)
@pytest.mark.parametrize("where", ["name", "label"])
def test_a_nasty_name_or_label_exits_2_and_writes_nothing_anywhere(tmp_path, nasty, where):
    work = tmp_path / "work"
    work.mkdir()
    cfg = small_config(work)
    key = "name" if where == "name" else "controllers.0.label"
    before = tree(tmp_path)
    res = trms("run", cfg, "--out", work / "out", "--set", f"{key}={json.dumps(nasty)}")
    line = one_line_error(res, 2)
    assert (key if where == "name" else "controllers[0].label") in line
    assert "letters, digits" in line  # says what is allowed
    assert tree(tmp_path) == before  # not a byte written, inside --out or outside it
    assert not (work / "out").exists()


def test_a_config_file_whose_stem_is_not_a_safe_name_must_set_a_name(tmp_path):
    cfg = small_config(tmp_path)
    hidden = cfg.rename(tmp_path / ".hidden.toml")
    line = one_line_error(trms("validate", hidden), 2)
    assert "'.hidden' is not a safe experiment name" in line and "set name =" in line
    hidden.write_text('name = "ok"\n' + hidden.read_text())
    assert trms("validate", hidden).exit_code == 0


def test_every_file_a_run_writes_is_inside_its_out_folder(tmp_path):
    work = tmp_path / "work"
    work.mkdir()
    cfg = small_config(work, extra='label = "i-mpc+v2"\n')  # the last controller's label
    out = work / "out"
    before = tree(tmp_path)
    res = trms("run", cfg, "--out", out, "--quiet")
    assert res.exit_code == 0, res.output
    after = tree(tmp_path)
    new = set(after) - set(before)
    assert new and all(Path(tmp_path / p).resolve().is_relative_to(out.resolve()) for p in new)
    assert {p for p in new} == {
        f"work/out/small/{f}"
        for f in (
            "config.toml",
            "metrics.json",
            "dob_mpc.npz",
            "dob_mpc.rrd",
            "i-mpc+v2.npz",
            "i-mpc+v2.rrd",
        )
    }


# ---------------------------------------------------------------------------- partial re-runs
def test_a_partial_rerun_never_replaces_the_full_run_and_replaces_only_itself(tmp_path):
    cfg = small_config(tmp_path)
    out = tmp_path / "runs"
    assert trms("run", cfg, "--out", out, "--quiet", "--no-record").exit_code == 0
    full = tree(out / "small")
    assert sorted(full) == ["config.toml", "dob_mpc.npz", "impc.npz", "metrics.json"]

    # The README's partial line: one controller, a shorter run, another seed.
    partial = ("-c", "dob_mpc", "--duration", "0.2", "--set", "run.seed=3", "--no-record")
    res = trms("run", cfg, "--out", out, *partial)
    assert res.exit_code == 0, res.output
    assert tree(out / "small") == full  # the full run is untouched, byte for byte
    variants = sorted(p.name for p in out.iterdir() if p.name != "small")
    assert len(variants) == 1 and variants[0].startswith("small+")
    variant = out / variants[0]
    assert f"wrote {variant}" in res.output and "left as it was" in res.output
    doc = json.loads((variant / "metrics.json").read_text())
    assert list(doc["controllers"]) == ["dob_mpc"]
    assert doc["controllers"]["dob_mpc"]["duration_s"] == pytest.approx(0.2)

    # The same partial run lands in the same folder (it replaces only itself) ...
    assert trms("run", cfg, "--out", out, *partial, "--quiet").exit_code == 0
    assert sorted(p.name for p in out.iterdir()) == sorted(["small", variants[0]])
    # ... and another one gets its own.
    other = ("-c", "dob_mpc", "--duration", "0.2", "--seed", "4", "--no-record", "--quiet")
    assert trms("run", cfg, "--out", out, *other).exit_code == 0
    assert len(list(out.iterdir())) == 3
    assert tree(out / "small") == full

    # Overrides that change nothing are not a partial run: the full folder is replaced.
    assert (
        trms("run", cfg, "--out", out, "--duration", "0.3", "--quiet", "--no-record").exit_code == 0
    )
    assert len(list(out.iterdir())) == 3


def test_a_named_run_writes_the_folder_its_user_named(tmp_path):
    cfg = small_config(tmp_path)
    out = tmp_path / "runs"
    args = ("--out", out, "-c", "impc", "--duration", "0.1", "--quiet", "--no-record")
    assert trms("run", cfg, *args, "--set", "name=trial_7").exit_code == 0
    assert sorted(p.name for p in out.iterdir()) == ["trial_7"]
    assert 'name = "trial_7"' in (out / "trial_7" / "config.toml").read_text()


def test_the_config_toml_of_a_partial_run_reruns_into_the_same_folder(tmp_path):
    cfg = small_config(tmp_path)
    out = tmp_path / "runs"
    args = ("--out", out, "-c", "dob_mpc", "--duration", "0.2", "--quiet", "--no-record")
    assert trms("run", cfg, *args).exit_code == 0
    (variant,) = out.iterdir()
    first = Trajectory.load(variant / "dob_mpc.npz")
    saved = tmp_path / "saved.toml"
    saved.write_text((variant / "config.toml").read_text())
    assert trms("run", saved, "--out", out, "--quiet", "--no-record").exit_code == 0
    assert [p.name for p in out.iterdir()] == [variant.name]  # a full run of that file
    again = Trajectory.load(variant / "dob_mpc.npz")
    np.testing.assert_array_equal(first.x, again.x)


# ---------------------------------------------------------------------------- leftovers
def dead_pid() -> int:
    proc = subprocess.Popen([sys.executable, "-c", "pass"])
    proc.wait()
    return proc.pid


def test_stale_staging_folders_of_dead_processes_are_cleaned_and_live_ones_kept(tmp_path):
    cfg = small_config(tmp_path)
    out = tmp_path / "runs"
    out.mkdir()
    dead = dead_pid()
    # Alive until the test ends it (it waits on its stdin), however long the run takes.
    live = subprocess.Popen(
        [sys.executable, "-c", "import sys; sys.stdin.read()"], stdin=subprocess.PIPE
    )
    try:
        stale = out / f".small.partial-{dead}"
        stale_old = out / f".gone.old-{dead}"  # killed between the swap's two renames
        live_staging = out / f".small.partial-{live.pid}"
        for d in (stale, stale_old, live_staging):
            d.mkdir()
            (d / "metrics.json").write_text("{}")
        res = trms("run", cfg, "--out", out, "--duration", "0.1", "--quiet", "--no-record")
        assert res.exit_code == 0, res.output
        names = sorted(p.name for p in out.iterdir())
        assert stale.name not in names  # its process is gone: removed
        assert live_staging.exists()  # a running process's staging is never touched
        # The only copy of a replaced result is put back, not deleted.
        assert not stale_old.exists() and (out / "gone" / "metrics.json").read_text() == "{}"
    finally:
        live.kill()
        live.wait()


# ---------------------------------------------------------------------------- output errors
def test_an_out_folder_that_is_a_file_or_under_a_file_exits_3_naming_the_path(tmp_path):
    cfg = small_config(tmp_path)
    blocker = tmp_path / "a_file"
    blocker.write_text("not a folder")
    for out in (blocker, blocker / "sub"):
        res = trms("run", cfg, "--out", out, "--duration", "0.1", "--no-record")
        line = one_line_error(res, 3)
        assert str(blocker) in line and "cannot write" in line
    assert blocker.read_text() == "not a folder"


def test_a_report_out_that_is_a_file_exits_3_naming_the_path(tmp_path):
    cfg = small_config(tmp_path)
    out = tmp_path / "runs"
    assert trms("run", cfg, "--out", out, "--quiet", "--no-record").exit_code == 0
    blocker = tmp_path / "figs"
    blocker.write_text("x")
    line = one_line_error(trms("report", out / "small", "--out", blocker), 3)
    assert str(blocker) in line


@pytest.mark.skipif(os.geteuid() == 0, reason="root ignores permissions; the file cases cover it")
def test_a_read_only_out_folder_exits_3(tmp_path):
    cfg = small_config(tmp_path)
    ro = tmp_path / "ro"
    ro.mkdir()
    ro.chmod(0o500)
    try:
        line = one_line_error(trms("run", cfg, "--out", ro, "--no-record"), 3)
        assert str(ro) in line
    finally:
        ro.chmod(0o700)


# ---------------------------------------------------------------------------- interrupts
RUN_S = 8.0
"""The interrupted experiment's length [s]. The first controller's whole run is paid for; the
second is stopped (SIGSTOP) the moment the test sees it running, so the length need not outlast
the test's wait: 40 s cost about 10 s of CPU per test, nothing of it asserted."""


def run_and_signal(tmp_path: Path, sig: int):
    """Run a 2-controller experiment in a subprocess; signal it inside the second one's run."""
    cfg = small_config(tmp_path, duration_s=RUN_S)
    out = tmp_path / "runs"
    proc = subprocess.Popen(
        [TRMS, "run", cfg, "--out", out, "--quiet"],
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
    )
    # The first controller (dob_mpc) is complete once its .npz is in the staging folder, and
    # the second (impc) is inside its run once its recorder has opened impc.rrd there: both
    # are files the run makes, so the signal lands mid-run however slow the machine is. Once
    # seen, the process is stopped (SIGSTOP) at once and the signal sent while it is stopped:
    # it is delivered, mid-run, when the process continues (SIGCONT), so the second run cannot
    # finish while this test waits for a core.
    wait_until(
        lambda: (
            bool(list(out.glob(".small.partial-*/dob_mpc.npz")))
            and bool(list(out.glob(".small.partial-*/impc.rrd")))
        ),
        "the second controller's run",
        alive=lambda: proc.poll() is None,
    )
    proc.send_signal(signal.SIGSTOP)
    proc.send_signal(sig)
    proc.send_signal(signal.SIGCONT)
    stdout, stderr = proc.communicate(timeout=HANG_S)
    return proc.returncode, stdout, stderr, out


@pytest.mark.parametrize("sig", [signal.SIGINT, signal.SIGTERM], ids=["SIGINT", "SIGTERM"])
def test_an_interrupted_run_says_what_stopped_and_keeps_the_finished_controller(tmp_path, sig):
    code, stdout, stderr, out = run_and_signal(tmp_path, sig)
    assert code == 130, stderr
    lines = [ln for ln in stderr.splitlines() if ln.strip()]
    assert len(lines) == 1 and "Traceback" not in stderr, stderr
    assert "interrupted small: impc had reached t = " in lines[0] and f"of {RUN_S:g} s" in lines[0]
    kept = out / "small+interrupted"
    assert str(kept) in lines[0] and "kept the finished dob_mpc" in lines[0]
    # The finished controller is whole; the interrupted one is left out, never passed off as done.
    files = sorted(p.name for p in kept.iterdir())
    want = ["config.toml", "dob_mpc.npz", "metrics.json"]
    assert files == sorted([*want, "dob_mpc.rrd"])
    doc = json.loads((kept / "metrics.json").read_text())
    assert list(doc["controllers"]) == ["dob_mpc"]
    assert doc["controllers"]["dob_mpc"]["status"] == "ok"
    assert doc["controllers"]["dob_mpc"]["duration_s"] == pytest.approx(RUN_S)
    stopped = doc["interrupted"]
    assert stopped["controller"] == "impc" and 0 <= stopped["t_s"] < RUN_S
    t_said = float(lines[0].split("reached t = ")[1].split(" s")[0])
    assert t_said == pytest.approx(stopped["t_s"], abs=1e-3)
    assert Trajectory.load(kept / "dob_mpc.npz").n == round(RUN_S / 0.001)  # 1 ms steps
    # Its config.toml names both controllers, so running it finishes the job into runs/small.
    assert 'type = "impc"' in (kept / "config.toml").read_text()
    assert sorted(p.name for p in out.iterdir()) == ["small+interrupted"]  # no staging left


@pytest.mark.parametrize("moment", ["_save_npz", "_swap_in"])
def test_a_ctrl_c_after_the_last_run_finished_exits_130_with_every_run_written(
    tmp_path, monkeypatch, moment
):
    # Before: a Ctrl-C that came while the last controller's results were saved, or while
    # the folder was written, was held and then dropped: exit 0 (seen under load, when a run
    # in a session of its own finished just as its Ctrl-C came). The signal is raised at that
    # moment exactly (inside the product's own save of the last run, impc, or its swap of the
    # finished folder into place), not after a wait.
    import trms_sim.experiment as experiment

    real = getattr(experiment, moment)

    def signalled(*args, **kwargs):
        if moment == "_swap_in" or args[-1] == "impc":
            signal.raise_signal(signal.SIGINT)
        return real(*args, **kwargs)

    monkeypatch.setattr(experiment, moment, signalled)
    cfg = small_config(tmp_path, duration_s=0.2)
    out = tmp_path / "runs"
    line = one_line_error(trms("run", cfg, "--out", out, "--no-record", "--quiet"), 130)
    assert line == (
        f"error: {cfg}: interrupted small after every run had finished (dob_mpc, impc); "
        f"kept them in {out / 'small'}"
    )
    # Both runs are whole and in the experiment's folder, as a run without the Ctrl-C writes.
    assert sorted(p.name for p in out.iterdir()) == ["small"]
    assert sorted(tree(out / "small")) == [
        "config.toml", "dob_mpc.npz", "impc.npz", "metrics.json"
    ]  # fmt: skip
    doc = json.loads((out / "small" / "metrics.json").read_text())
    assert "interrupted" not in doc
    for name in ("dob_mpc", "impc"):
        assert doc["controllers"][name]["status"] == "ok"
        assert Trajectory.load(out / "small" / f"{name}.npz").n == 200


# ---------------------------------------------------------------------------- report checks
def test_report_warns_when_a_folder_mixes_runs_of_different_configs(tmp_path):
    cfg = small_config(tmp_path)
    out = tmp_path / "runs"
    assert trms("run", cfg, "--out", out, "--quiet", "--no-record").exit_code == 0
    res = trms("report", out / "small", "--out", tmp_path / "figs")
    assert res.exit_code == 0 and "warning" not in res.output  # one run, one config
    args = ("--out", out, "-c", "impc", "--duration", "0.2", "--quiet", "--no-record")
    assert trms("run", cfg, *args).exit_code == 0
    (variant,) = [p for p in out.iterdir() if p.name != "small"]
    (out / "small" / "impc.npz").write_bytes((variant / "impc.npz").read_bytes())
    res = trms("report", out / "small", "--out", tmp_path / "figs")
    assert res.exit_code == 0, res.output
    warnings = [ln for ln in res.output.splitlines() if ln.startswith("warning:")]
    assert len(warnings) == 1, res.output
    assert str(out / "small" / "impc.npz") in warnings[0]
    assert "run.duration_s: 0.2 vs 0.3" in warnings[0]


def test_report_of_two_folders_with_the_same_name_exits_2(tmp_path):
    cfg = small_config(tmp_path)
    for sub in ("a", "b"):
        res = trms("run", cfg, "--out", tmp_path / sub, "--quiet", "--no-record")
        assert res.exit_code == 0
    res = trms("report", tmp_path / "a" / "small", tmp_path / "b" / "small", "--out", tmp_path)
    line = one_line_error(res, 2)
    assert "both named 'small'" in line
    assert not list(tmp_path.glob("*.png"))  # nothing written


def test_a_file_valid_only_with_its_overrides_runs_as_a_partial_run(tmp_path):
    cfg = tmp_path / "nodur.toml"
    cfg.write_text('[run]\n[[controllers]]\ntype = "dob_mpc"\n')  # no duration_s of its own
    res = trms("run", cfg, "--out", tmp_path / "runs", "--duration", "0.1", "--no-record")
    assert res.exit_code == 0, res.output
    (folder,) = (tmp_path / "runs").iterdir()
    assert folder.name == "nodur"  # nothing was there to protect


def test_report_warns_that_a_folder_holds_an_interrupted_run(tmp_path):
    from trms_sim.config import load_experiment
    from trms_sim.experiment import RunInterrupted, run_experiment

    exp, resolved = load_experiment(small_config(tmp_path, duration_s=0.2))

    def stop_impc(name):
        def progress(done, total):
            if name == "impc":
                raise KeyboardInterrupt

        return progress

    with pytest.raises(RunInterrupted):
        run_experiment(exp, resolved, tmp_path / "runs", record=False, progress_factory=stop_impc)
    kept = tmp_path / "runs" / "small+interrupted"
    res = trms("report", kept, "--out", tmp_path / "figs")
    assert res.exit_code == 0, res.output
    warnings = [ln for ln in res.output.splitlines() if ln.startswith("warning:")]
    assert warnings == [
        f"warning: {kept} is an interrupted run: impc stopped at t = 0.2 s and is left out"
    ]
