"""``trms run``, ``trms validate`` and ``trms list``: experiments and the controller registry.

An experiment argument is a TOML file, or the name of a shipped experiment (``paper_step``),
which works from an installed wheel too (:mod:`trms_sim.assets`). ``--json`` prints one JSON
document on stdout instead of tables; errors still go to stderr, one line, exit 2.

Everything heavy (the config models, the plant, the recorder) is imported inside the commands:
importing this module must stay cheap, because ``trms --version`` imports it.
"""

from __future__ import annotations

import contextlib
import signal
import sys
from collections.abc import Callable, Iterator
from pathlib import Path
from typing import TYPE_CHECKING, Annotated, Any

import typer

from trms_sim.cli.output import (
    JsonOption,
    OutOption,
    QuietOption,
    add_row,
    console,
    err_console,
    fail,
    print_json,
    say,
    table,
    warn,
)
from trms_sim.errors import EXIT_INTERRUPTED, BadInputError, ViewerError

if TYPE_CHECKING:
    from trms_sim.config import Experiment
    from trms_sim.experiment import ExperimentResult

__all__ = ["validate", "run", "list_", "resolve_experiment", "bad_input_errors"]


def bad_input_errors() -> tuple[type[BaseException], ...]:
    """Return the exception types that are bad input (exit 2, one line), not bugs.

    The testbed's :class:`~trms_sim.errors.BadInputError` (a config, controller, model, export,
    report or view error) and a missing file: nothing else, so exit 2 means bad input only.
    """
    return (BadInputError, FileNotFoundError)


class _NotAnExperimentError(BadInputError, ValueError):
    """A bare name that is neither a file nor a shipped experiment."""


def resolve_experiment(arg: Path, *, raise_: bool = False) -> Path:
    """Return the file of an experiment argument: a path, or a shipped experiment's name.

    Args:
        arg: the argument as given.
        raise_: raise the error instead of exiting (``trms validate`` goes on to the next file).

    Raises:
        typer.Exit: (code 2) a bare name that is neither a file nor a shipped experiment; the
            line lists the shipped names.
    """
    from trms_sim.assets import available_experiments, experiment_path

    path = experiment_path(arg)
    if not path.exists() and not arg.suffix and len(arg.parts) == 1:
        names = ", ".join(available_experiments())
        msg = f"{arg}: no such file, and not a shipped experiment (shipped: {names})"
        if raise_:
            raise _NotAnExperimentError(msg)
        raise fail(msg)
    return path


def _load_checked(
    path: Path, overrides: list[str], duration: float | None, seed: int | None
) -> tuple[Experiment, dict[str, Any]]:
    """Load an experiment with the command line's overrides, and build it once.

    The one check of an experiment file for ``trms validate`` and ``trms run``: the schema
    (:func:`~trms_sim.config.load_experiment`), then the plant and every controller design
    (:func:`~trms_sim.experiment.check_buildable`).

    Raises:
        BadInputError: one line naming the file and the key.
    """
    from trms_sim.config import load_experiment
    from trms_sim.experiment import check_buildable

    extra = list(overrides)
    if duration is not None:
        extra.append(f"run.duration_s={duration!r}")
    if seed is not None:
        extra.append(f"run.seed={seed}")
    exp, resolved = load_experiment(path, extra)
    check_buildable(exp, path.parent, str(path))
    return exp, resolved


def validate(
    configs: Annotated[
        list[Path], typer.Argument(help="Experiment TOML files, or shipped experiment names.")
    ],
    set_: Annotated[
        list[str], typer.Option("--set", help="Override a key: dotted.key=value (TOML value).")
    ] = [],  # noqa: B006 - typer reads the default; it is never mutated
    quiet: QuietOption = False,
    json_: JsonOption = False,
) -> None:
    """Validate experiment configs (and build their plant and controllers) without running.

    Every file is checked, a bad one does not stop the others: each gets a line (``ok`` on
    stdout; the error, one line naming the file and the key, on stderr). With --json, one
    document on stdout lists every file with ``ok`` and its ``error``. Exit 2 if any is bad.
    """
    bad = bad_input_errors()
    checked: list[dict[str, Any]] = []
    for arg in configs:
        try:
            path = resolve_experiment(arg, raise_=True)
            exp, _ = _load_checked(path, set_, None, None)
        except (*bad, _NotAnExperimentError) as exc:  # type: ignore[misc]  # a tuple built at run time
            warn(f"error: {exc}")
            checked.append({"config": str(arg), "ok": False, "error": str(exc)})
            continue
        checked.append(
            {
                "config": str(path),
                "ok": True,
                "experiment": exp.name,
                "controllers": [{"name": c.name, "type": c.type} for c in exp.controllers],
            }
        )
        if not (json_ or quiet):
            say(f"{path}: ok ({exp.name}, {len(exp.controllers)} controller(s))")
    if json_:
        print_json({"configs": checked})
    n_bad = sum(not c["ok"] for c in checked)
    if n_bad:
        if len(checked) > 1:
            warn(f"{n_bad} of {len(checked)} configs are invalid")
        raise typer.Exit(2)


