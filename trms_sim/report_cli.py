"""The ``trms report`` command: figures of saved runs (registered in :mod:`trms_sim.cli`)."""

from __future__ import annotations

from pathlib import Path
from typing import Annotated

import typer


def report(
    run_dirs: Annotated[
        list[Path],
        typer.Argument(help="Run folders <out>/<experiment>/ holding <controller>.npz files."),
    ],
    out: Annotated[
        Path | None,
        typer.Option("--out", "-o", help="Write the figures here (default: each run folder)."),
    ] = None,
) -> None:
    """Plot saved runs in the layout of the paper's Fig. 2-5 (PNG and SVG), never re-running.

    Per run folder: <experiment>_tracking (x1 with r1, u1, x2 with r2, u2) and
    <experiment>_disturbance (true vs estimated d1, d2). Prints the files written.
    """
    # Imported here, not at module level: trms_sim.cli imports this module while it loads.
    from trms_sim.cli import _fail, console, err_console
    from trms_sim.report import ReportError, failure_time, load_run, write_report

    try:
        runs = [load_run(d) for d in run_dirs]  # every folder is validated before any write
        paths = write_report(runs, out)
    except ReportError as exc:
        raise _fail(str(exc)) from None
    for run in runs:
        for label, tr in run.trajectories.items():
            if tr.status != "ok":
                err_console.print(
                    f"{run.path}: {label} diverged at t = {failure_time(tr):.3f} s "
                    "(plotted up to it)",
                    markup=False,
                    highlight=False,
                    soft_wrap=True,
                )
    for p in paths:
        console.print(str(p), markup=False, highlight=False, soft_wrap=True)
