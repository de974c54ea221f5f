r"""What the commands print: the two rich consoles, one-line errors, tables and JSON.

Every command module imports its printing from here (and nothing from :mod:`trms_sim.cli.app`),
so the imports run one way: app -> commands -> output.

Help texts and table cells are rich markup: a unit in brackets is escaped (``\[s]``), or rich
would read ``[s]`` as a tag and drop it; :func:`table` and :func:`add_row` escape for the caller.
"""

from __future__ import annotations

import sys
from collections.abc import Iterable, Mapping, Sequence
from pathlib import Path
from typing import Annotated, Any, Self

import typer
from rich.console import Console
from rich.markup import escape
from rich.table import Table

__all__ = [
    "console",
    "err_console",
    "escape",
    "fail",
    "say",
    "warn",
    "table",
    "add_row",
    "print_json",
    "print_metrics_table",
    "CountProgress",
    "JSON_HELP",
    "JsonOption",
    "QuietOption",
    "OutOption",
    "print_written",
]

JSON_HELP = (
    "Print one JSON document on stdout instead of text (errors stay one line on stderr); "
    "wins over --quiet."
)
JsonOption = Annotated[bool, typer.Option("--json", help=JSON_HELP)]
"""``--json``, the same on every command that has it: one strict JSON document on stdout."""
QuietOption = Annotated[
    bool, typer.Option("--quiet", "-q", help="Print only errors (and the --json document).")
]
"""``--quiet``, the same on every command that has it: nothing on stdout but --json's."""
OutOption = Annotated[
    Path,
    typer.Option(
        "--out", "-o", help="Output root: each result goes in a folder of its name under it."
    ),
]
"""``--out`` of the commands that write named results (run, sweep, tune): ``<out>/<name>/``.
The commands that write files from a given folder (report, export, sweep-report) take
``--out`` as the folder for those files; every ``--out`` is a folder, never a file."""

console = Console()
"""Standard output: results, tables, the files written."""
err_console = Console(stderr=True)
"""Standard error: errors, warnings and progress bars."""


def fail(message: str, code: int = 2) -> typer.Exit:
    """Print ``error: <message>`` as one line on stderr and return the Exit to raise.

    Args:
        message: the line (never markup: brackets in paths and units print as they are).
        code: the exit code (:mod:`trms_sim.errors`); 2 is bad input.
    """
    err_console.print(f"error: {message}", markup=False, highlight=False, soft_wrap=True)
    return typer.Exit(code)


def say(message: str) -> None:
    """Print one plain line on stdout (no markup, no highlighting, never wrapped)."""
    console.print(message, markup=False, highlight=False, soft_wrap=True)


def warn(message: str) -> None:
    """Print one plain line on stderr (no markup, no highlighting, never wrapped)."""
    err_console.print(message, markup=False, highlight=False, soft_wrap=True)


def table(title: str, columns: Iterable[tuple[str, Mapping[str, Any]]]) -> Table:
    """Return a rich table with an escaped title and the given (header, column options)."""
    t = Table(title=escape(title), title_justify="left")
    for header, options in columns:
        t.add_column(escape(header), **dict(options))
    return t


def add_row(t: Table, cells: Iterable[str]) -> None:
    """Add a row of plain-text cells to a table, escaped (so ``[rad]`` is not read as a tag)."""
    t.add_row(*(escape(c) for c in cells))


def print_json(doc: Any) -> None:
    """Print ``doc`` as one strict JSON document on stdout (NaN is null; never wrapped).

    Written straight to ``sys.stdout``, not through rich: a pipe must get the bytes as they are.
    """
    from trms_sim.jsonio import dumps

    sys.stdout.write(dumps(doc, indent=2) + "\n")
    sys.stdout.flush()


