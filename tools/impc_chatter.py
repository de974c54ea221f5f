"""Why the plant-mode IMPC's input chatters on the rig: measurements for docs/impc.md.

On ``rig_step`` (whole, 40 s) the IMPC designed on the rig (``nominal = "plant"``) runs at
its defaults, at its rig tune's weights (``docs/data/tuned_rig.json``), and at its defaults
with the encoders changed: without quantisation (``encoder_counts_per_rev = 0``), and with
white Gaussian noise of the quantisation's own standard deviation (2π/2048/√12) in its
place; then with heavier input-increment weights R (100 V⁻², the end of the tune's box, and
10⁴ V⁻²), with the observer's predictor form, and at a 10 ms period. Per run: the RMSE and
its ratio to holding still, the input's total variation per second [V/s], the median |Δu|
between updates [V], the share of updates whose Δu reverses the previous one's sign (white
noise on u gives 2/3, a smooth input near 0, a period-2 limit cycle 1) and the share of
updates at a ±2.5 V limit. Writes the block
``impc-rig-chatter`` of docs/impc.md::

    python -m tools.impc_chatter
"""

from __future__ import annotations

import json
import math
import sys
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np

from tools.docgen import markdown_table, replace_block

if TYPE_CHECKING:
    from trms_sim.config import Experiment
    from trms_sim.trajectory import Trajectory

ROOT = Path(__file__).resolve().parents[1]
SCENARIO = "rig_step"
DOC = ROOT / "docs" / "impc.md"
BLOCK = "impc-rig-chatter"
COMMAND = "python -m tools.impc_chatter"
TUNED = ROOT / "docs" / "data" / "tuned_rig.json"
ENCODER_STD_RAD = 2.0 * math.pi / 2048 / math.sqrt(12.0)
"""The 2048-count encoders' quantisation noise, as a standard deviation [rad]."""
U_LIMIT_V = 2.5
"""The rig's control-voltage range, ±2.5 V."""


def _tuned_parameters() -> dict[str, Any]:
    tunes = json.loads(TUNED.read_text())["tunes"]
    (params,) = [t["parameters"] for t in tunes.values() if t["controller"] == "impc"]
    return dict(params)


def variants() -> list[tuple[str, dict[str, Any], list[str]]]:
    """Return the runs: (name, the IMPC's parameters, the scenario's overrides)."""
    ideal = ["plant.rig.encoder_counts_per_rev=0"]
    noise = [f"plant.measurement.{x}.noise_std={ENCODER_STD_RAD!r}" for x in ("x1", "x2")]
    plant = {"nominal": "plant"}
    return [
        ("defaults (R = 1 V⁻²)", plant, []),
        ("tuned (`impc_plant_rig`)", _tuned_parameters(), []),
        ("defaults, encoders not quantised", plant, ideal),
        ("defaults, Gaussian noise of the quantisation's std instead", plant, ideal + noise),
        ("R = 100 V⁻² (the tune box's end)", {**plant, "plant_r_weights": [100.0, 100.0]}, []),
        ("R = 10⁴ V⁻²", {**plant, "plant_r_weights": [1e4, 1e4]}, []),
        ("defaults, observer_form = predictor", {**plant, "observer_form": "predictor"}, []),
        (
            "defaults at a 10 ms period (N = 300: the same 3 s)",
            {**plant, "control_period_s": 0.01, "plant_horizon_steps": 300},
            [],
        ),
    ]


def input_statistics(u: np.ndarray, every: int, dt: float) -> dict[str, np.ndarray]:
    """Return the input's chatter statistics per input from the physics-rate ``u`` [V].

    Args:
        u: the applied input, one row per physics step [V].
        every: physics steps per controller update (the input is held in between).
        dt: the physics step [s].

    Returns:
        ``tv_per_s`` Σ|Δu| over the run's length [V/s]; ``median_du`` the median |Δu| between
        updates [V]; ``reversals`` the share of updates whose Δu has the opposite sign of the
        previous update's [1]; ``at_limit`` the share of updates at ±:data:`U_LIMIT_V` [1].
    """
    uk = u[::every]
    du = np.diff(uk, axis=0)
    return {
        "tv_per_s": np.abs(np.diff(u, axis=0)).sum(axis=0) / (len(u) * dt),
        "median_du": np.median(np.abs(du), axis=0),
        "reversals": np.mean(du[1:] * du[:-1] < 0, axis=0),
        "at_limit": np.mean(np.abs(uk) >= U_LIMIT_V - 1e-9, axis=0),
    }


def run(
    params: Mapping[str, Any], overrides: Sequence[str], duration_s: float | None = None
) -> tuple[Experiment, Trajectory, int]:
    """Run the IMPC with ``params`` on the rig step [``duration_s`` s; None: the file's].

    Returns:
        (experiment, trajectory, physics steps per controller update).
    """
    from trms_sim.config import ControllerConfig, load_experiment
    from trms_sim.experiment import run_controller

    over = list(overrides) + ([] if duration_s is None else [f"run.duration_s={duration_s}"])
    exp, _ = load_experiment(ROOT / "experiments" / f"{SCENARIO}.toml", over)
    cc = ControllerConfig(type="impc", parameters=dict(params))
    traj = run_controller(exp, cc, base_dir=ROOT)
    period = float(traj.meta["controller_update_period_s"])
    return exp, traj, int(round(period / traj.dt))


def _pair(v: np.ndarray, fmt: str) -> str:
    return ", ".join(fmt.format(x) for x in v)


def table() -> str:
    """Run every variant; return the block's Markdown."""
    head = ["run", "status", "RMSE x1, x2 [rad]", "ratio to holding still",
            "total variation u1, u2 [V/s]", "median \\|Δu\\| per update [V]",
            "Δu sign reversals [1]", "updates at ±2.5 V [1]"]  # fmt: skip
    rows = []
    for name, params, over in variants():
        exp, traj, every = run(params, over)
        rmse = np.sqrt(np.mean((traj.r - traj.x[:, :2]) ** 2, axis=0))
        hold = np.sqrt(np.mean((traj.r - np.asarray(exp.plant.initial_angles_rad)) ** 2, axis=0))
        s = input_statistics(traj.u_applied, every, traj.dt)
        rows.append([name, traj.status, _pair(rmse, "{:.4f}"), _pair(rmse / hold, "{:.3f}"),
                     _pair(s["tv_per_s"], "{:.1f}"), _pair(s["median_du"], "{:.2f}"),
                     _pair(s["reversals"], "{:.2f}"), _pair(s["at_limit"], "{:.2f}")])  # fmt: skip
        print(name, rows[-1][1:], flush=True)
    return (
        markdown_table(head, rows)
        + f"\n\n`{SCENARIO}`, whole (40 s); updates every 50 ms (the last row: 10 ms). The "
        "Gaussian noise has the quantisation's std, 2π/2048/√12 = "
        f"{ENCODER_STD_RAD * 1e3:.3f} mrad."
    )


def main() -> int:
    """Write the block of :data:`DOC`."""
    replace_block(DOC, BLOCK, table(), COMMAND)
    print(f"wrote the {BLOCK} block of {DOC.relative_to(ROOT)}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