def run(
    configs: Annotated[
        list[Path], typer.Argument(help="Experiment TOML files, or shipped experiment names.")
    ],
    controller: Annotated[
        list[str], typer.Option("--controller", "-c", help="Run only this controller (repeat).")
    ] = [],  # noqa: B006
    out: OutOption = Path("runs"),
    duration: Annotated[
        float | None, typer.Option("--duration", help="Override run.duration_s \\[s].")
    ] = None,
    seed: Annotated[
        int | None, typer.Option("--seed", help="Override run.seed (0 <= seed < 2**63).")
    ] = None,
    set_: Annotated[
        list[str], typer.Option("--set", help="Override a key: dotted.key=value (TOML value).")
    ] = [],  # noqa: B006
    spawn: Annotated[bool, typer.Option("--spawn", help="Stream live to a new viewer.")] = False,
    connect: Annotated[
        str | None, typer.Option("--connect", help="Stream live to a viewer at this URL.")
    ] = None,
    no_record: Annotated[bool, typer.Option("--no-record", help="Write no .rrd files.")] = False,
    quiet: QuietOption = False,
    json_: JsonOption = False,
) -> None:
    """Run experiments: write <out>/<experiment>/ with .rrd, .npz, metrics.json, config.toml.

    A run replaces <out>/<experiment>/ only when that folder is absent or holds a run of the
    same config (with some of the same controllers): nothing in it is lost. Otherwise (a -c,
    --duration, --seed or --set run beside a full one, or the reverse) it writes
    <out>/<experiment>+<hash>/ and says so; --set name=NAME names the folder. Ctrl-C keeps the
    controllers that had finished in <out>/<folder>+interrupted/ and exits 130.
    """
    if spawn and connect:
        raise fail("--spawn and --connect exclude each other")
    loaded = _load_all(configs, controller, set_, duration, seed, out)
    options = {
        "only": controller,
        "record": False if no_record else None,
        "spawn": spawn,
        "connect_url": connect,
    }
    diverged = []
    documents = []
    with _sigterm_as_interrupt():
        for path, exp, resolved in loaded:
            result = _run_one(path, exp, resolved, out, quiet or json_, options)
            for name in result.diverged:
                tr = result.trajectories[name]
                warn(f"{path}: {name} {tr.status}: {tr.failure}")
                diverged.append(name)
            if json_:
                documents.append(_run_document(path, result))
            elif not quiet:
                _print_result(result)
    if json_:
        print_json({"runs": documents})
    if diverged:
        raise typer.Exit(1)


def _run_one(
    path: Path,
    exp: Experiment,
    resolved: dict[str, Any],
    out: Path,
    quiet: bool,
    options: dict[str, Any],
) -> ExperimentResult:
    """Run one loaded experiment; each way it can stop becomes its exit code and one line."""
    from trms_sim.experiment import RunBusyError, RunInterrupted, run_experiment

    try:
        with _Progress(quiet, exp.run.duration_s) as factory:
            return run_experiment(
                exp, resolved, out, base_dir=path.parent, progress_factory=factory, **options
            )
    except RunInterrupted as exc:
        raise fail(f"{path}: {exc}", EXIT_INTERRUPTED) from None
    except (RunBusyError, ViewerError) as exc:  # exit 2: refused before anything ran
        raise fail(str(exc)) from None
    except bad_input_errors() as exc:
        raise fail(f"{path}: {exc}" if str(path) not in str(exc) else str(exc)) from None


def _load_all(
    configs: list[Path],
    controller: list[str],
    set_: list[str],
    duration: float | None,
    seed: int | None,
    out: Path,
) -> list[tuple[Path, Experiment, dict[str, Any]]]:
    """Validate and build every experiment (and the ``--controller`` choice) before any runs."""
    from trms_sim.config import ConfigError
    from trms_sim.experiment import select_controllers

    bad = bad_input_errors()
    loaded = []
    for arg in configs:
        path = resolve_experiment(arg)
        try:
            exp, resolved = _load_checked(path, set_, duration, seed)
        except bad as exc:
            raise fail(str(exc)) from None
        except KeyboardInterrupt:
            raise fail(
                f"{path}: interrupted while checking the config, before any run started; "
                f"nothing was run and nothing written in {out}",
                EXIT_INTERRUPTED,
            ) from None
        try:
            select_controllers(exp, controller)
        except ConfigError as exc:
            raise fail(f"{path}: {exc}") from None
        loaded.append((path, exp, resolved))
    return loaded


