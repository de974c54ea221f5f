"""`trms sweep` and `trms sweep-report`: parameter sweeps and Monte Carlo studies on Dask.

Registered in :mod:`trms_sim.cli.app`. Exit codes as for ``trms run``: 0 done; 1 some run failed
with an exception (its record, and every other run, is still written; a divergence is a
result, not a failure); 2 bad input, one line naming the file and the key, or another
``trms sweep`` already running on the same folder; 3 an output could not be written;
130 interrupted (every completed run is kept; the same command resumes).
"""

from __future__ import annotations

from pathlib import Path
from typing import TYPE_CHECKING, Annotated, Any

import typer

from trms_sim.cli.cluster import OutOption, SchedulerOption, SetOption, dask_client
from trms_sim.cli.output import (
    CountProgress,
    JsonOption,
    QuietOption,
    console,
    err_console,
    fail,
    print_json,
    print_written,
)

if TYPE_CHECKING:
    from rich.console import Console

__all__ = ["sweep", "sweep_report"]


def sweep(
    sweep_file: Annotated[Path, typer.Argument(help="Sweep TOML file (experiments/sweeps/).")],
    workers: Annotated[
        int | None,
        typer.Option(
            "--workers",
            "-w",
            min=0,
            help="Local Dask workers (processes, 1 thread each); 0 runs in this process. "
            "Default: the CPU cores (2 on a 2-core machine).",
        ),
    ] = None,
    scheduler: SchedulerOption = None,
    out: OutOption = Path("runs"),
    record: Annotated[
        bool, typer.Option("--record", help="Keep every run's .rrd and .npz.")
    ] = False,
    set_: SetOption = [],  # noqa: B006 - typer reads the default; it is never mutated
    limit: Annotated[
        int | None, typer.Option("--limit", min=1, help="Run only the first N runs.")
    ] = None,
    retry_failed: Annotated[
        bool, typer.Option("--retry-failed", help="Re-run runs recorded as failed.")
    ] = False,
    batch_size: Annotated[
        int | None,
        typer.Option(
            "--batch-size",
            min=1,
            help="Most runs per lockstep batch (runs of one model, controller, period and "
            "duration advance together; the results are those of the runs alone). 1 runs "
            "each run alone. Default: 50.",
        ),
    ] = None,
    quiet: QuietOption = False,
    json_: JsonOption = False,
) -> None:
    """Run a sweep: <out>/<sweep>/{runs/<run_id>.json, results.parquet, results.csv}.

    Runs already recorded are skipped, so the same command resumes an interrupted sweep.
    On a terminal a progress bar shows the runs done, those that diverged or failed, and
    the time left.
    """
    # Imported here: pydantic, numpy and the config models cost ~0.4 s to import, and
    # `trms --version` imports this module.
    from trms_sim.sweep import DEFAULT_BATCH_SIZE

    if workers is not None and scheduler is not None:
        raise fail("--workers and --scheduler exclude each other")
    text = not (quiet or json_)  # under --json the document is all stdout gets
    sw = _load(sweep_file, set_, limit, text)
    result = _execute(
        sw,
        out,
        workers,
        scheduler,
        text,
        record=record,
        retry_failed=retry_failed,
        batch_size=DEFAULT_BATCH_SIZE if batch_size is None else batch_size,
    )
    _print_failed(sweep_file, result.failed)
    if json_:
        print_json(_document(sw, out, result))
    if text:
        _print_summary(result)
    if result.failed:
        raise typer.Exit(1)


def _load(sweep_file: Path, set_: list[str], limit: int | None, text: bool) -> Any:
    """Load and expand the sweep file (exit 2 on bad input); say its size on a terminal."""
    from trms_sim.config import ConfigError
    from trms_sim.sweep import load_sweep

    try:
        sw = load_sweep(sweep_file, set_, limit)
    except ConfigError as exc:
        raise fail(str(exc)) from None
    if text:
        more = f" (--limit: {len(sw.runs)} of {sw.n_total})" if len(sw.runs) < sw.n_total else ""
        console.print(
            f"sweep {sw.name}: {sw.n_points} point(s), {len(sw.runs)} run(s){more}",
            highlight=False,
            soft_wrap=True,
        )
    return sw


