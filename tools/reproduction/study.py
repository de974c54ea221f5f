"""The fair-comparison study of ``docs/reproduction.md``: equal budgets, matched speed, the rig.

Four sets of weights (and controllers), each judged by the same rules (:mod:`.rules`):

* **at the paper's weights**: Table 1, both controllers (the page's main runs);
* **tuned**: each controller tuned by ``trms tune`` with the same objective, constraints and
  trial budget (``experiments/tune/<controller>_paper.toml``);
* **matched speed**: the DOB-MPC's R chosen so that the slowest pole of each axis of its
  nominal loop equals the IMPC's at the paper's weights (:func:`matched_speed_r`);
* **the real rig**: the paper's controllers as printed (eq. (3), thrust inputs) at the paper's
  weights, which do not fly it, and the controllers that do: the IMPC and the DOB-MPC designed
  on the rig's own linearisation (``nominal = "plant"``) with the LQI beside them as a
  baseline, at the rig's tuned weights from :data:`RIG_TUNED_JSON` (the record of the rig
  tunes, the layout of :data:`TUNED_JSON`), or, for a controller without a feasible rig tune
  there, at the rig configs' shipped weights, which the page then says (:func:`rig_weights`).

The tunes run once: their folders under ``<out>/tune/`` are kept and a re-run resumes them (or
skips them when their budget is spent), and the parameters they found are written to
``docs/data/tuned.json``, from which the closed-loop runs of the page (and the test that the
page is current) are recomputed.
"""

from __future__ import annotations

import csv
import json
import math
import subprocess
import sys
import time
import tomllib
from collections.abc import Callable, Mapping
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from tools.reproduction.analysis import (
    ROOT,
    ScenarioResult,
    dob_mpc_closed_loop_poles,
    impc_closed_loop_poles,
    run_scenario,
)
from tools.reproduction.rules import feasible_objective_stats

__all__ = [
    "TUNE_TRIALS",
    "TUNE_WORKERS",
    "TUNES",
    "TUNED_JSON",
    "PLANTS",
    "RIG_TUNED_JSON",
    "RIG_CONTROLLERS",
    "RigWeights",
    "rig_weights",
    "run_tunes",
    "load_tuned",
    "matched_speed_r",
    "WeightSet",
    "weight_sets",
    "rig_weight_set",
    "run_weight_set",
]

TUNE_TRIALS = 64
"""The trial budget of every tune [trials], the tune files' own: trial 0 is the paper's
weights, then TPE (optuna's 10 random start-up trials, then its model). The four tunes take
about an hour on two cores the first time; `make reproduce` resumes them, and skips a tune
whose budget is spent."""
TUNE_WORKERS = 2
"""Dask workers of every tune (trials are asked in batches of this many)."""
TUNES = {
    ("impc", "ideal"): "impc_paper",
    ("dob_mpc", "ideal"): "dob_mpc_paper",
}
"""The tune file (``experiments/tune/<name>.toml``) of each controller on the paper plant.
The paper-form rig tunes (``impc_rig``, ``dob_mpc_rig``) are no longer run: no trial of either
flies the rig (0 of 64 feasible each); the rig is judged with the plant-mode controllers at the
weights of :data:`RIG_TUNED_JSON`."""
TUNED_JSON = ROOT / "docs" / "data" / "tuned.json"
"""The committed record of the tuned parameters the page was generated with."""
RIG_TUNED_JSON = ROOT / "docs" / "data" / "tuned_rig.json"
"""The record of the rig tunes of the plant-mode controllers (the layout of
:data:`TUNED_JSON`: ``{"tunes": {name: {"controller", "plant": "rig", "parameters", ...}}}``),
written by the rig tuning; the page falls back to the shipped weights without it."""
RIG_CONTROLLERS = ("impc", "dob_mpc", "lqi")
"""The controllers judged on the rig: the plant-mode IMPC and DOB-MPC (the claims' pair) and
the LQI baseline."""
PLANTS = {
    "ideal": ("paper_step", "paper_circle"),
    "rig": ("rig_step", "rig_circle"),
}
"""The (step, circle) experiments of each plant."""
MATCH_RTOL = 1e-3
"""Relative tolerance of the matched slowest pole."""


