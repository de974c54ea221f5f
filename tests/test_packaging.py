"""The built wheel is usable on its own: it carries the model, and the package finds it there."""

import shutil
import subprocess
import sys
import zipfile
from dataclasses import dataclass
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parent.parent


def _source_tree(tmp_path: Path) -> Path:
    """Return a copy of the tracked sources: a build/ left in the checkout by an earlier build
    would otherwise put files into the wheel that the tree no longer has."""
    src = tmp_path / "src"
    listed = subprocess.run(
        ["git", "-C", str(ROOT), "ls-files", "-z"], capture_output=True, check=False
    )
    if listed.returncode != 0:  # not a checkout: everything but the usual build leftovers
        shutil.copytree(
            ROOT, src, ignore=shutil.ignore_patterns("build", ".venv", "runs", "*.egg-info")
        )
        return src
    for name in filter(None, listed.stdout.decode().split("\0")):
        if (ROOT / name).is_file():
            (src / name).parent.mkdir(parents=True, exist_ok=True)
            shutil.copy2(ROOT / name, src / name)
    return src


def _text(zf: zipfile.ZipFile, name: str) -> str:
    return zf.read(name).decode("utf-8", errors="replace")


@dataclass(frozen=True)
class Wheel:
    """A real build of the wheel, unpacked into ``site`` (nothing of the source tree beside it)."""

    path: Path
    names: set[str]
    sources: dict[str, str]
    site: Path


@pytest.fixture(scope="module")
def wheel(tmp_path_factory) -> Wheel:
    # pip's isolated build, as `pip install .` does it, from a copy of the tracked sources.
    tmp = tmp_path_factory.mktemp("wheel")
    dist = tmp / "dist"
    subprocess.run(
        [sys.executable, "-m", "pip", "wheel", "--no-deps", "-q", "-w", str(dist)]
        + [str(_source_tree(tmp))],
        check=True,
        capture_output=True,
    )
    (path,) = dist.glob("trms_sim-*.whl")
    site = tmp / "site"
    with zipfile.ZipFile(path) as zf:
        names = set(zf.namelist())
        zf.extractall(site)
        sources = {n: _text(zf, n) for n in names if n.endswith(".py")}
    return Wheel(path, names, sources, site)


def test_a_wheel_install_finds_the_model_inside_the_package(wheel, installed):
    names, sources = wheel.names, wheel.sources
    shipped = {p.relative_to(ROOT / "models").as_posix() for p in (ROOT / "models").glob("*.xml")}
    assert {f"trms_sim/models/{name}" for name in shipped} <= names
    # PEP 561 markers: type checkers trust the annotations of the installed packages.
    assert {"trms_sim/py.typed", "controllers/py.typed"} <= names
    # The document generators stay out: tools/ (the reproduction page, the marker-block writer,
    # the schema, model, rig and robustness tables), and nothing of them inside the package.
    assert not any(n.startswith("tools/") for n in names)
    generators = ("trms_sim/reproduction", "trms_sim/docgen", "trms_sim/generate_")
    assert not [n for n in names if n.startswith(generators)]
    assert not [n for n, text in sources.items() if "def schema_markdown" in text]
    # Installed (not editable, outside the checkout), the package loads its model from there:
    # the fresh venv's probe (one process for every fact of the installed package).
    package = installed.venv.site / "trms_sim"
    facts = installed.facts
    assert Path(facts["package"]) == package / "__init__.py"
    assert Path(facts["model"]) == Path(facts["model_default"]) == package / "models" / "trms.xml"
    assert facts["nq"] == 2  # the two hinges: the real model was loaded


def test_a_wheel_ships_the_experiments_and_runs_one_by_name(wheel, installed):
    import json

    src = ROOT / "experiments"
    shipped = {p.relative_to(src).as_posix() for p in src.rglob("*.toml")}
    assert shipped and {f"trms_sim/experiments/{n}" for n in shipped} <= wheel.names
    # The installed package's `trms list` and `trms run` by name (the fresh venv's runs: the
    # same commands that a run from the unpacked wheel made, now from a real install).
    site = installed.venv.site
    assert installed.listing.returncode == 0, installed.listing.stderr
    doc = json.loads(installed.listing.stdout, parse_constant=_no_constants)
    by_name = {e["name"]: e for e in doc["experiments"]}
    assert {Path(n).stem for n in shipped if "/" not in n} == set(by_name)
    assert Path(by_name["paper_step"]["path"]).is_relative_to(site)
    # By name, from the package: no experiments/ folder is anywhere near the working directory.
    ran = installed.ran
    assert ran.returncode == 0, ran.stderr
    (run,) = json.loads(ran.stdout, parse_constant=_no_constants)["runs"]
    assert run["experiment"] == "paper_step" and Path(run["config"]).is_relative_to(site)
    metrics = json.loads((installed.runs / "paper_step" / "metrics.json").read_text())
    assert sorted(metrics["controllers"]) == ["dob_mpc", "impc"]
    assert metrics["provenance"]["git"] == {"commit": "not a checkout", "dirty": None}
    unknown = installed.unknown
    assert unknown.returncode == 2 and "paper_step" in unknown.stderr
    assert len(unknown.stderr.strip().splitlines()) == 1


