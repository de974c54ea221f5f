"""`trms tune`: search a controller's parameters with optuna, on Dask like `trms sweep`.

Registered in :mod:`trms_sim.cli.app`. Exit codes: 0 done (a best feasible trial exists); 1 no
trial was feasible (the table and the figure are still written); 2 bad input, one line
naming the file and the key; 3 and 130 as for every command (:mod:`trms_sim.errors`).
"""

from __future__ import annotations

from collections.abc import Mapping
from pathlib import Path
from typing import Annotated, Any

import typer

from trms_sim.cli.cluster import OutOption, QuietOption, SchedulerOption, SetOption, dask_client
from trms_sim.cli.output import CountProgress, JsonOption, console, err_console, fail, print_json

__all__ = ["tune"]


def tune(
    tune_file: Annotated[Path, typer.Argument(help="Tune TOML file (experiments/tune/).")],
    trials: Annotated[
        int | None,
        typer.Option("--trials", "-n", help="Budget of finished trials (default: the file's)."),
    ] = None,
    workers: Annotated[
        int | None,
        typer.Option(
            "--workers",
            "-w",
            help="Local Dask workers (1 thread each); 0 runs in this process. Trials are "
            "asked in batches of this many. Default: the CPU cores.",
        ),
    ] = None,
    scheduler: SchedulerOption = None,
    out: OutOption = Path("runs"),
    seed: Annotated[
        int | None, typer.Option("--seed", help="Sampler seed (default: the file's).")
    ] = None,
    resume: Annotated[
        bool, typer.Option("--resume", help="Continue the tune already in <out>/<name>/.")
    ] = False,
    set_: SetOption = [],  # noqa: B006 - typer reads the default; it is never mutated
    ask: Annotated[
        int | None,
        typer.Option(
            "--ask",
            min=1,
            help="Trials asked at once (optuna's batch ask), their runs executed together. "
            "Default: the workers' threads. The trials a seed gives depend on it.",
        ),
    ] = None,
    batch_size: Annotated[
        int | None,
        typer.Option(
            "--batch-size",
            min=1,
            help="Most runs of the trials asked at once per lockstep batch (runs of one "
            "experiment advance together; the results are those of the runs alone). 1 runs "
            "each run alone. Default: 50.",
        ),
    ] = None,
    quiet: QuietOption = False,
    json_: JsonOption = False,
) -> None:
    """Tune one controller: <out>/<name>/{best.toml, trials.parquet, history.png, ...}.

    On a terminal a progress bar shows the trials done of the budget, the best feasible
    objective so far and the time left.
    """
    # Imported here: optuna, dask and the config models cost seconds to import, and
    # `trms --version` imports this module.
    from trms_sim.config import ConfigError
    from trms_sim.sweep import DEFAULT_BATCH_SIZE
    from trms_sim.tune.search import run_tune

    _check_options(workers, scheduler, trials, seed)
    tn = _load(tune_file, set_)
    quiet = quiet or json_  # the document is all stdout gets
    with dask_client(workers, scheduler) as client:
        batch = _ask_size(client, workers, scheduler, ask)
        if not quiet:
            _print_header(tn, seed, batch)
        bar = _TuneProgress(quiet, err_console)

        def told(number: int, oc: Any, values: Mapping[str, Any]) -> None:
            bar.told(oc)
            if not quiet:
                _print_trial(number, oc, values)

        try:
            with bar:
                result = run_tune(
                    tn, out, trials=trials, seed=seed, client=client, batch_size=batch,
                    run_batch_size=DEFAULT_BATCH_SIZE if batch_size is None else batch_size,
                    resume=resume, on_start=bar.start, on_trial=told,
                )  # fmt: skip
        except ConfigError as exc:
            raise fail(str(exc)) from None

    if json_:
        print_json(_document(tn, out, result))
    if not quiet:
        _print_summary(result)
    if result.best is None:
        err_console.print(
            f"{tune_file}: no feasible trial in {result.n_trials}; no best.toml",
            markup=False,
            highlight=False,
            soft_wrap=True,
        )
        raise typer.Exit(1)


def _check_options(
    workers: int | None, scheduler: str | None, trials: int | None, seed: int | None
) -> None:
    """Exit 2 with one line on options that exclude each other or are out of range."""
    if workers is not None and scheduler is not None:
        raise fail("--workers and --scheduler exclude each other")
    if trials is not None and trials < 1:
        raise fail(f"--trials: must be at least 1, got {trials}")
    if workers is not None and workers < 0:
        raise fail(f"--workers: must be at least 0, got {workers}")
    if seed is not None and seed < 0:
        raise fail(f"--seed: must be at least 0, got {seed}")