def _run_document(path: Path, result: ExperimentResult) -> dict[str, Any]:
    """Return one run's entry of ``trms run --json``."""
    return {
        "config": str(path),
        "experiment": result.name,
        "out_dir": None if result.out_dir is None else str(result.out_dir),
        "left_alone": None if result.left_alone is None else str(result.left_alone),
        "diverged": result.diverged,
        "metrics": result.metrics,
    }


def _print_result(result: ExperimentResult) -> None:
    """Print one run's metrics table and where it was written."""
    from trms_sim.cli.output import print_metrics_table

    print_metrics_table(result.metrics)
    note = ""
    if result.left_alone is not None:
        note = (
            f" ({result.left_alone} holds a run this one does not reproduce and is "
            "left as it was; name a run with --set name=NAME)"
        )
    say(f"wrote {result.out_dir}{note}")


@contextlib.contextmanager
def _sigterm_as_interrupt() -> Iterator[None]:
    """Treat SIGTERM as Ctrl-C while runs go, so both keep what is complete and exit 130."""

    def handler(signum: int, frame: object) -> None:
        raise KeyboardInterrupt

    try:
        previous = signal.signal(signal.SIGTERM, handler)
    except ValueError:  # not the main thread (an embedding caller): leave signals alone
        yield
        return
    try:
        yield
    finally:
        signal.signal(signal.SIGTERM, previous)


class _Progress:
    """A rich progress bar per controller run, shown for runs longer than a second."""

    def __init__(self, quiet: bool, duration_s: float) -> None:
        self.enabled = not quiet and duration_s > 1.0 and sys.stderr.isatty()
        self.bar: Any = None

    def __enter__(self) -> Callable[[str], Callable[[int, int], None]] | None:
        if not self.enabled:
            return None
        from rich.progress import BarColumn, Progress, TextColumn, TimeRemainingColumn

        bar = Progress(
            TextColumn("{task.description}"),
            BarColumn(),
            TextColumn("{task.percentage:>3.0f}%"),
            TimeRemainingColumn(),
            console=err_console,
            transient=True,
        )
        self.bar = bar
        bar.start()

        def factory(name: str) -> Callable[[int, int], None]:
            task = bar.add_task(name, total=1)

            def update(done: int, total: int) -> None:
                bar.update(task, completed=done, total=total)

            return update

        return factory

    def __exit__(self, *exc: object) -> None:
        if self.bar is not None:
            self.bar.stop()


def list_(json_: JsonOption = False) -> None:
    """List the registered controllers with their parameters, and the shipped experiments."""
    import tomllib

    from trms_sim.assets import EXPERIMENTS_DIR
    from trms_sim.controller import describe_params, registry

    controllers: dict[str, Any] = {}
    for key, cls in registry().items():
        rows = describe_params(cls)
        controllers[key] = {
            "class": f"{cls.__module__}.{cls.__name__}",
            "parameters": [{"name": n, "default": d, "description": t} for n, d, t in rows],
        }
        if json_:
            continue
        # A name is never cut: its column is as wide as the longest one; the rest wraps.
        t = table(
            f"controller {key} ({cls.__module__}.{cls.__name__})",
            [
                ("parameter", {"no_wrap": True, "min_width": max(len(r[0]) for r in rows)}),
                ("default", {"overflow": "fold"}),
                ("description", {"overflow": "fold"}),
            ],
        )
        for row in rows:
            add_row(t, row)
        console.print(t)

    files = sorted(EXPERIMENTS_DIR.glob("*.toml"))
    experiments = []
    for path in files:
        try:
            desc = tomllib.loads(path.read_text()).get("description", "")
        except (OSError, tomllib.TOMLDecodeError) as exc:
            raise fail(f"{path}: cannot read the shipped experiment ({exc})") from None
        experiments.append(
            {
                "name": path.stem,
                "file": str(path.relative_to(EXPERIMENTS_DIR.parent)),
                "path": str(path),
                "description": desc,
            }
        )
    if json_:
        print_json({"controllers": controllers, "experiments": experiments})
        return
    # One column holds the name and, under it, the file, so that a narrow terminal or pipe
    # (COLUMNS=50) still fits both whole: the description is the column that wraps.
    width = max((len(e["file"]) for e in experiments), default=4)
    t = table(
        "shipped experiments (run one by name: trms run NAME)",
        [
            ("name / file", {"no_wrap": True, "min_width": width}),
            ("description", {"overflow": "fold"}),
        ],
    )
    for e in experiments:
        add_row(t, [f"{e['name']}\n{e['file']}", e["description"]])
    console.print(t)