def test_the_wheels_console_script_is_the_fast_entry_and_prints_the_version(wheel, tmp_path):
    (entry_points,) = [n for n in wheel.names if n.endswith(".dist-info/entry_points.txt")]
    with zipfile.ZipFile(wheel.path) as zf:
        text = _text(zf, entry_points)
    assert "trms = trms_sim.console:main" in text.splitlines()
    out = subprocess.run(
        [sys.executable, "-c", "from trms_sim.console import main; main(['--version'])"],
        check=True,
        capture_output=True,
        text=True,
        cwd=tmp_path,
        env={"PYTHONPATH": str(wheel.site), "PATH": "/usr/bin:/bin"},
    )
    from trms_sim import __version__

    assert out.stdout.strip() == f"trms-sim {__version__}"


def _no_constants(name: str) -> None:
    raise ValueError(f"not strict JSON: {name}")


# ------------------------------------------------------------------ a fresh virtual environment
LOCK = ROOT / "requirements.lock"

# Run in the fresh environment, from a folder outside the checkout: where the package, its data
# and the console script came from, and a python-control export of the installed model.
_INSTALLED_PROBE = """
import json, sys
import control
import numpy as np
import trms_sim, trms_sim.assets as a
import trms_sim.envs
import gymnasium as gym
from trms_sim.model import OPERATING_POINT, nominal_model
from trms_sim.plant import Plant

p = Plant.load()
nom = nominal_model(Ts=0.002)
sys_c, sys_d = nom.to_statespace(), nom.to_statespace(discrete=True)
euler = control.sample_system(sys_c, 0.002, method="euler")
lin = Plant().linearize(OPERATING_POINT, [0.0, 0.0]).to_statespace()
env = gym.make("trms_sim/TRMS-v0")
obs, _ = env.reset(seed=0)
print(json.dumps({
    "sys_path": sys.path,
    "package": trms_sim.__file__,
    "models_dir": str(a.MODELS_DIR),
    "experiments_dir": str(a.EXPERIMENTS_DIR),
    "model": str(a.model_path("trms")),
    "model_default": str(a.model_path()),
    "nq": p.model.nq,
    "env_config": str(trms_sim.envs.DEFAULT_CONFIG),
    "env_obs": len(obs),
    "states": list(lin.state_labels),
    "inputs": list(lin.input_labels),
    "lin_A": lin.A.tolist(),
    "lin_B": lin.B.tolist(),
    "euler_err": max(float(np.max(np.abs(euler.A - sys_d.A))),
                     float(np.max(np.abs(euler.B - sys_d.B)))),
    "dt": float(sys_d.dt),
}))
"""


def _lock_as_constraints(path: Path) -> Path:
    """Write the lock's pins (``name==version ; marker``, no hashes) as a constraints file."""
    pins = []
    for line in LOCK.read_text().splitlines():
        if line and not line[0].isspace() and not line.startswith("#") and "==" in line:
            pins.append(line.rstrip(" \\"))
    path.write_text("\n".join(pins) + "\n")
    return path


@dataclass(frozen=True)
class Venv:
    """A fresh virtual environment outside the source tree with the wheel installed in it."""

    root: Path
    python: Path
    site: Path
    install_log: str

    def run(self, *args: str, cwd: Path) -> subprocess.CompletedProcess:
        """Run a command of the venv (``trms``, ``python``) with nothing of the checkout."""
        env = {
            "PATH": f"{self.root / 'bin'}:/usr/bin:/bin",
            "MUJOCO_GL": "egl",
            "HOME": str(cwd),  # matplotlib's and Rerun's caches go here, not the user's
        }
        return subprocess.run(
            [str(self.root / "bin" / args[0]), *args[1:]],
            capture_output=True,
            text=True,
            cwd=cwd,
            env=env,
            timeout=600,  # only a hang takes that long
        )


@pytest.fixture(scope="module")
def venv(wheel, tmp_path_factory) -> Venv:
    # The wheel with the gym and control extras, every dependency at its locked version (the
    # lock as constraints; pip's cache makes it a local install), nothing of the checkout.
    # --no-compile: pip's byte-compilation of every installed module (scipy's and the other
    # dependencies' tests included) is no part of what is checked here, and cost 54 s of CPU
    # against 18 s without; the runs below compile only what they import.
    tmp = tmp_path_factory.mktemp("venv")
    root = tmp / "venv"
    subprocess.run([sys.executable, "-m", "venv", "--without-pip", str(root)], check=True)
    python = root / "bin" / "python"
    constraints = _lock_as_constraints(tmp / "constraints.txt")
    installed = subprocess.run(
        [sys.executable, "-m", "pip", "--python", str(python), "install", "--quiet", "--no-compile"]
        + ["--constraint", str(constraints), f"{wheel.path}[gym,control]"],
        capture_output=True,
        text=True,
        cwd=tmp,
    )
    assert installed.returncode == 0, installed.stderr
    check = subprocess.run(
        [sys.executable, "-m", "pip", "--python", str(python), "check"],
        capture_output=True,
        text=True,
    )
    assert check.returncode == 0, check.stdout
    (site,) = (root / "lib").glob("python3*/site-packages")
    return Venv(root, python, site, installed.stdout + installed.stderr)