METRIC_ROWS: tuple[tuple[str, str | None, str | None, str], ...] = (
    ("status", None, "status", ""),
    ("RMSE x1 [rad]", "rmse", "x1", "{:.4g}"),
    ("RMSE x2 [rad]", "rmse", "x2", "{:.4g}"),
    ("IAE x1 [rad·s]", "iae", "x1", "{:.4g}"),
    ("IAE x2 [rad·s]", "iae", "x2", "{:.4g}"),
    ("max |e| x1 [rad]", "max_abs_error", "x1", "{:.4g}"),
    ("max |e| x2 [rad]", "max_abs_error", "x2", "{:.4g}"),
    ("overshoot x1 [%]", "overshoot_percent", "x1", "{:.3g}"),
    ("overshoot x2 [%]", "overshoot_percent", "x2", "{:.3g}"),
    ("settling 2% x1 [s]", "settling_time_2pct_s", "x1", "{:.3g}"),
    ("settling 2% x2 [s]", "settling_time_2pct_s", "x2", "{:.3g}"),
    ("energy u1 [{u}²s]", "control_energy", "u1", "{:.4g}"),
    ("energy u2 [{u}²s]", "control_energy", "u2", "{:.4g}"),
    ("saturated u1", "saturation_fraction", "u1", "{:.1%}"),
    ("saturated u2", "saturation_fraction", "u2", "{:.1%}"),
    ("d RMSE d1 [rad/s²]", "d_rmse", "d1", "{:.4g}"),
    ("d RMSE d2 [rad/s²]", "d_rmse", "d2", "{:.4g}"),
    ("compute p50 [µs]", "compute_time_s", "p50", "µs"),
    ("compute p99 [µs]", "compute_time_s", "p99", "µs"),
    ("compute max [µs]", "compute_time_s", "max", "µs"),
    ("deadline misses", "deadline_misses", None, "{}"),
)
"""The metrics table's rows: (label with unit, metrics group, key in it, cell format); ``{u}``
in a label is the plant's input unit (N, V on the rig)."""


def print_metrics_table(doc: Mapping[str, Any]) -> None:
    """Print a metrics document as a comparison table, one column per controller."""
    ctrls = doc["controllers"]
    # One experiment, one plant: every run's input is in the same unit (N if none says).
    unit = next((m["input_unit"] for m in ctrls.values() if m.get("input_unit")), "N")
    t = Table(title=escape(f"{doc['experiment']}"), title_justify="left")
    t.add_column("metric", no_wrap=True)
    for name in ctrls:
        t.add_column(escape(name), justify="right", no_wrap=True)
    for label, group, key, fmt in METRIC_ROWS:
        cells = []
        for m in ctrls.values():
            v = m.get(group or key)
            if isinstance(v, dict):
                v = v.get(key)
            if v is None:
                cells.append("–")
            elif fmt == "µs":
                cells.append(f"{v * 1e6:.1f}")
            elif fmt:
                cells.append(fmt.format(v))
            else:
                cells.append(str(v))
        # Cells are markup: escape, or "[rad]" would be read as a tag and vanish.
        t.add_row(escape(label.format(u=unit)), *(escape(c) for c in cells))
    console.print(t)


def print_written(paths: Sequence[Path], json_: bool, quiet: bool, **doc: Any) -> None:
    """Say which files a command wrote: one path per line, or ``{"wrote": [...], **doc}``."""
    if json_:
        print_json({**doc, "wrote": [str(p) for p in paths]})
    elif not quiet:
        for p in paths:
            say(str(p))


class CountProgress:
    """A rich progress bar over counted items: a sweep's runs, a tune's trials.

    It shows the count done of all, one field of news, the elapsed time and the time left
    (ETA). Shown only on a terminal (``console.is_terminal``) and not under ``quiet``; transient, so
    what the command prints afterwards stays as it was.

    Args:
        quiet: show nothing.
        console: where the bar goes (stderr: stdout is for results).
        news: the field's text, a rich format of ``task.fields`` (``"best {task.fields[best]}"``).
        fields: the field's starting values.
    """

    def __init__(self, quiet: bool, console: Console, news: str, fields: Mapping[str, Any]) -> None:
        self.console = console
        self.enabled = not quiet and console.is_terminal
        self.news, self.fields = news, dict(fields)
        self.bar: Any = None
        self.task: Any = None

    def __enter__(self) -> Self:
        if self.enabled:
            from rich.progress import (
                BarColumn,
                MofNCompleteColumn,
                Progress,
                TextColumn,
                TimeElapsedColumn,
                TimeRemainingColumn,
            )

            self.bar = Progress(
                TextColumn("{task.description}"),
                BarColumn(),
                MofNCompleteColumn(),
                TextColumn(self.news),
                TimeElapsedColumn(),
                TextColumn("ETA"),
                TimeRemainingColumn(),
                console=self.console,
                transient=True,
            )
            self.bar.start()
        return self

    def start(self, todo: int, before: int, noun: str) -> None:
        """Begin counting ``todo`` items (``before`` were done by an earlier command)."""
        if self.bar is not None:
            label = noun if not before else f"{noun} ({before} done before)"
            self.task = self.bar.add_task(label, total=todo, **self.fields)

    def advance(self, **fields: Any) -> None:
        """Count one item done, and set the news fields."""
        self.fields.update(fields)
        if self.bar is not None and self.task is not None:
            self.bar.update(self.task, advance=1, **self.fields)

    def __exit__(self, *exc: object) -> None:
        if self.bar is not None:
            self.bar.stop()