@dataclass
class RigWeights:
    """One rig controller's weights and where they come from.

    Attributes:
        parameters: the ``[[controllers]]`` parameters (``nominal = "plant"`` for the MPCs).
        tuned: True when they are a rig tune's best feasible trial.
        source: one sentence for the page: the tune and its record, or why the shipped
            weights are used.
        tune: the tune's name in the record, or None.
        record: the tune's entry of the record, or None.
    """

    parameters: dict[str, Any]
    tuned: bool
    source: str
    tune: str | None = None
    record: dict[str, Any] | None = None


def _shipped_parameters(ctrl: str) -> tuple[dict[str, Any], str]:
    """Return the rig configs' parameters of a rig controller, and where they are from."""
    path = ROOT / "experiments" / "rig_step.toml"
    data = tomllib.loads(path.read_text())
    # The rig configs list each rig controller once, labelled by its type.
    for c in data.get("controllers", []):
        if (c.get("label") or c["type"]) == ctrl and c["type"] == ctrl:
            return dict(c.get("parameters") or {}), f"`{ctrl}` of `experiments/rig_step.toml`"
    # Not in the rig configs: the registry defaults (`trms list`).
    return ({"nominal": "plant"} if ctrl != "lqi" else {}), f"the `{ctrl}` registry defaults"


def _plant_mode(ctrl: str, params: Mapping[str, Any] | None) -> bool:
    """Whether a rig tune's parameters are of a controller that flies the rig."""
    if params is None:
        return True  # no feasible trial: which form it was does not matter, none is used
    return ctrl == "lqi" or params.get("nominal") == "plant"


def rig_weights(path: Path = RIG_TUNED_JSON) -> dict[str, RigWeights]:
    """Return the weights of each of :data:`RIG_CONTROLLERS` on the rig, tuned or shipped.

    A controller's weights are the ``parameters`` of the record's tune with that
    ``controller`` and ``plant = "rig"`` in plant mode (``nominal = "plant"``; any LQI);
    without such a tune, or when it had no feasible trial, or without the record at all, they
    are the rig configs' shipped parameters (:func:`_shipped_parameters`), and ``source``
    says so. The MPCs' parameters always carry ``nominal = "plant"``.
    """
    record: dict[str, Any] = {}
    if path.is_file():
        record = dict(json.loads(path.read_text()).get("tunes") or {})
    out: dict[str, RigWeights] = {}
    for ctrl in RIG_CONTROLLERS:
        shipped, where = _shipped_parameters(ctrl)
        names = [
            n
            for n, t in sorted(record.items())
            if t.get("controller") == ctrl
            and t.get("plant") == "rig"
            and _plant_mode(ctrl, t.get("parameters"))
        ]
        found = next((n for n in names if record[n].get("parameters") is not None), None)
        if found is not None:
            params = dict(record[found]["parameters"])
            if ctrl != "lqi":
                params["nominal"] = "plant"
            rel = path.relative_to(ROOT) if path.is_relative_to(ROOT) else path
            out[ctrl] = RigWeights(
                params, True, f"tuned: `{found}` of `{rel.as_posix()}`", found, record[found]
            )
            continue
        if names:
            why = f"its rig tune `{names[0]}` found no feasible trial"
        elif record:
            why = f"`{path.name}` has no plant-mode rig tune of it"
        else:
            why = f"no rig tune record (`{path.name}` is absent)"
        rec = record[names[0]] if names else None
        out[ctrl] = RigWeights(
            shipped,
            False,
            f"**not tuned**: the shipped config weights, {where} ({why})",
            names[0] if names else None,
            rec,
        )
    return out