@dataclass(frozen=True)
class Installed:
    """What the fresh venv's package did, run once for every test of the module."""

    venv: Venv
    work: Path
    facts: dict
    listing: subprocess.CompletedProcess
    runs: Path
    ran: subprocess.CompletedProcess
    unknown: subprocess.CompletedProcess


@pytest.fixture(scope="module")
def installed(venv, tmp_path_factory) -> Installed:
    # Each command of the installed package runs once (each start imports the whole stack,
    # seconds of CPU); the tests read what it printed and wrote.
    import json

    work = tmp_path_factory.mktemp("work")  # outside the checkout: nothing of it is near
    probe = venv.run("python", "-c", _INSTALLED_PROBE, cwd=work)
    assert probe.returncode == 0, probe.stderr
    facts = json.loads(probe.stdout, parse_constant=_no_constants)
    listing = venv.run("trms", "list", "--json", cwd=work)
    # trms run on a shipped experiment, by name, recording on (the default).
    runs = work / "runs"
    ran = venv.run(
        "trms", "run", "paper_step", "--duration", "0.5", "--out", str(runs), "--json", cwd=work
    )
    unknown = venv.run("trms", "run", "no_such_experiment", cwd=work)
    return Installed(venv, work, facts, listing, runs, ran, unknown)


def test_the_wheel_in_a_fresh_venv_runs_records_lists_and_exports_from_site_packages(
    installed,
):
    import json

    import numpy as np

    from trms_sim.model import OPERATING_POINT
    from trms_sim.plant import Plant
    from trms_sim.recording import read_recording
    from trms_sim.trajectory import Trajectory

    venv, work = installed.venv, installed.work
    assert not work.resolve().is_relative_to(ROOT)
    # Everything came from the installed package: code, models, experiments, the env's config.
    facts = installed.facts
    assert not [p for p in facts["sys_path"] if p and Path(p).resolve().is_relative_to(ROOT)]
    package = venv.site / "trms_sim"
    assert Path(facts["package"]) == package / "__init__.py"
    assert Path(facts["models_dir"]) == package / "models"
    assert Path(facts["experiments_dir"]) == package / "experiments"
    assert Path(facts["model"]) == package / "models" / "trms.xml"
    assert Path(facts["env_config"]) == package / "experiments" / "paper_step.toml"
    assert facts["env_obs"] > 0
    # python-control: the names docs/integrations.md promises; the installed model's Jacobian
    # at the operating point equals the checkout's (same MJCF, same code: round-off only); the
    # discrete form equals python-control's own forward-Euler sampling of the continuous one.
    assert facts["states"] == ["x1", "x2", "x3", "x4"] and facts["inputs"] == ["u1", "u2"]
    here = Plant().linearize(OPERATING_POINT, np.zeros(2))
    np.testing.assert_allclose(facts["lin_A"], here.A, rtol=1e-12, atol=1e-12)
    np.testing.assert_allclose(facts["lin_B"], here.B, rtol=1e-12, atol=1e-12)
    assert facts["euler_err"] < 1e-15 and facts["dt"] == 0.002

    # trms list: the experiments of the installed package, by name.
    listing = installed.listing
    assert listing.returncode == 0, listing.stderr
    experiments = json.loads(listing.stdout, parse_constant=_no_constants)["experiments"]
    shipped = sorted(p.stem for p in (ROOT / "experiments").glob("*.toml"))
    assert sorted(e["name"] for e in experiments) == shipped
    assert all(Path(e["path"]).is_relative_to(package / "experiments") for e in experiments)

    # trms run on a shipped experiment, by name, recording on (the default).
    ran = installed.ran
    assert ran.returncode == 0, ran.stderr
    folder = installed.runs / "paper_step"
    metrics = json.loads((folder / "metrics.json").read_text(), parse_constant=_no_constants)
    assert sorted(metrics["controllers"]) == ["dob_mpc", "impc"]
    for name in ("dob_mpc", "impc"):
        rrd = folder / f"{name}.rrd"
        assert rrd.stat().st_size > 0
        # The recording, read back here, holds the run the .npz holds (two formats, one run).
        traj = Trajectory.load(folder / f"{name}.npz")
        assert traj.t[-1] == pytest.approx(0.5, abs=0.01)
        t, x1 = read_recording(rrd)["plant/state/x1"]
        np.testing.assert_array_equal(x1, traj.x[:, 0])
        np.testing.assert_allclose(t, traj.t, atol=1e-9)
