"""`trms`: the command line. Thin: it parses, calls the modules, prints, and sets exit codes.

Exit codes: 0 success; 1 a run diverged (its outputs are still written); 2 bad input (one
line naming the file and the key, never a traceback).
"""

from __future__ import annotations

import sys
from pathlib import Path
from typing import Annotated

import typer
from rich.console import Console
from rich.table import Table

from trms_sim import __version__

app = typer.Typer(
    name="trms",
    help="trms-sim: a MuJoCo testbed for predictive control of the twin-rotor MIMO system.",
    add_completion=False,
    no_args_is_help=True,
    pretty_exceptions_enable=False,
)
console = Console()
err_console = Console(stderr=True)

EXPERIMENTS_DIR = Path(__file__).resolve().parent.parent / "experiments"


def _fail(message: str, code: int = 2) -> typer.Exit:
    err_console.print(f"error: {message}", markup=False, highlight=False, soft_wrap=True)
    return typer.Exit(code)


def _bad_input_errors() -> tuple[type[BaseException], ...]:
    from controllers.base import ControllerError
    from trms_sim.config import ConfigError
    from trms_sim.plant import ModelError

    return (ConfigError, ControllerError, ModelError, FileNotFoundError)


def _version(value: bool) -> None:
    if value:
        console.print(f"trms-sim {__version__}", highlight=False)
        raise typer.Exit()


@app.callback()
def main(
    version: Annotated[
        bool,
        typer.Option("--version", callback=_version, is_eager=True, help="Print the version."),
    ] = False,
) -> None:
    """Run TRMS control experiments, record them for Rerun, report and sweep them."""


def _load(config: Path, overrides: list[str], duration: float | None, seed: int | None):
    from trms_sim.config import load_experiment

    extra = list(overrides)
    if duration is not None:
        extra.append(f"run.duration_s={duration!r}")
    if seed is not None:
        extra.append(f"run.seed={seed}")
    return load_experiment(config, extra)


@app.command()
def validate(
    configs: Annotated[list[Path], typer.Argument(help="Experiment TOML files.")],
    set_: Annotated[
        list[str], typer.Option("--set", help="Override a key: dotted.key=value (TOML value).")
    ] = [],  # noqa: B006 - typer reads the default; it is never mutated
) -> None:
    """Validate experiment configs (and build their plant and controllers) without running."""
    from trms_sim.experiment import check_buildable

    bad = _bad_input_errors()
    for path in configs:
        try:
            exp, _ = _load(path, set_, None, None)
            check_buildable(exp, path.parent, str(path))
        except bad as exc:
            raise _fail(str(exc)) from None
        console.print(f"{path}: ok ({exp.name}, {len(exp.controllers)} controller(s))")


@app.command()
def run(
    configs: Annotated[list[Path], typer.Argument(help="Experiment TOML files.")],
    controller: Annotated[
        list[str], typer.Option("--controller", "-c", help="Run only this controller (repeat).")
    ] = [],  # noqa: B006
    out: Annotated[Path, typer.Option("--out", "-o", help="Output root folder.")] = Path("runs"),
    duration: Annotated[
        float | None, typer.Option("--duration", help="Override run.duration_s [s].")
    ] = None,
    seed: Annotated[int | None, typer.Option("--seed", help="Override run.seed.")] = None,
    set_: Annotated[
        list[str], typer.Option("--set", help="Override a key: dotted.key=value (TOML value).")
    ] = [],  # noqa: B006
    spawn: Annotated[bool, typer.Option("--spawn", help="Stream live to a new viewer.")] = False,
    connect: Annotated[
        str | None, typer.Option("--connect", help="Stream live to a viewer at this URL.")
    ] = None,
    no_record: Annotated[bool, typer.Option("--no-record", help="Write no .rrd files.")] = False,
    quiet: Annotated[bool, typer.Option("--quiet", "-q", help="Print only errors.")] = False,
) -> None:
    """Run experiments: write <out>/<experiment>/{<controller>.rrd, metrics.json, config.toml}."""
    from trms_sim.experiment import check_buildable, run_experiment

    if spawn and connect:
        raise _fail("--spawn and --connect exclude each other")
    bad = _bad_input_errors()
    loaded = []
    for path in configs:  # validate and build everything before running anything
        try:
            exp, resolved = _load(path, set_, duration, seed)
            check_buildable(exp, path.parent, str(path))
            loaded.append((path, exp, resolved))
        except bad as exc:
            raise _fail(str(exc)) from None
    diverged = []
    for path, exp, resolved in loaded:
        try:
            with _Progress(quiet, exp.run.duration_s) as factory:
                result = run_experiment(
                    exp,
                    resolved,
                    out,
                    base_dir=path.parent,
                    only=controller,
                    record=False if no_record else None,
                    spawn=spawn,
                    connect_url=connect,
                    progress_factory=factory,
                )
        except (*bad, ValueError) as exc:
            raise _fail(f"{path}: {exc}" if str(path) not in str(exc) else str(exc)) from None
        for name in result.diverged:
            err_console.print(
                f"{path}: {name} diverged: {result.trajectories[name].failure}",
                markup=False,
                highlight=False,
                soft_wrap=True,
            )
            diverged.append(name)
        if not quiet:
            print_metrics_table(result.metrics)
            console.print(f"wrote {result.out_dir}", highlight=False)
    if diverged:
        raise typer.Exit(1)


