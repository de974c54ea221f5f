"""The rotor-lag study: how the controllers that fly the real rig fare as its motors get slower.

``python -m tools.rotor_lag_study`` runs ``experiments/sweeps/rotor_lag.toml`` through the
sweep machinery (:mod:`trms_sim.sweep`, a local Dask cluster, resumable under
``runs/rotor_lag``), and a probe of the paper's controllers on ``models/trms.xml`` with a pure
first-order thrust lag (MuJoCo's ``filterexact`` actuator dynamics). It writes the figure
``docs/img/rotor_lag/rmse_vs_lag.png`` and the blocks ``rotor-lag-results`` and
``thrust-lag-probe`` of ``docs/sweeps.md``.

The sweep scales both motor time constants of the real rig (``trms_rig``, the Feedback 33-220
at its own scale) by ``plant.rig.rotor_inertia_factor`` (f), from 0.1 to 5 (1 is
the rig as identified), on both rig scenarios, with the three controllers that fly it: the
IMPC and the DOB-MPC designed on the rig's own linearisation (``nominal = "plant"``) and the
LQI. Each is designed on the experiment's own model (:func:`trms_sim.design.design_model`),
which carries f, so the design always knows the lag it faces: the study asks how much motor
lag a design that models it can carry at its control period, not how a wrong model fails
(the paper-form controllers, which model no rotor at all, diverge on the rig at f = 1: see
``docs/reproduction.md``).

The sweep starts at f = 0.1: at f = 0.03 the design model has no steady state at the design
point within 1e-9 rad/s² (``trms_sim.design.TrimError``, residual 8e-4 rad/s²), so no
plant-mode controller can be designed there; a limit of the trim search, not a result.

"Tracks" (:func:`tracks`): the run ends ``ok`` and the RMSE of each angle is at most
:data:`TRACKING_FRACTION` of the RMS error of holding the initial angles (doing nothing) on
that scenario, the reproduction's :data:`tools.reproduction.rules.TRACKING_BOUND`. The tables
also give what the lag costs: each RMSE over the same controller's at f = 1.

Options: ``--workers N`` (default 2), ``--out DIR`` (default ``runs``), ``--write-sweep``
(rewrite the sweep file from :func:`sweep_text` and stop), ``--check-sweep`` (exit 1 if the
file differs from it), ``--skip-probe``.
"""

from __future__ import annotations

import argparse
import math
import re
import sys
import tempfile
from collections.abc import Sequence
from concurrent.futures import ProcessPoolExecutor
from pathlib import Path
from typing import Any

import numpy as np

from tools.docgen import markdown_table, replace_block
from tools.reproduction.rules import TRACKING_BOUND

__all__ = [
    "SWEEP",
    "FACTORS",
    "TRACKING_FRACTION",
    "hold_error_rms",
    "tracks",
    "PROBE_TAUS_S",
    "rig_time_constants",
    "sweep_text",
    "main",
]

ROOT = Path(__file__).resolve().parent.parent
SWEEP = ROOT / "experiments" / "sweeps" / "rotor_lag.toml"
DOC = ROOT / "docs" / "sweeps.md"
IMG = ROOT / "docs" / "img" / "rotor_lag"
COMMAND = "python -m tools.rotor_lag_study"

FACTORS = (0.1, 0.3, 1.0, 1.5, 2.0, 3.0, 5.0)
"""The rotor_inertia_factor values f: every motor time constant of the rig times f [1]."""

TRACKING_FRACTION = TRACKING_BOUND
"""A run tracks when each angle's RMSE is at most this fraction of the RMS error of holding
the initial angles over the scenario (:func:`hold_error_rms`): the reproduction's bound."""

PROBE_TAUS_S = (0.01, 0.03, 0.05, 0.07, 0.1, 0.2, 0.3)
"""The pure thrust lags τ [s] (both rotors) of the filterexact probe on models/trms.xml."""

