"""Regenerate the pictures and tables of docs/model.md: ``python docs/generate_model.py``."""

from __future__ import annotations

import os
from pathlib import Path

os.environ.setdefault("MUJOCO_GL", "egl")

import mujoco  # noqa: E402
import numpy as np  # noqa: E402

from trms_sim.docgen import markdown_table, matrix_markdown, replace_block  # noqa: E402
from trms_sim.model import OPERATING_POINT, f_jacobian, nominal_model  # noqa: E402
from trms_sim.plant import Plant  # noqa: E402

DOCS = Path(__file__).resolve().parent
CMD = "python docs/generate_model.py"


def render(plant: Plant, out: Path) -> list[Path]:
    """Render the rig from each camera at a posed state; return the PNG paths."""
    from PIL import Image

    plant.reset(x0=[0.5, 0.35, 0, 0])
    mujoco.mj_forward(plant.model, plant.data)
    paths = []
    with mujoco.Renderer(plant.model, 480, 640) as r:
        for cam in ("iso", "front"):
            r.update_scene(plant.data, camera=cam)
            p = out / f"rig_{cam}.png"
            Image.fromarray(r.render()).save(p)
            paths.append(p)
    return paths


def main() -> None:
    """Write docs/img/rig_*.png and the linearisation block of docs/model.md."""
    plant = Plant()
    (DOCS / "img").mkdir(exist_ok=True)
    render(plant, DOCS / "img")
    nom = nominal_model()
    A, B = plant.linearize(OPERATING_POINT, np.zeros(2))
    Aa, Ba = f_jacobian(OPERATING_POINT, np.zeros(2))
    rows = []
    for (i, j), name in [((3, 1), "A[4,2] = ∂ẋ4/∂x2"), ((2, 2), "A[3,3]"), ((3, 3), "A[4,4]")]:
        rows.append([name, f"{nom.A[i, j]:.6g}", f"{A[i, j]:.6g}", f"{Aa[i, j]:.6g}"])
    for (i, j), name in [((2, 0), "B[3,1]"), ((3, 1), "B[4,2]")]:
        rows.append([name, f"{nom.B[i, j]:.6g}", f"{B[i, j]:.6g}", f"{Ba[i, j]:.6g}"])
    content = "\n\n".join(
        [
            "At the paper's x_d = (π/2, π/16, 0, 0), u = 0. Paper = eq. (3) as printed; "
            "MuJoCo = `Plant.linearize` (`mjd_transitionFD`); analytic = `f_jacobian`.",
            markdown_table(["entry", "paper nominal", "MuJoCo", "analytic Jacobian"], rows),
            "MuJoCo A at x_d (finite-difference round-off below 1e-8 shown as 0):",
            matrix_markdown(np.where(np.abs(A) < 1e-8, 0.0, A)),
            "MuJoCo B at x_d:",
            matrix_markdown(np.where(np.abs(B) < 1e-8, 0.0, B)),
            "The paper's A[4,2] is the Jacobian at x2 = π/2 (sin x2 = 1), five times the one at "
            "x_d; its B[3,1] drops the cos x2 and uses M l_c² + J for the x1 inertia. The "
            "difference is part of the lumped disturbance that the DOB-MPC's observer estimates "
            "and that the IMPC's integral action must absorb.",
        ]
    )
    replace_block(DOCS / "model.md", "linearisation", content, CMD)


if __name__ == "__main__":
    main()