def _tune_done(tune_dir: Path, trials: int) -> bool:
    summary = tune_dir / "summary.json"
    if not summary.exists():
        return False
    return int(json.loads(summary.read_text()).get("trials", 0)) >= trials


def run_tunes(
    out: Path,
    trials: int = TUNE_TRIALS,
    workers: int = TUNE_WORKERS,
    log: Callable[[str], None] = print,
) -> dict[str, Any]:
    """Run (or resume, or skip when done) every tune of :data:`TUNES` under ``out/tune``.

    Returns:
        The record written to :data:`TUNED_JSON`: per tune, the controller, the plant, the
        tuned ``parameters`` (``best.toml``'s entry; None when no trial was feasible), the best
        and the defaults' objective, the trial counts by status, the summed wall time of the
        trials' runs [s] (this machine, its load), and the budget.
    """
    trms = Path(sys.executable).with_name("trms")
    record: dict[str, Any] = {"trials": trials, "workers": workers, "tunes": {}}
    for (ctrl, plant), name in TUNES.items():
        tune_dir = out / "tune" / name
        t0 = time.perf_counter()
        if not _tune_done(tune_dir, trials):
            cmd = [str(trms), "tune", str(ROOT / "experiments" / "tune" / f"{name}.toml")]
            cmd += ["--trials", str(trials), "--workers", str(workers)]
            cmd += ["--out", str(out / "tune"), "--quiet"]
            if (tune_dir / "study.journal").exists():
                cmd.append("--resume")
            log(f"  tuning {name}: {' '.join(cmd[1:])}")
            # Exit 1 is "no trial was feasible": a result to report, not an error, once the
            # tune wrote its summary (a crash exits 1 too, and writes none).
            rc = subprocess.run(cmd, check=False).returncode
            if rc not in (0, 1) or not (tune_dir / "summary.json").is_file():
                raise RuntimeError(f"{name}: trms tune exited {rc} without its summary.json")
            log(f"  tuned {name} ({time.perf_counter() - t0:.0f} s wall)")
        summary = json.loads((tune_dir / "summary.json").read_text())
        best = tune_dir / "best.toml"
        params = None
        if best.exists():
            params = tomllib.loads(best.read_text())["controllers"][0].get("parameters", {})
        with (tune_dir / "trials.csv").open() as fh:
            rows = list(csv.DictReader(fh))
        # A trial without a wall time (failed early) is NaN in the CSV: it counts 0 s.
        times = (float(r["wall_time_s"] or "nan") for r in rows)
        wall = sum(t for t in times if math.isfinite(t))
        trials_seen = [_trial_facts(r) for r in rows]
        stats = feasible_objective_stats(trials_seen)
        dflt = next(
            (t for t, r in zip(trials_seen, rows, strict=True) if _true(r["defaults"])), None
        )
        record["tunes"][name] = {
            "trials_wall_time_s": wall,
            "controller": ctrl,
            "plant": plant,
            "parameters": params,
            "best_objective": (summary.get("best") or {}).get("objective"),
            "defaults_objective": (summary.get("defaults") or {}).get("objective"),
            "defaults_status": None if dflt is None else _shown_status(dflt),
            "best_trial": (summary.get("best") or {}).get("trial"),
            "status_counts": summary.get("status_counts"),
            "feasible_median_objective": stats["median"],
            "diverged_trials": stats["diverged"],
            "out_of_bound_trials": stats["out_of_bound"],
            "feasible_if": feasible_if(name),
        }
    return record


def _true(v: str | None) -> bool:
    return str(v).strip().lower() in ("true", "1")


def _trial_facts(row: Mapping[str, str]) -> dict[str, Any]:
    """Return a trials.csv row as :func:`feasible_objective_stats` reads it."""
    obj = row.get("objective") or ""
    diverged = any(v == "diverged" for k, v in row.items() if k.endswith("/run_status"))
    return {
        "status": row.get("status"),
        "objective": float(obj) if obj not in ("", "nan") else None,
        "diverged": diverged,
    }