SCENARIOS = ("rig_step", "rig_circle")
CONTROLLERS = (
    ("impc_plant", "IMPC (nominal = plant)"),
    ("dob_mpc_plant", "DOB-MPC (nominal = plant)"),
    ("lqi", "LQI"),
)
CONTROLLER_TABLES = (
    '{type = "impc", label = "impc_plant", parameters = {nominal = "plant"}}',
    '{type = "dob_mpc", label = "dob_mpc_plant", parameters = {nominal = "plant"}}',
    '{type = "lqi", label = "lqi"}',
)
"""The sweep's controllers: the rig configs' plant-mode MPCs at their shipped weights, and the
LQI at its defaults."""
FACTOR_KEY = "plant.rig.rotor_inertia_factor"


def rig_time_constants(factor: float = 1.0) -> tuple[float, float]:
    """Return the rig's motor time constants (τ1 tail, τ2 main) [s] at the design trim.

    τ_i = −1/A[ω_i, ω_i] of the rig's design model (``experiments/rig_step.toml``, f =
    ``factor``) linearised at the steady state that holds the beam at the controllers'
    default design point (0, 0) (:meth:`trms_sim.design.PlantDesign.trim`).
    """
    from trms_sim.config import load_experiment
    from trms_sim.design import design_model

    path = ROOT / "experiments" / "rig_step.toml"
    exp, _ = load_experiment(path, [f"{FACTOR_KEY}={factor!r}"])
    design = design_model(exp, path.parent)
    x, u = design.trim(np.zeros(2))
    A, _ = design.linearize(x, u)
    return -1.0 / float(A[4, 4]), -1.0 / float(A[5, 5])


def hold_error_rms(experiment: str | Path) -> tuple[float, float]:
    """Return the RMS of r − x(0) per angle over an experiment [rad]: doing nothing's error."""
    from trms_sim.config import load_experiment
    from trms_sim.experiment import build_references

    path = Path(experiment)
    if not path.is_file():
        path = ROOT / "experiments" / f"{experiment}.toml"
    exp, _ = load_experiment(path)
    dt = exp.plant.timestep_s
    t = np.arange(int(round(exp.run.duration_s / dt))) * dt
    e = build_references(exp, path.parent)(t) - np.asarray(exp.plant.initial_angles_rad)
    rms = np.sqrt(np.mean(e**2, axis=0))
    return float(rms[0]), float(rms[1])


def tracks(status: str, rmse: Sequence[float], hold: Sequence[float]) -> bool:
    """Return True when a run ended ok and each RMSE <= TRACKING_FRACTION × hold RMS [rad]."""
    return status == "ok" and all(
        e <= TRACKING_FRACTION * h for e, h in zip(rmse, hold, strict=True)
    )


def sweep_text() -> str:
    """Return the text of experiments/sweeps/rotor_lag.toml, from :data:`FACTORS`."""
    t1, t2 = rig_time_constants()
    lines = [
        "# Generated by `python -m tools.rotor_lag_study --write-sweep`. At f = 1 the rig's",
        f"# motor time constants at the design trim are tail {t1:.4g} s, main {t2:.4g} s.",
        'name = "rotor_lag"',
        "description = \"The real-rig scenarios against the motor time constant: both rotors' "
        "inertia (so their time constants) times f = rotor_inertia_factor, 0.1 to 5 "
        "(1 = the rig as identified), for the controllers that fly the rig: the IMPC and the "
        "DOB-MPC designed on its own linearisation (nominal = plant) and the LQI, each designed "
        "on the experiment's model, so on the f it runs at.\"",
        'base = ["../rig_step.toml", "../rig_circle.toml"]',
        "",
        "[sweep]",
        'mode = "grid"',
        "",
        "[[sweep.vary]]",
        f'key = "{FACTOR_KEY}"',
        "values = [" + ", ".join(repr(f) for f in FACTORS) + "]",
        "",
        "[[sweep.vary]]",
        'key = "controllers"',
        "values = [",
        "  [" + ", ".join(CONTROLLER_TABLES) + "],",
        "]",
    ]
    return "\n".join(lines) + "\n"


# ---------------------------------------------------------------------------- the probe
def _probe_one(args: tuple[str, float | None, str, str]) -> dict[str, Any]:
    """Run one paper scenario on a filterexact lag model (path) with one controller."""
    from trms_sim.config import load_experiment
    from trms_sim.experiment import run_experiment

    model, tau, scenario, ctrl = args
    params = "" if tau is None else f", parameters = {{actuator_time_constant_s = {[tau, tau]}}}"
    exp, data = load_experiment(
        ROOT / "experiments" / f"{scenario}.toml",
        [f'plant.model="{model}"', f'controllers=[{{type = "{ctrl}"{params}}}]'],
    )
    (traj,) = run_experiment(exp, data, None, record=False).trajectories.values()
    e = traj.x[:, :2] - traj.r[:, :2]
    return {
        "status": traj.status,
        "t_end": float(traj.t[-1]) if len(traj.t) else 0.0,
        "rmse": [float(np.sqrt(np.mean(e[:, i] ** 2))) for i in range(2)],
    }


