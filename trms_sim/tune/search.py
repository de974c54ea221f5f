"""The search: optuna ask-and-tell in batches, each trial's runs as sweep run records, resume.

A trial is one set of controller parameters, run on every base experiment: one run each,
executed as a sweep executes its runs (in this process or as Dask tasks, in lockstep batches
where they fit: :mod:`trms_sim.sweep.batches`) and saved as ``runs/<run_id>.json``, exactly
as a sweep's runs. The run id hashes the resolved config, so
a run already recorded (the defaults' run when a sample repeats it, or every run of a
resumed tune) is never executed twice.

Per batch, as many trials as there are workers are asked, their runs executed in parallel,
and the trials told in trial order, so the search does not depend on which run finished
first. The sampler of each batch is seeded from (seed, number of the batch's first trial):
a tune is deterministic for a given seed and worker count, and a resumed tune takes the
same trials as one that was never interrupted.

The optuna study lives in ``study.journal`` (optuna's journal file storage: no database),
which keeps each sampler's state (CMA-ES's too) across processes.
"""

from __future__ import annotations

import json
import math
import time
from collections.abc import Callable, Mapping
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from trms_sim import __version__
from trms_sim.config import ConfigError
from trms_sim.jsonio import dumps
from trms_sim.provenance import provenance
from trms_sim.sweep import (
    DEFAULT_BATCH_SIZE,
    load_record,
    plan_batches,
    run_tasks,
    save_record,
    worker_threads,
    write_atomic,
)
from trms_sim.tune.spec import METRIC_AXES, Tune, metric_value

__all__ = [
    "STATUSES",
    "TrialOutcome",
    "TuneResult",
    "evaluate_trial",
    "require_optuna",
    "run_tune",
    "trial_specs",
]

STATUSES = ("ok", "infeasible", "failed")
"""Trial outcomes: feasible with an objective; a constraint violated; a run raised, or a
metric of the objective is undefined."""

JOURNAL = "study.journal"
MANIFEST = "tune.json"


def require_optuna() -> Any:
    """Import optuna, or raise ConfigError naming the extra that provides it."""
    try:
        import optuna
    except ImportError:
        raise ConfigError(
            "trms tune needs optuna, from the 'tune' extra: pip install 'trms-sim[tune]'"
        ) from None
    optuna.logging.set_verbosity(optuna.logging.WARNING)
    return optuna


# ---------------------------------------------------------------------------- one trial
def trial_specs(tune: Tune, values: Mapping[str, Any]) -> list[dict[str, Any]]:
    """Return the run specs (:func:`trms_sim.sweep.run_group` input) of one trial, per base."""
    import hashlib

    specs = []
    for base, text in tune.run_configs(dict(values)):
        specs.append(
            {
                "run_id": hashlib.sha256(text.encode()).hexdigest()[:16],
                "sweep": tune.name,
                "experiment": base.name,
                "controller": tune.controller_label,
                "controller_type": tune.controller_type,
                "seed": int((base.data.get("run") or {}).get("seed", 0)),
                "varied": dict(values),
                "config_toml": text,
                "base_dir": str(base.path.parent.resolve()),
                "record": False,
            }
        )
    return specs


@dataclass
class TrialOutcome:
    """What one trial's runs gave.

    Attributes:
        status: ``ok``, ``infeasible`` or ``failed`` (:data:`STATUSES`).
        objective: the weighted sum (None when it cannot be formed).
        violation: total constraint violation (0 when feasible) [1].
        error: why the trial is infeasible or failed, else None.
        terms: each (term, experiment, axis) value, keyed ``exp/metric.axis``.
    """

    status: str
    objective: float | None
    violation: float
    error: str | None
    terms: dict[str, float] = field(default_factory=dict)


def _axes(metric: str, axes: list[str] | None) -> list[str | None]:
    allowed = METRIC_AXES[metric]
    return [None] if allowed is None else list(axes or allowed)


def evaluate_trial(tune: Tune, records: Mapping[str, Mapping[str, Any]]) -> TrialOutcome:
    """Form a trial's objective and check its constraints from its run records.

    Args:
        tune: the tune.
        records: the run record of each base experiment, by experiment name.

    The objective is Σ_terms weight · Σ_(experiments, axes) value, each value from the run's
    ``metrics`` (as in ``metrics.json``). A failed run, or a value that is null (e.g. a step
    overshoot on a sinusoidal reference), fails the trial; a divergence (with
    ``no_divergence``), too many deadline misses or a metric outside its bounds makes it
    infeasible, with the violation summed: 1 per diverged run, the excess share of missed
    deadlines, and each bound's excess relative to the bound (absolute when the bound is 0).
    """
    names = [b.name for b in tune.bases]
    for name in names:
        rec = records[name]
        if rec.get("status") == "failed" or rec.get("metrics") is None:
            return TrialOutcome("failed", None, math.inf, f"{name}: {rec.get('error')}")
    objective = _objective(tune, records, names)
    if isinstance(objective, TrialOutcome):
        return objective
    total, terms = objective
    violation, why = 0.0, []
    for part in (_run_violations(tune, records, names), _bound_violations(tune, records, names)):
        violation += part[0]
        why.extend(part[1])
    status = "infeasible" if violation > 0 else "ok"
    return TrialOutcome(status, total, violation, "; ".join(why) or None, terms)