def _execute(
    sw: Any,
    out: Path,
    workers: int | None,
    scheduler: str | None,
    text: bool,
    **options: Any,
) -> Any:
    """Run the sweep on its cluster with a progress bar; return its :class:`SweepResult`.

    ``options`` go to :func:`trms_sim.sweep.run_sweep`. Exits 2 when another sweep holds the
    folder, 130 when interrupted (after saying how far it got).
    """
    from trms_sim.errors import EXIT_INTERRUPTED
    from trms_sim.sweep import SweepBusyError, SweepInterruptedError, quiet_dask_logs, run_sweep

    interrupted = None
    try:
        with dask_client(workers, scheduler) as client:
            try:
                with _SweepProgress(not text, err_console) as bar:
                    result = run_sweep(
                        sw, out, client=client, on_start=bar.start, on_done=bar.done, **options
                    )
            except SweepBusyError as exc:
                raise fail(str(exc)) from None
            except SweepInterruptedError as exc:
                interrupted = exc
                quiet_dask_logs()  # the workers being cancelled are no news to the user
    except KeyboardInterrupt:  # before the runs (starting the cluster): nothing to keep
        quiet_dask_logs()
        raise
    if interrupted is not None:
        err_console.print(str(interrupted), markup=False, highlight=False, soft_wrap=True)
        raise typer.Exit(EXIT_INTERRUPTED)
    return result


def _print_failed(sweep_file: Path, failed: list[dict[str, Any]]) -> None:
    """Name the first ten failed runs on stderr, each with its error (a lost worker's too)."""
    for rec in failed[:10]:
        err_console.print(
            f"{sweep_file}: run {rec['run_id']} ({rec['experiment']}/{rec['controller']}, "
            f"{rec['varied']}) failed: {rec['error']}",
            markup=False,
            highlight=False,
            soft_wrap=True,
        )
    if len(failed) > 10:
        err_console.print(f"... and {len(failed) - 10} more failed runs", markup=False)


def _document(sw: Any, out: Path, result: Any) -> dict[str, Any]:
    """Return the ``--json`` document of a finished sweep."""
    return {
        "sweep": sw.name,
        "out_dir": str(out / sw.name),
        "runs": len(sw.runs),
        "executed": result.n_executed,
        "skipped": result.n_skipped,
        "status_counts": result.status_counts,
        "wall_time_s": result.wall_time_s,
        "batching": result.batching,
        "failed": [
            {k: rec.get(k) for k in ("run_id", "experiment", "controller", "error")}
            for rec in result.failed
        ],
        "results_parquet": str(result.results_parquet),
        "results_csv": str(result.results_csv),
    }


def _print_summary(result: Any) -> None:
    """Print the counts, the batching and the tables written."""
    c = result.status_counts
    console.print(
        f"{result.n_executed} run(s) now, {result.n_skipped} already done; "
        f"{c['ok']} ok, {c['diverged']} diverged, {c['failed']} failed "
        f"in {result.wall_time_s:.1f} s",
        highlight=False,
        soft_wrap=True,
    )
    if result.n_executed:
        console.print(result.batching, highlight=False, soft_wrap=True, markup=False)
    console.print(
        f"wrote {result.results_parquet} and {result.results_csv}",
        highlight=False,
        soft_wrap=True,
    )


class _SweepProgress(CountProgress):
    """The sweep's bar: runs done of all, how many diverged or failed, elapsed, ETA."""

    def __init__(self, quiet: bool, console: Console) -> None:
        super().__init__(quiet, console, "{task.fields[bad]} diverged/failed", {"bad": 0})

    def start(self, todo: int, skipped: int, noun: str = "runs") -> None:  # noqa: D102
        super().start(todo, skipped, noun)

    def done(self, rec: dict[str, Any]) -> None:
        """Count one completed run record."""
        self.advance(bad=self.fields["bad"] + (rec["status"] != "ok"))


def sweep_report(
    sweep_dir: Annotated[Path, typer.Argument(help="A sweep's output folder (<out>/<sweep>).")],
    out: Annotated[
        Path | None,
        typer.Option("--out", "-o", help="Folder for the PNGs (default: <dir>/report)."),
    ] = None,
    quiet: QuietOption = False,
    json_: JsonOption = False,
) -> None:
    """Plot a sweep's results table: metric distributions and metrics against each varied key.

    Prints the files written (--json: ``{"wrote": [...]}``).
    """
    # Imported here, as above (and matplotlib only for this command).
    from trms_sim.config import ConfigError
    from trms_sim.figures.sweeps import report_plots

    try:
        paths = report_plots(sweep_dir, out)
    except ConfigError as exc:
        raise fail(str(exc)) from None
    print_written(paths, json_, quiet)
    if not paths and not (quiet or json_):
        console.print("no finite metrics to plot", highlight=False, soft_wrap=True)