def lag_model_xml(tau_s: tuple[float, float]) -> str:
    """Return models/trms.xml with a filterexact thrust lag τ [s] on each rotor motor."""
    from trms_sim.assets import model_path

    text = model_path("trms").read_text()
    for i, tau in enumerate(tau_s, start=1):
        text, count = re.subn(
            rf'<motor name="rotor{i}" (.*?)/>',
            rf'<general name="rotor{i}" \1 dyntype="filterexact" dynprm="{tau!r}"/>',
            text,
        )
        if count != 1:
            raise RuntimeError(f'models/trms.xml: no <motor name="rotor{i}"> to replace')
    return text


def run_probe(workers: int) -> dict[tuple[float, str, str, bool], dict[str, Any]]:
    """Run both paper scenarios, both controllers, with and without the actuator model."""
    jobs, keys = [], []
    with tempfile.TemporaryDirectory() as tmp:
        for tau in (0.0, *PROBE_TAUS_S):
            if tau == 0.0:
                model = str(ROOT / "models" / "trms.xml")
            else:
                path = Path(tmp) / f"trms_lag_{tau}.xml"
                path.write_text(lag_model_xml((tau, tau)))
                model = str(path)
            for scenario in ("paper_step", "paper_circle"):
                for ctrl in ("impc", "dob_mpc"):
                    for act in (False, True) if tau > 0 else (False,):
                        jobs.append((model, tau if act else None, scenario, ctrl))
                        keys.append((tau, scenario, ctrl, act))
        with ProcessPoolExecutor(max_workers=max(1, workers)) as pool:
            results = list(pool.map(_probe_one, jobs))
    return dict(zip(keys, results, strict=True))


def probe_markdown(res: dict[tuple[float, str, str, bool], dict[str, Any]]) -> str:
    """Return the probe's table: RMSE of (x1, x2) against the lag, and what the lag costs."""
    rows = []
    for scenario in ("paper_step", "paper_circle"):
        for ctrl, name in (("impc", "IMPC"), ("dob_mpc", "DOB-MPC")):
            base = res[(0.0, scenario, ctrl, False)]["rmse"]
            for act in (False, True):
                cells = [scenario, f"{name} {'+ actuator model' if act else '(paper)'}"]
                for tau in PROBE_TAUS_S:
                    r = res[(tau, scenario, ctrl, act)]
                    if r["status"] != "ok":
                        cells.append(f"diverged at {r['t_end']:.2f} s")
                    else:
                        cells.append(
                            f"{r['rmse'][0]:.4f}, {r['rmse'][1]:.4f} "
                            f"(×{r['rmse'][0] / base[0]:.2f}, ×{r['rmse'][1] / base[1]:.2f})"
                        )
                rows.append(cells)
            rows.append([scenario, f"{name}, no lag (trms)", *[f"{base[0]:.4f}, {base[1]:.4f}"] * 1,
                         *[""] * (len(PROBE_TAUS_S) - 1)])  # fmt: skip
    header = ["scenario", "controller", *[f"τ = {t:g} s" for t in PROBE_TAUS_S]]
    text = markdown_table(header, rows)
    return (
        "RMSE of x1, x2 [rad] on `models/trms.xml` with a first-order thrust lag τ on both "
        "rotors (MuJoCo `filterexact`), and in brackets its ratio to the same controller's RMSE "
        "without a lag (last row of each block). The actuator model is set to the plant's τ.\n\n"
        + text
    )


# ---------------------------------------------------------------------------- the sweep
def _rows(sweep: Any, sweep_dir: Path) -> list[dict[str, Any]]:
    from trms_sim.sweep import collect_rows

    return collect_rows(sweep, sweep_dir)


