"""The built wheel is usable on its own: it carries the model, and the package finds it there."""

import subprocess
import sys
import zipfile
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent


def test_a_wheel_install_finds_the_model_inside_the_package(tmp_path):
    # A real build of the wheel (pip's isolated build, as `pip install .` does it), unpacked
    # where nothing of the source tree is beside it.
    dist = tmp_path / "dist"
    subprocess.run(
        [sys.executable, "-m", "pip", "wheel", "--no-deps", "-q", "-w", str(dist), str(ROOT)],
        check=True,
        capture_output=True,
    )
    (wheel,) = dist.glob("trms_sim-*.whl")
    site = tmp_path / "site"
    with zipfile.ZipFile(wheel) as zf:
        names = set(zf.namelist())
        zf.extractall(site)
    shipped = {p.relative_to(ROOT / "models").as_posix() for p in (ROOT / "models").glob("*.xml")}
    assert {f"trms_sim/models/{name}" for name in shipped} <= names
    # The unpacked wheel comes first on the path, ahead of the editable install.
    probe = (
        "import trms_sim, trms_sim.assets as a\n"
        "from trms_sim.plant import Plant\n"
        "p = Plant.load()\n"
        "print(trms_sim.__file__)\n"
        "print(a.model_path())\n"
        "print(p.model.nq)\n"
    )
    out = subprocess.run(
        [sys.executable, "-c", probe],
        check=True,
        capture_output=True,
        text=True,
        cwd=tmp_path,
        env={"PYTHONPATH": str(site), "PATH": "/usr/bin:/bin"},
    ).stdout.split()
    assert Path(out[0]).is_relative_to(site)
    assert Path(out[1]) == site / "trms_sim" / "models" / "trms.xml"
    assert out[2] == "2"  # the two hinges: the real model was loaded