def _load(tune_file: Path, set_: list[str]) -> Any:
    """Load the tune file (optuna must be there); exit 2 with one line on bad input."""
    from trms_sim.config import ConfigError
    from trms_sim.tune.search import require_optuna
    from trms_sim.tune.spec import load_tune

    try:
        require_optuna()
        return load_tune(tune_file, set_)
    except ConfigError as exc:
        raise fail(str(exc)) from None


def _ask_size(client: Any, workers: int | None, scheduler: str | None, ask: int | None) -> int:
    """Return the trials asked at once: ``--ask``, else the workers' threads (one each locally)."""
    from trms_sim.sweep import default_workers

    if ask is not None:
        return ask
    if client is not None and scheduler is not None:
        return max(1, sum(client.nthreads().values()))
    return max(1, default_workers() if workers is None else workers)


def _print_header(tn: Any, seed: int | None, batch: int) -> None:
    """Say what is tuned, on what, with which sampler and seed, in batches of how many."""
    s = tn.config.search
    console.print(
        f"tune {tn.name}: {tn.controller_label} ({tn.controller_type}), "
        f"{len(tn.space)} parameter(s) on {len(tn.bases)} experiment(s), "
        f"{s.sampler} seed {s.seed if seed is None else seed}, batches of {batch}",
        highlight=False,
        soft_wrap=True,
    )


def _print_trial(number: int, oc: Any, values: Mapping[str, Any]) -> None:
    """Print one told trial: its status, objective, values and why (if not ok)."""
    obj = "–" if oc.objective is None else f"{oc.objective:.6g}"
    why = f" ({oc.error})" if oc.error else ""
    shown = ", ".join(f"{k}={v:.4g}" if isinstance(v, float) else f"{k}={v}"
                      for k, v in values.items())  # fmt: skip
    console.print(
        f"trial {number}: {oc.status}, objective {obj}; {shown}{why}",
        highlight=False,
        soft_wrap=True,
        markup=False,
    )


def _document(tn: Any, out: Path, result: Any) -> dict[str, Any]:
    """Return the ``--json`` document of a finished tune."""
    return {
        "tune": tn.name,
        "out_dir": str(out / tn.name),
        "new_trials": result.n_new,
        "trials": result.n_trials,
        "status_counts": result.status_counts,
        "wall_time_s": result.wall_time_s,
        "best": result.best,
        "defaults": result.defaults,
        "outputs": {k: str(p) for k, p in result.outputs.items()},
    }


def _print_summary(result: Any) -> None:
    """Print the counts, the best trial against the defaults, edges, and the files written."""
    c = result.status_counts
    console.print(
        f"{result.n_new} trial(s) now, {result.n_trials} in all: {c['ok']} ok, "
        f"{c['infeasible']} infeasible, {c['failed']} failed in {result.wall_time_s:.1f} s",
        highlight=False,
        soft_wrap=True,
    )
    if result.best is not None:
        _print_best(result.best, result.defaults)
    for path in result.outputs.values():
        console.print(f"wrote {path}", highlight=False, soft_wrap=True)


def _print_best(b: Mapping[str, Any], d: Mapping[str, Any] | None) -> None:
    """Print the best trial (against the defaults' objective) and the values on an edge."""
    vs = ""
    if d and d["objective"] is not None:
        vs = f" (defaults, trial {d['trial']}: {d['objective']:.6g})"
    console.print(
        f"best: trial {b['trial']}, objective {b['objective']:.6g}{vs}; {b['values']}",
        highlight=False,
        soft_wrap=True,
        markup=False,
    )
    for e in b.get("at_edge") or []:
        console.print(
            f"best {e['parameter']} = {b['values'][e['parameter']]:.6g} is on the "
            f"{e['end']} edge of its range [{e['low']:g}, {e['high']:g}]: widen it",
            highlight=False,
            soft_wrap=True,
            markup=False,
        )


class _TuneProgress(CountProgress):
    """The tune's bar: trials done of the budget, the best feasible objective so far, ETA."""

    def __init__(self, quiet: bool, console: Any) -> None:
        super().__init__(quiet, console, "best {task.fields[best]}", {"best": "–"})
        self.best: float | None = None

    def start(self, todo: int, before: int, noun: str = "trials") -> None:  # noqa: D102
        super().start(todo, before, noun)

    def told(self, oc: Any) -> None:
        """Count one finished trial (its :class:`~trms_sim.tune.search.TrialOutcome`)."""
        if oc.status == "ok" and oc.objective is not None:
            self.best = oc.objective if self.best is None else min(self.best, oc.objective)
        self.advance(best="–" if self.best is None else f"{self.best:.6g}")