def _verdicts(rows: list[dict[str, Any]]) -> dict[tuple[str, str], list[dict[str, Any]]]:
    """Per (scenario, controller label): the runs by factor, each with 'tracks' and ratios."""
    by: dict[tuple[str, str], list[dict[str, Any]]] = {}
    for row in rows:
        by.setdefault((row["experiment"], row["controller"]), []).append(row)
    for runs in by.values():
        runs.sort(key=lambda r: float(r[FACTOR_KEY]))
    holds = {s: hold_error_rms(s) for s in {sc for sc, _ in by}}
    for (scenario, _label), runs in by.items():
        base = next((r for r in runs if float(r[FACTOR_KEY]) == 1.0), None)
        base_ok = base is not None and base["status"] == "ok"
        for r in runs:
            ok = r["status"] == "ok" and base_ok
            e = [r[f"rmse.x{i}"] for i in (1, 2)]
            r["ratios"] = [
                (e[i - 1] / base[f"rmse.x{i}"]) if ok and base else math.nan for i in (1, 2)
            ]
            r["tracks"] = tracks(r["status"], e, holds[scenario])
    return by


def _describe(r: dict[str, Any]) -> str:
    if r["status"] != "ok":
        err = str(r.get("error") or "")
        m = re.match(r"t = ([0-9.]+) s", err)
        return f"diverged at {m.group(1)} s" if m else r["status"]
    ratios = ""
    if all(math.isfinite(v) for v in r["ratios"]):
        ratios = f" (×{r['ratios'][0]:.2f}, ×{r['ratios'][1]:.2f})"
    return (
        f"{'tracks' if r['tracks'] else 'does not track'}: RMSE {r['rmse.x1']:.3g}, "
        f"{r['rmse.x2']:.3g} rad{ratios}"
    )


def _tracking_range(ok_f: list[float]) -> tuple[float, float] | None:
    """Return the contiguous range of f around the rig's own f = 1 within ``ok_f``, if any."""
    if 1.0 not in ok_f:
        return None
    k = FACTORS.index(1.0)
    a = b = k
    while a > 0 and FACTORS[a - 1] in ok_f:
        a -= 1
    while b < len(FACTORS) - 1 and FACTORS[b + 1] in ok_f:
        b += 1
    return FACTORS[a], FACTORS[b]


def _summary(by: dict[tuple[str, str], list[dict[str, Any]]], label: str, name: str) -> str:
    """Return where one controller tracks on both scenarios, in words."""
    _, t2 = rig_time_constants()
    ok_f = [
        f
        for f in FACTORS
        if all(
            any(float(r[FACTOR_KEY]) == f and r["tracks"] for r in by.get((sc, label), []))
            for sc in SCENARIOS
        )
    ]
    if not ok_f:
        return f"{name}: at no f of the sweep"
    # The contiguous range of f around the rig (f = 1) over which it tracks on both.
    span = _tracking_range(ok_f)
    return f"{name}: on both scenarios at f = {', '.join(f'{f:g}' for f in ok_f)}" + (
        f" (contiguously from f = {span[0]:g} to {span[1]:g}, main rotor τ {span[0] * t2:.3g}–"
        f"{span[1] * t2:.3g} s)"
        if span is not None
        else " (not at the rig's own f = 1)"
    )


def results_markdown(by: dict[tuple[str, str], list[dict[str, Any]]], n_runs: int) -> str:
    """Return the table: each controller's outcome at every f, and its tracking range."""
    t1, t2 = rig_time_constants()
    rows = []
    for scenario in SCENARIOS:
        for label, name in CONTROLLERS:
            runs = by.get((scenario, label), [])
            if not runs:
                continue
            rows.append([scenario, name, *[_describe(r) for r in runs]])
    summary = [_summary(by, label, name) for label, name in CONTROLLERS]
    header = ["scenario", "controller", *[f"f = {f:g} (τ main {f * t2:.3g} s)" for f in FACTORS]]
    return (
        f"`experiments/sweeps/rotor_lag.toml`, {n_runs} runs on the real rig: f scales both "
        f"motor time constants (at the design trim, f = 1: main rotor {t2:.3g} s, tail "
        f"{t1:.3g} s; they scale with f); every controller is designed on the model it runs "
        "on, f included. *Tracks*: the run ends ok and each angle's RMSE is at most "
        f"{TRACKING_FRACTION:g} × the RMS error of holding the initial angles (rig_step: "
        + ", ".join(f"{h:.3g}" for h in hold_error_rms("rig_step"))
        + " rad; rig_circle: "
        + ", ".join(f"{h:.3g}" for h in hold_error_rms("rig_circle"))
        + " rad). In brackets: each RMSE over the same controller's at f = 1 (the rig).\n\n"
        + markdown_table(header, rows)
        + "\n\nWhere each tracks on both scenarios: "
        + "; ".join(summary)
        + ".\n\n![RMSE against the motor time constant](img/rotor_lag/rmse_vs_lag.png)"
    )