class _Progress:
    """A rich progress bar per controller run, shown for runs longer than a second."""

    def __init__(self, quiet: bool, duration_s: float) -> None:
        self.enabled = not quiet and duration_s > 1.0 and sys.stderr.isatty()
        self.bar = None

    def __enter__(self):
        if not self.enabled:
            return None
        from rich.progress import BarColumn, Progress, TextColumn, TimeRemainingColumn

        self.bar = Progress(
            TextColumn("{task.description}"),
            BarColumn(),
            TextColumn("{task.percentage:>3.0f}%"),
            TimeRemainingColumn(),
            console=err_console,
            transient=True,
        )
        self.bar.start()

        def factory(name: str):
            task = self.bar.add_task(name, total=1)

            def update(done: int, total: int) -> None:
                self.bar.update(task, completed=done, total=total)

            return update

        return factory

    def __exit__(self, *exc) -> None:
        if self.bar is not None:
            self.bar.stop()


def print_metrics_table(doc: dict) -> None:
    """Print a metrics document as a comparison table, one column per controller."""
    ctrls = doc["controllers"]
    table = Table(title=f"{doc['experiment']}", title_justify="left")
    table.add_column("metric")
    for name in ctrls:
        table.add_column(name, justify="right")
    rows = [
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
        ("energy u1 [N²s]", "control_energy", "u1", "{:.4g}"),
        ("energy u2 [N²s]", "control_energy", "u2", "{:.4g}"),
        ("saturated u1", "saturation_fraction", "u1", "{:.1%}"),
        ("saturated u2", "saturation_fraction", "u2", "{:.1%}"),
        ("d RMSE d1 [rad/s²]", "d_rmse", "d1", "{:.4g}"),
        ("d RMSE d2 [rad/s²]", "d_rmse", "d2", "{:.4g}"),
        ("compute p50 [µs]", "compute_time_s", "p50", "µs"),
        ("compute p99 [µs]", "compute_time_s", "p99", "µs"),
        ("compute max [µs]", "compute_time_s", "max", "µs"),
        ("deadline misses", "deadline_misses", None, "{}"),
    ]
    for label, group, key, fmt in rows:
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
        table.add_row(label, *cells)
    console.print(table)


@app.command("list")
def list_() -> None:
    """List the registered controllers with their parameters, and the shipped experiments."""
    from controllers.base import describe_params, registry

    for key, cls in registry().items():
        table = Table(title=f"controller {key} ({cls.__module__}.{cls.__name__})")
        table.add_column("parameter")
        table.add_column("default")
        table.add_column("description")
        for name, default, desc in describe_params(cls):
            table.add_row(name, default, desc)
        console.print(table)
    table = Table(title="shipped experiments")
    table.add_column("file")
    table.add_column("description")
    import tomllib

    for path in sorted(EXPERIMENTS_DIR.glob("*.toml")):
        desc = tomllib.loads(path.read_text()).get("description", "")
        table.add_row(str(path.relative_to(EXPERIMENTS_DIR.parent)), desc)
    console.print(table)


# ---- commands defined in their own modules (report, sweeps) are registered here ----
from trms_sim.sweep_cli import sweep, sweep_report  # noqa: E402

app.command("sweep")(sweep)
app.command("sweep-report")(sweep_report)
from trms_sim.report_cli import report  # noqa: E402

app.command("report")(report)
# (end of registered commands)


if __name__ == "__main__":  # pragma: no cover
    app()