def _objective(
    tune: Tune, records: Mapping[str, Mapping[str, Any]], names: list[str]
) -> tuple[float, dict[str, float]] | TrialOutcome:
    """Return (the weighted sum, each term's value), or the failed outcome of a term undefined."""
    terms: dict[str, float] = {}
    total = 0.0
    for t in tune.config.objective:
        for e in t.experiments or names:
            for a in _axes(t.metric, t.axes):
                v = metric_value(records[e]["metrics"], t.metric, a)
                key = f"{e}/{t.metric}" + (f".{a}" if a else "")
                if not math.isfinite(v):
                    return TrialOutcome("failed", None, math.inf, f"objective: {key} is {v}")
                terms[key] = v
                total += t.weight * v
    return total, terms


def _run_violations(
    tune: Tune, records: Mapping[str, Mapping[str, Any]], names: list[str]
) -> tuple[float, list[str]]:
    """Return the violation of the per-run constraints (divergence, deadlines), and why."""
    c = tune.config.constraints
    violation, why = 0.0, []
    for name in names:
        rec = records[name]
        if c.no_divergence and rec.get("status") == "diverged":
            violation += 1.0
            why.append(f"{name} diverged ({rec.get('error')})")
        if c.max_deadline_miss_fraction is not None:
            m = rec["metrics"]
            steps = metric_value(m, "control_steps", None)
            share = metric_value(m, "deadline_misses", None) / steps if steps > 0 else 0.0
            if share > c.max_deadline_miss_fraction:
                violation += share - c.max_deadline_miss_fraction
                why.append(
                    f"{name}: {share:.3g} of the control steps missed their deadline "
                    f"(at most {c.max_deadline_miss_fraction:g})"
                )
    return violation, why


def _bound_violations(
    tune: Tune, records: Mapping[str, Mapping[str, Any]], names: list[str]
) -> tuple[float, list[str]]:
    """Return the violation of the metric bounds (``[[constraints.metric]]``), and why."""
    violation, why = 0.0, []
    for b in tune.config.constraints.metric:
        for e in b.experiments or names:
            for a in _axes(b.metric, b.axes):
                v = metric_value(records[e]["metrics"], b.metric, a)
                key = f"{e}/{b.metric}" + (f".{a}" if a else "")
                for bound, excess in ((b.max, v - (b.max or 0.0)), (b.min, (b.min or 0.0) - v)):
                    if bound is None:
                        continue
                    if not math.isfinite(v):
                        violation += 1.0
                        why.append(f"{key} is {v}")
                    elif excess > 0:
                        violation += excess / abs(bound) if bound != 0 else excess
                        why.append(f"{key} = {v:.4g} outside its bound {bound:g}")
    return violation, why


# ---------------------------------------------------------------------------- the loop
@dataclass
class TuneResult:
    """What :func:`run_tune` did.

    Attributes:
        out_dir: ``<out>/<tune>/``.
        n_trials: finished trials in the study; n_new: trials finished by this call.
        status_counts: trials per status (:data:`STATUSES`).
        best: the best feasible trial (number, objective, values), or None.
        defaults: the trial that evaluated the defaults (number, objective, status), or None.
        outputs: the files written (name → path).
        wall_time_s: of this call [s].
    """

    out_dir: Path
    n_trials: int
    n_new: int
    status_counts: dict[str, int]
    best: dict[str, Any] | None
    defaults: dict[str, Any] | None
    outputs: dict[str, Path]
    wall_time_s: float


def _sampler(optuna: Any, tune: Tune, seed: int) -> Any:
    s = tune.config.search
    if s.sampler == "random":
        return optuna.samplers.RandomSampler(seed=seed)
    if s.sampler == "cmaes":
        kw = {} if s.startup_trials is None else {"n_startup_trials": s.startup_trials}
        return optuna.samplers.CmaEsSampler(seed=seed, warn_independent_sampling=False, **kw)
    kw = {} if s.startup_trials is None else {"n_startup_trials": s.startup_trials}
    # constant_liar: the trials asked in one batch see each other as running, so they spread.
    # Feasibility reaches TPE through Trial.set_constraint (see _tell).
    return optuna.samplers.TPESampler(seed=seed, constant_liar=True, **kw)