def _shown_status(trial: Mapping[str, Any]) -> str:
    """Return ``ok``, ``diverged``, ``out of bound`` or ``failed`` for the page."""
    if trial["status"] == "ok":
        return "ok"
    if trial["diverged"]:
        return "diverged"
    return "out of bound" if trial["status"] == "infeasible" else str(trial["status"])


def feasible_if(name: str) -> str:
    """Return the tune file's feasibility constraints as one phrase."""
    cfg = tomllib.loads((ROOT / "experiments" / "tune" / f"{name}.toml").read_text())
    c = cfg.get("constraints") or {}
    parts = ["no run diverges"] if c.get("no_divergence", True) else []
    for b in c.get("metric") or []:
        axes = ", ".join(b.get("axes") or ["every axis"])
        where = ", ".join(b.get("experiments") or ["every run"])
        if "max" in b:
            parts.append(f"{b['metric']} ≤ {b['max']:g} on {axes} ({where})")
        if "min" in b:
            parts.append(f"{b['metric']} ≥ {b['min']:g} on {axes} ({where})")
    return "; ".join(parts)


def load_tuned(path: Path = TUNED_JSON) -> dict[str, Any]:
    """Return the committed record of the tuned parameters (see :func:`run_tunes`)."""
    return dict(json.loads(path.read_text()))


def _slowest(ps: list[complex]) -> float:
    return min(-p.real for p in ps)


def matched_speed_r(log: Callable[[str], None] = print) -> dict[str, Any]:
    """Choose the DOB-MPC's R so its slowest nominal pole per axis equals the IMPC's.

    The IMPC stays at the paper's weights. For each axis i, R_ii of the DOB-MPC is found by
    bisection on log R_ii (the slowest |Re s| of G − H K_x falls as R_ii grows) until it
    matches the IMPC's slowest axis-i pole (:func:`impc_closed_loop_poles`) within
    :data:`MATCH_RTOL`; the axes are swept in turn until both hold (they couple weakly).

    Returns:
        ``r_weights`` (the DOB-MPC's matched R [1/N²]), the ``target`` and ``achieved`` slowest
        |Re s| per axis [rad/s].
    """
    from trms_sim.controller import make
    from trms_sim.model import nominal_model

    nom = nominal_model()
    pi = impc_closed_loop_poles(make("impc", nom, {}), nom)
    target = {a: _slowest(pi[a]) for a in (1, 2)}

    def slowest(r: list[float]) -> dict[int, float]:
        pd = dob_mpc_closed_loop_poles(make("dob_mpc", nom, {"r_weights": r}), nom)
        return {a: _slowest(pd[a]) for a in (1, 2)}

    r = [50.0, 10.0]
    for _ in range(3):
        for a in (1, 2):
            lo, hi = math.log(1e-6), math.log(1e4)
            for _ in range(40):
                mid = 0.5 * (lo + hi)
                r[a - 1] = math.exp(mid)
                s = slowest(r)[a]
                if abs(s - target[a]) <= MATCH_RTOL * target[a]:
                    break
                # A smaller R gives a faster loop: too slow → lower R.
                if s < target[a]:
                    hi = mid
                else:
                    lo = mid
        got = slowest(r)
        if all(abs(got[a] - target[a]) <= MATCH_RTOL * target[a] for a in (1, 2)):
            break
    log(f"  matched speed: DOB-MPC R = {r} (slowest poles {got}, IMPC {target})")
    return {"r_weights": r, "target": target, "achieved": got}