def figure(by: dict[tuple[str, str], list[dict[str, Any]]], path: Path) -> None:
    """RMSE of x1 and x2 against the main rotor's τ at the trim, per scenario; × = diverged."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    _, t2 = rig_time_constants()
    fig, axes = plt.subplots(2, 2, figsize=(10, 7), sharex=True)
    colors = {"impc_plant": "tab:blue", "dob_mpc_plant": "tab:red", "lqi": "tab:green"}
    for row, scenario in enumerate(SCENARIOS):
        holds = hold_error_rms(scenario)
        for col in range(2):
            ax = axes[row, col]
            top = TRACKING_FRACTION * holds[col]
            for label, name in CONTROLLERS:
                runs = by.get((scenario, label), [])
                taus = [float(r[FACTOR_KEY]) * t2 for r in runs]
                vals = [r[f"rmse.x{col + 1}"] if r["status"] == "ok" else np.nan for r in runs]
                ax.plot(taus, vals, "-", marker="o", color=colors[label], label=name)
                top = max([top, *[v for v in vals if np.isfinite(v)]])
            for label, _ in CONTROLLERS:
                bad = [float(r[FACTOR_KEY]) * t2 for r in by.get((scenario, label), [])
                       if r["status"] != "ok"]  # fmt: skip
                ax.plot(bad, [top * 1.15] * len(bad), "x", color=colors[label], markersize=9)
            ax.axhline(TRACKING_FRACTION * holds[col], color="0.3", lw=0.8, ls="--")
            ax.axvline(t2, color="0.5", lw=0.8, ls=":")
            ax.set_xscale("log")
            ax.set_yscale("log")
            ax.set_title(f"{scenario}: RMSE x{col + 1} (× = diverged; dashed: tracking bound)")
            ax.set_ylabel("RMSE [rad]")
            if row == 1:
                ax.set_xlabel("main rotor time constant at the trim, f × τ [s] (dotted: the rig)")
            ax.grid(True, which="both", alpha=0.3)
    axes[0, 0].legend(fontsize=8)
    fig.tight_layout()
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=110)
    plt.close(fig)


def main(argv: Sequence[str] | None = None) -> int:
    """Run the study and rewrite the docs; see the module docstring for the options."""
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--workers", type=int, default=2)
    ap.add_argument("--out", type=Path, default=Path("runs"))
    ap.add_argument("--write-sweep", action="store_true")
    ap.add_argument("--check-sweep", action="store_true")
    ap.add_argument("--skip-probe", action="store_true")
    args = ap.parse_args(argv)
    if args.write_sweep:
        SWEEP.write_text(sweep_text())
        return 0
    if SWEEP.read_text() != sweep_text():
        print(f"{SWEEP}: out of date; run {COMMAND} --write-sweep", file=sys.stderr)
        return 1
    if args.check_sweep:
        return 0
    from trms_sim.sweep import load_sweep, run_sweep, start_local_cluster

    sweep = load_sweep(SWEEP)
    if args.workers > 0:
        from distributed import Client

        cluster = start_local_cluster(args.workers)
        with Client(cluster) as client:
            run_sweep(sweep, args.out, client=client)
        cluster.close()
    else:
        run_sweep(sweep, args.out)
    by = _verdicts(_rows(sweep, args.out / sweep.name))
    figure(by, IMG / "rmse_vs_lag.png")
    replace_block(DOC, "rotor-lag-results", results_markdown(by, len(sweep.runs)), COMMAND)
    if not args.skip_probe:
        replace_block(DOC, "thrust-lag-probe", probe_markdown(run_probe(args.workers)), COMMAND)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
