"""Snapshot every array of a set of closed-loop runs, and compare two snapshots bit for bit.

A change meant to make the loop, the plant or a controller faster must not change what they
compute. The regression pins (``tests/pins.py``) hold the paper scenarios' RMSE and IAE to
1e-6; this holds every array of every trajectory, and of more runs: every shipped experiment
with both of its controllers, and on the step, rig and gust scenarios also a 3 ms compute
latency and a run length that is not a whole number of chunks; on the noisy-sensor scenario a
5 ms control period. The rig scenarios ship controllers that fly the rig; on both, the
paper's forms of the IMPC and the DOB-MPC (``nominal = "paper"``, eq. (3)) run too (variant
``paper_form``): they diverge there, so the truncation is in it too. Compute times are wall
clock and left out.

Run from the repository root, before and after the change::

    python -m tools.trajectory_snapshot save /tmp/before.npz
    python -m tools.trajectory_snapshot save /tmp/after.npz
    python -m tools.trajectory_snapshot compare /tmp/before.npz /tmp/after.npz

``compare`` prints every array that differs (its largest difference) and exits 1 if any does.
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np

if TYPE_CHECKING:
    from trms_sim.config import Experiment

ROOT = Path(__file__).resolve().parent.parent
FIELDS = (
    "t x r u_cmd u_applied thrust d_true tau_ext y x_hat d_hat cost rotor_speed rotor_angle "
    "motor_voltage prediction_t prediction_u prediction_y ctrl_index"
).split()


def variants(exp: Experiment) -> dict[str, Experiment]:
    """Return the runs of one experiment: itself, and the variants named in the docstring."""
    from trms_sim.config import ControllerConfig

    out = {"base": exp}
    run = exp.run
    if exp.name in ("paper_step", "rig_step", "gust"):
        out["lat3ms"] = exp.model_copy(
            update={"run": run.model_copy(update={"latency": 0.003, "duration_s": 3.0})}
        )
        out["short"] = exp.model_copy(update={"run": run.model_copy(update={"duration_s": 1.2345})})
    if exp.name in ("rig_step", "rig_circle"):
        paper = [ControllerConfig(type="impc"), ControllerConfig(type="dob_mpc")]
        out["paper_form"] = exp.model_copy(update={"controllers": paper})
    if exp.name == "noisy_sensors":
        out["p5"] = exp.model_copy(
            update={"run": run.model_copy(update={"control_period_s": 0.005, "duration_s": 3.0})}
        )
    return out


def save(path: Path) -> None:
    """Run every variant of every shipped experiment and save all their arrays to ``path``."""
    from trms_sim.config import load_experiment
    from trms_sim.experiment import run_controller

    arrays: dict[str, np.ndarray] = {}
    for toml in sorted((ROOT / "experiments").glob("*.toml")):
        exp, _ = load_experiment(toml)
        for name, e in variants(exp).items():
            for cc in e.controllers:
                traj = run_controller(e, cc, base_dir=toml.parent)
                key = f"{exp.name}/{name}/{cc.name}"
                for f in FIELDS:
                    value = getattr(traj, f, None)
                    if value is not None:
                        arrays[f"{key}/{f}"] = np.asarray(value)
                for tel, value in traj.telemetry.items():
                    arrays[f"{key}/tel/{tel}"] = np.asarray(value)
                arrays[f"{key}/status"] = np.array(f"{traj.status}|{traj.failure}")
                print(key, traj.status, traj.n, flush=True)
    # allow_pickle is savez's default; named so that numpy's stubs see no key of arrays can be it.
    np.savez(path, allow_pickle=True, **arrays)


def compare(a_path: Path, b_path: Path) -> int:
    """Print the arrays that differ between two snapshots; return how many do."""
    a, b = np.load(a_path), np.load(b_path)
    keys_a, keys_b = set(a.files), set(b.files)
    bad = len(keys_a ^ keys_b)
    if bad:
        print("in one snapshot only:", sorted(keys_a ^ keys_b))
    for k in sorted(keys_a & keys_b):
        x, y = a[k], b[k]
        if x.dtype.kind in "US":
            same = bool(np.array_equal(x, y))
        else:
            same = x.shape == y.shape and bool(np.array_equal(x, y, equal_nan=True))
        if not same:
            bad += 1
            diff = (
                np.nanmax(np.abs(x - y)) if x.dtype.kind not in "US" and x.shape == y.shape else "-"
            )
            print(f"differs: {k} {x.shape} {y.shape} max |difference| {diff}")
    print(f"{bad} of {len(keys_a | keys_b)} arrays differ")
    return bad


def main(argv: list[str] | None = None) -> int:
    """Run the command line (see the module docstring); return the exit code."""
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    sub = ap.add_subparsers(dest="cmd", required=True)
    sub.add_parser("save").add_argument("path", type=Path)
    cmp = sub.add_parser("compare")
    cmp.add_argument("before", type=Path)
    cmp.add_argument("after", type=Path)
    args = ap.parse_args(argv)
    if args.cmd == "save":
        save(args.path)
        return 0
    return 1 if compare(args.before, args.after) else 0


if __name__ == "__main__":
    sys.exit(main())