def _finished(study: Any) -> list[Any]:
    from optuna.trial import TrialState

    done = (TrialState.COMPLETE, TrialState.PRUNED, TrialState.FAIL)
    return [t for t in study.get_trials(deepcopy=False) if t.state in done]


def _manifest(tune: Tune, seed: int, sampler: str) -> dict[str, Any]:
    return {
        "tune": tune.name,
        "description": tune.config.description,
        "source": str(tune.path),
        "fingerprint": tune.fingerprint(),
        "seed": seed,
        "sampler": sampler,
        "controller": tune.controller_label,
        "controller_type": tune.controller_type,
        "experiments": [b.name for b in tune.bases],
        "parameters": [sp.name for sp in tune.space],
        "version": __version__,
        # The config of a tune is its file, written beside as tune.toml: the hash is of that.
        "provenance": provenance(tune.source_text),
    }


def _open_study(optuna: Any, tune: Tune, tune_dir: Path, seed: int, resume: bool) -> Any:
    from optuna.storages import JournalStorage
    from optuna.storages.journal import JournalFileBackend

    journal = tune_dir / JOURNAL
    manifest_path = tune_dir / MANIFEST
    if journal.exists() and not resume:
        raise ConfigError(
            f"{tune_dir}: a tune is already there; add --resume to continue it, or choose "
            "another --out"
        )
    if journal.exists():
        try:
            old = json.loads(manifest_path.read_text())
        except (OSError, ValueError):
            old = {}
        if old.get("fingerprint") != tune.fingerprint():
            raise ConfigError(
                f"{tune.path}: the tune file (or a base) changed since {tune_dir} was started; "
                "its trials would not be comparable: use another --out"
            )
        if old.get("seed") != seed:
            raise ConfigError(
                f"--seed: {tune_dir} was started with seed {old.get('seed')}, got {seed}"
            )
    tune_dir.mkdir(parents=True, exist_ok=True)
    (tune_dir / "runs").mkdir(exist_ok=True)
    write_atomic(tune_dir / "tune.toml", tune.source_text.encode())
    man = _manifest(tune, seed, tune.config.search.sampler)
    write_atomic(manifest_path, (dumps(man, indent=2) + "\n").encode())
    storage = JournalStorage(JournalFileBackend(str(journal)))
    return optuna.create_study(
        study_name=tune.name,
        storage=storage,
        load_if_exists=True,
        direction="minimize",
        sampler=_sampler(optuna, tune, seed),
    )


def run_tune(
    tune: Tune,
    out: Path,
    *,
    trials: int | None = None,
    seed: int | None = None,
    client: Any = None,
    batch_size: int = 1,
    run_batch_size: int = DEFAULT_BATCH_SIZE,
    resume: bool = False,
    on_start: Callable[[int, int], None] | None = None,
    on_trial: Callable[[int, TrialOutcome, dict[str, Any]], None] | None = None,
) -> TuneResult:
    """Run (or continue) a tune until ``trials`` trials are finished, and write its outputs.

    Args:
        tune: the loaded tune (:func:`trms_sim.tune.spec.load_tune`).
        out: output root; the tune writes ``<out>/<tune.name>/``.
        trials: the budget of finished trials (the file's ``search.trials`` if None).
        seed: the sampler seed (the file's ``search.seed`` if None).
        client: a ``distributed.Client``; None runs every run in this process.
        batch_size: trials asked per batch (the worker count), >= 1.
        run_batch_size: the most runs of a batch of trials that go in one lockstep batch
            (:mod:`trms_sim.sweep.batches`); 1 runs each alone. The trials are the same.
        resume: continue the study in ``<out>/<tune.name>/``; without it an existing study
            there is an error.
        on_start: called with (trials to run now, trials finished before).
        on_trial: called with (trial number, outcome, values) as each trial is told.

    A trial interrupted in a previous call (asked, never told) is evaluated first, with its
    own parameters. The outputs (:func:`trms_sim.tune.outputs.write_outputs`) are written at
    the end, also after an interrupt.

    Raises:
        ConfigError: optuna missing, a study there without ``resume``, or a resumed study
            started from another tune file or seed.
    """
    from trms_sim.experiment import derived_seed
    from trms_sim.tune.outputs import write_outputs

    optuna = require_optuna()
    from optuna.trial import Trial, TrialState

    t0 = time.perf_counter()
    budget = tune.config.search.trials if trials is None else int(trials)
    seed = tune.config.search.seed if seed is None else int(seed)
    if budget < 1:
        raise ConfigError(f"--trials: must be at least 1, got {budget}")
    tune_dir = out / tune.name
    study = _open_study(optuna, tune, tune_dir, seed, resume)
    runs_dir = tune_dir / "runs"
    dists = {sp.name: sp.distribution() for sp in tune.space}
    defaults = tune.defaults
    if (
        not study.get_trials(deepcopy=False)
        and tune.config.search.evaluate_defaults
        and all(sp.contains(defaults[sp.name]) for sp in tune.space)
    ):
        study.enqueue_trial(defaults, user_attrs={"defaults": True})
    n_before = len(_finished(study))
    stale = [t for t in study.get_trials(deepcopy=False) if t.state == TrialState.RUNNING]
    if on_start is not None:
        on_start(max(0, budget - n_before), n_before)
    n_new = 0
    try:
        while True:
            if stale:
                batch = [Trial(study, t._trial_id) for t in stale]
                stale = []
            else:
                done = len(_finished(study))
                k = min(max(1, batch_size), budget - done)
                if k <= 0:
                    break
                study.sampler = _sampler(optuna, tune, derived_seed(seed, done))
                batch = [study.ask(dists) for _ in range(k)]
            values = [dict(tr.params) for tr in batch]
            specs = [trial_specs(tune, v) for v in values]
            records = _execute(client, specs, runs_dir, run_batch_size)
            for tr, v, sp in zip(batch, values, specs, strict=True):
                recs = {s["experiment"]: records[s["run_id"]] for s in sp}
                oc = evaluate_trial(tune, recs)
                _tell(study, tr, oc, sp, recs, TrialState)
                n_new += 1
                if on_trial is not None:
                    on_trial(tr.number, oc, v)
    finally:
        outputs, best, dflt = write_outputs(tune, study, tune_dir, seed)
    fin = _finished(study)
    counts = {s: sum(t.user_attrs.get("status") == s for t in fin) for s in STATUSES}
    return TuneResult(
        out_dir=tune_dir,
        n_trials=len(fin),
        n_new=n_new,
        status_counts=counts,
        best=best,
        defaults=dflt,
        outputs=outputs,
        wall_time_s=time.perf_counter() - t0,
    )