@dataclass
class WeightSet:
    """One choice of weights to judge the claims at.

    Attributes:
        key: short name (folder suffix).
        title: how the page names it ("at the paper's weights", "tuned", "matched speed").
        plant: ``ideal`` (the paper's plant) or ``rig``.
        impc: the IMPC's parameters (empty: Table 1), or None when it has none (no feasible
            trial).
        dob_mpc: the DOB-MPC's, likewise.
        form: ``paper`` (eq. (3), the paper's controllers) or ``plant`` (designed on the
            running plant, with the LQI baseline beside them).
        lqi: the LQI's parameters in a ``plant`` set, else None.
        sources: per controller, where its weights come from (:class:`RigWeights`.source).
    """

    key: str
    title: str
    plant: str
    impc: dict[str, Any] | None
    dob_mpc: dict[str, Any] | None
    form: str = "paper"
    lqi: dict[str, Any] | None = None
    sources: dict[str, str] | None = None

    def controllers(self) -> list[dict[str, Any]]:
        """Return the ``[[controllers]]`` tables, labels ``impc``, ``dob_mpc`` (and ``lqi``)."""
        assert self.impc is not None and self.dob_mpc is not None
        out = [
            {"type": "impc", "label": "impc", "parameters": dict(self.impc)},
            {"type": "dob_mpc", "label": "dob_mpc", "parameters": dict(self.dob_mpc)},
        ]
        if self.lqi is not None:
            out.append({"type": "lqi", "label": "lqi", "parameters": dict(self.lqi)})
        return out


def rig_weight_set(rig: Mapping[str, RigWeights]) -> WeightSet:
    """Return the rig's plant-mode weight set: tuned where a rig tune has them, else shipped."""
    tuned = [c for c in RIG_CONTROLLERS if rig[c].tuned]
    if len(tuned) == len(RIG_CONTROLLERS):
        title = "tuned"
    elif not tuned:
        title = "shipped weights (not tuned)"
    else:
        title = "tuned " + ", ".join(tuned) + "; shipped (not tuned) the rest"
    return WeightSet(
        "rig_plant",
        title,
        "rig",
        rig["impc"].parameters,
        rig["dob_mpc"].parameters,
        form="plant",
        lqi=rig["lqi"].parameters,
        sources={c: rig[c].source for c in RIG_CONTROLLERS},
    )


def weight_sets(
    tuned: Mapping[str, Any],
    matched: Mapping[str, Any],
    rig: Mapping[str, RigWeights] | None = None,
) -> list[WeightSet]:
    """Return the weight sets of the study, the paper's weights on the ideal plant excepted.

    ``rig`` is :func:`rig_weights` (read from :data:`RIG_TUNED_JSON` when None).
    """
    t = tuned["tunes"]
    return [
        WeightSet(
            "tuned",
            "tuned",
            "ideal",
            t["impc_paper"]["parameters"],
            t["dob_mpc_paper"]["parameters"],
        ),
        WeightSet(
            "matched", "matched speed", "ideal", {}, {"r_weights": list(matched["r_weights"])}
        ),
        WeightSet("rig_paper", "paper form, at the paper's weights", "rig", {}, {}),
        rig_weight_set(rig_weights() if rig is None else rig),
    ]


def run_weight_set(
    ws: WeightSet, out: Path, log: Callable[[str], None] = print
) -> tuple[ScenarioResult, ScenarioResult] | None:
    """Run the step and the circle of ``ws.plant`` with the controllers at ``ws``'s weights.

    Returns:
        The (step, circle) results, labels ``impc`` and ``dob_mpc`` (and ``lqi``); None when
        a controller has no parameters (its tune found no feasible trial).
    """
    if ws.impc is None or ws.dob_mpc is None:
        return None
    ctrls = ws.controllers()
    step, circle = PLANTS[ws.plant]
    return (
        run_scenario(step, out, controllers=ctrls, name=f"{ws.key}_{step}", log=log),
        run_scenario(circle, out, controllers=ctrls, name=f"{ws.key}_{circle}", log=log),
    )