def _tell(
    study: Any,
    trial: Any,
    oc: TrialOutcome,
    specs: list[dict[str, Any]],
    recs: Mapping[str, Mapping[str, Any]],
    TrialState: Any,
) -> None:
    violation = oc.violation if math.isfinite(oc.violation) else 1e300
    trial.set_user_attr("status", oc.status)
    trial.set_user_attr("objective", oc.objective)
    trial.set_user_attr("violation", violation)
    tpe = study.sampler.__class__.__name__ == "TPESampler"
    if tpe:  # TPE ranks an infeasible trial (constraint > 0) below every feasible one
        trial.set_constraint("violation", violation)
    trial.set_user_attr("error", oc.error)
    trial.set_user_attr("run_ids", {s["experiment"]: s["run_id"] for s in specs})
    wall = sum(float(r.get("wall_time_s") or 0.0) for r in recs.values())
    trial.set_user_attr("wall_time_s", wall)
    if oc.status == "ok":
        study.tell(trial, oc.objective)
    elif oc.status == "infeasible" and tpe:
        # TPE models feasibility (constraints_func): tell the value, flagged infeasible.
        study.tell(trial, oc.objective)
    elif oc.status == "infeasible":
        study.tell(trial, state=TrialState.PRUNED)  # CMA-ES and random: left out, resampled
    else:
        study.tell(trial, state=TrialState.FAIL)


def _execute(
    client: Any, specs: list[list[dict[str, Any]]], runs_dir: Path, run_batch_size: int
) -> dict[str, dict[str, Any]]:
    """Run every run of the batch not yet recorded; return all records by run id.

    The runs to do go in lockstep batches of at most ``run_batch_size``
    (:func:`trms_sim.sweep.plan_batches`), each one task (:func:`trms_sim.sweep.run_tasks`:
    a batch that loses its Dask worker runs again run by run, so only a run that kills its
    worker fails).
    """
    records: dict[str, dict[str, Any]] = {}
    todo: dict[str, dict[str, Any]] = {}
    for trial_specs_ in specs:
        for s in trial_specs_:
            if s["run_id"] in records or s["run_id"] in todo:
                continue
            rec = load_record(runs_dir / f"{s['run_id']}.json")
            if rec is not None:
                records[s["run_id"]] = rec
            else:
                todo[s["run_id"]] = s

    def done(rec: dict[str, Any]) -> None:
        save_record(runs_dir, rec)
        records[rec["run_id"]] = rec

    plan = plan_batches(list(todo.values()), run_batch_size, worker_threads(client))
    run_tasks(plan.groups, done, client, key_prefix="trms-tune")
    return records
