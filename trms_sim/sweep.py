"""Parameter sweeps and Monte Carlo studies: expansion, execution on Dask, aggregation.

A sweep file names one or more base experiments and the config keys to vary (see
``docs/sweeps.md``). :func:`load_sweep` expands it into runs, one per (point, base experiment,
controller); every run carries its own single-controller resolved config (TOML text), so a run
is reproducible with ``trms run`` alone, and its id is the hash of that text. :func:`run_sweep`
executes the runs not yet done on a Dask cluster (or in-process) and writes each run's record
as soon as it completes; :func:`write_results` aggregates the records into one table.

Only the client writes files: workers return their results (and, when recording, the bytes
of the ``.rrd`` and ``.npz`` files), so workers need no shared filesystem with the client.
Dask is imported inside the functions that use it, so ``trms`` starts fast.
"""

from __future__ import annotations

import hashlib
import json
import math
import os
import socket
import tempfile
import time
import tomllib
import traceback
import zlib
from collections.abc import Callable, Iterable, Mapping, Sequence
from dataclasses import dataclass, field
from itertools import product
from pathlib import Path
from typing import Annotated, Any, Literal

import numpy as np
from pydantic import BaseModel, ConfigDict, Field, ValidationError, model_validator

from trms_sim import __version__
from trms_sim.config import (
    ConfigError,
    _model_in,
    apply_overrides,
    dump_toml,
    load_experiment,
    read_toml,
)

__all__ = [
    "VarySpec",
    "SweepSpec",
    "SweepConfig",
    "RunSpec",
    "Sweep",
    "SweepResult",
    "parse_sweep",
    "load_sweep",
    "grid_values",
    "random_values",
    "run_one",
    "run_sweep",
    "start_local_cluster",
    "default_workers",
    "collect_rows",
    "write_results",
    "read_results",
    "flatten_metrics",
    "CONTROLLERS_KEY",
    "STATUSES",
]

CONTROLLERS_KEY = "controllers"
"""The special vary key that selects the controller set of a point (labels, types or tables)."""

STATUSES = ("ok", "diverged", "failed")
"""Run outcomes: ran to the end; the plant left its limits; an exception (error recorded)."""

Finite = Annotated[float, Field(allow_inf_nan=False)]


class _Strict(BaseModel):
    model_config = ConfigDict(extra="forbid", frozen=True, populate_by_name=True)


# ---------------------------------------------------------------------------- schema
class VarySpec(_Strict):
    """One varied key: grid values (``values`` or ``low``/``high``/``num``) or a distribution.

    Units are those of the varied config key (``*_s`` in s, ``*_Nm`` in N·m, factors 1, ...).
    """

    key: str = Field(..., min_length=1, description="dotted key as in --set, or 'controllers'")
    values: list[Any] | None = Field(None, description="grid values, or the choices of 'choice'")
    low: Finite | None = Field(None, description="lower bound (grid, uniform, log_uniform, clip)")
    high: Finite | None = Field(None, description="upper bound (grid, uniform, log_uniform, clip)")
    num: int | None = Field(None, ge=1, description="grid: number of points from low to high")
    spacing: Literal["linear", "log"] = Field("linear", description="grid: linspace or geomspace")
    distribution: Literal["uniform", "normal", "log_uniform", "choice"] | None = Field(
        None, description="random: the distribution ('choice' if only values are given)"
    )
    mean: Finite | None = Field(None, description="normal: mean")
    std: Annotated[float, Field(ge=0, allow_inf_nan=False)] | None = Field(
        None, description="normal: standard deviation"
    )
    integer: bool = Field(False, description="round generated values to integers")


class SweepSpec(_Strict):
    """The ``[sweep]`` table: how points are generated."""

    mode: Literal["grid", "random"] = Field(..., description="Cartesian grid or random draws")
    samples: int | None = Field(None, ge=1, description="random: number of points")
    seed: int = Field(0, ge=0, description="seeds the draws and the derived run seeds")
    vary: list[VarySpec] = Field(..., min_length=1, description="the varied keys")


class SweepConfig(_Strict):
    """A validated sweep file."""

    name: str | None = Field(None, description="sweep name (output folder); the file stem")
    description: str = ""
    base: str | list[str] = Field(..., description="base experiment file(s), relative to here")
    set_: list[str] = Field(
        default_factory=list, alias="set", description="key=value overrides of the base"
    )
    controllers: list[str] | None = Field(
        None, description="run only these controllers of the base (labels or registry keys)"
    )
    sweep: SweepSpec

    @property
    def bases(self) -> list[str]:
        """The base experiment paths as written (relative to the sweep file)."""
        return [self.base] if isinstance(self.base, str) else list(self.base)

    @model_validator(mode="after")
    def _check(self) -> SweepConfig:
        if not self.bases:
            raise ValueError("base: give at least one experiment file")
        for i, item in enumerate(self.set_):
            if "=" not in item:
                raise ValueError(f"set[{i}]: expected key=value, got {item!r}")
        sw = self.sweep
        if sw.mode == "random" and sw.samples is None:
            raise ValueError('sweep.samples: required for mode = "random"')
        if sw.mode == "grid" and sw.samples is not None:
            raise ValueError('sweep.samples: only for mode = "random" (a grid is the product)')
        keys = [v.key for v in sw.vary]
        for i, key in enumerate(keys):
            if key in keys[:i]:
                raise ValueError(f"sweep.vary[{i}].key: {key!r} is varied twice")
        if CONTROLLERS_KEY in keys and self.controllers is not None:
            raise ValueError("controllers: give it or vary the 'controllers' key, not both")
        for i, v in enumerate(sw.vary):
            _check_vary(f"sweep.vary[{i}]", v, sw.mode)
        return self


def _check_vary(where: str, v: VarySpec, mode: str) -> None:
    given = {
        k for k in ("values", "low", "high", "num", "mean", "std") if getattr(v, k) is not None
    }

    def only(allowed: set[str], what: str) -> None:
        extra = sorted(given - allowed)
        if extra:
            raise ValueError(f"{where}.{extra[0]}: not used by {what}")

    if v.key == CONTROLLERS_KEY and v.values is None:
        raise ValueError(f"{where}.values: the 'controllers' key takes values (controller sets)")
    if v.integer and v.values is not None:
        raise ValueError(f"{where}.integer: applies to generated values, not to values = [...]")
    if mode == "grid":
        if v.distribution is not None:
            raise ValueError(
                f'{where}.distribution: only for mode = "random"; a grid uses values or '
                "low/high/num"
            )
        if v.values is not None:
            only({"values"}, "a grid with values")
            if not v.values:
                raise ValueError(f"{where}.values: empty")
            return
        missing = [k for k in ("low", "high", "num") if getattr(v, k) is None]
        if missing:
            raise ValueError(f"{where}.{missing[0]}: a grid needs values, or low, high and num")
        only({"low", "high", "num"}, "a grid")
        if v.spacing == "log" and not (v.low > 0 and v.high > 0):
            raise ValueError(f"{where}.low: spacing = 'log' needs low > 0 and high > 0")
        return
    if v.num is not None or v.spacing != "linear":
        raise ValueError(f"{where}.num: num and spacing are for grids; random draws use samples")
    dist = v.distribution or ("choice" if v.values is not None else None)
    if dist is None:
        raise ValueError(
            f'{where}.distribution: required for mode = "random" '
            "(uniform | normal | log_uniform | choice)"
        )
    if dist == "choice":
        if not v.values:
            raise ValueError(f"{where}.values: 'choice' needs a non-empty list of values")
        only({"values"}, "'choice'")
    elif dist in ("uniform", "log_uniform"):
        for k in ("low", "high"):
            if getattr(v, k) is None:
                raise ValueError(f"{where}.{k}: required for {dist!r}")
        only({"low", "high"}, repr(dist))
        if v.low > v.high:
            raise ValueError(f"{where}.high: must be >= low ({v.low}), got {v.high}")
        if dist == "log_uniform" and v.low <= 0:
            raise ValueError(f"{where}.low: 'log_uniform' needs low > 0, got {v.low}")
    else:  # normal, optionally clipped to [low, high]
        for k in ("mean", "std"):
            if getattr(v, k) is None:
                raise ValueError(f"{where}.{k}: required for 'normal'")
        only({"mean", "std", "low", "high"}, "'normal'")
        if v.low is not None and v.high is not None and v.low > v.high:
            raise ValueError(f"{where}.high: must be >= low ({v.low}), got {v.high}")


def _sweep_error(source: str, exc: ValidationError) -> str:
    """One line naming the file and the key of the first validation error."""
    errors = exc.errors()
    # An unknown key first: it is usually a typo, and explains the "missing" errors with it.
    e = next((x for x in errors if x["type"] == "extra_forbidden"), errors[0])
    loc = e["loc"]
    key = "".join(f"[{p}]" if isinstance(p, int) else f".{p}" for p in loc).lstrip(".")
    msg = e["msg"]
    if e["type"] == "extra_forbidden":
        allowed = _allowed_keys(loc)
        msg = "unknown key" + (f"; allowed: {', '.join(allowed)}" if allowed else "")
    elif e["type"] == "value_error":
        msg = msg.removeprefix("Value error, ")
        if not key:
            return f"{source}: {msg}"  # our validators name the key in the message
    elif "input" in e and not isinstance(e["input"], dict | list):
        msg += f" (got {e['input']!r})"
    more = f" (+{len(errors) - 1} more)" if len(errors) > 1 else ""
    return f"{source}: {key or '<top level>'}: {msg}{more}"


def _allowed_keys(loc: Sequence[Any]) -> list[str]:
    model: Any = SweepConfig
    for p in list(loc)[:-1]:
        if isinstance(p, int) or not hasattr(model, "model_fields"):
            continue
        fields = {(f.alias or n): f for n, f in model.model_fields.items()}
        model = _model_in(fields[p].annotation) if p in fields else None
    if not hasattr(model, "model_fields"):
        return []
    return [f.alias or n for n, f in model.model_fields.items()]


def parse_sweep(data: Mapping[str, Any], source: str = "<sweep>") -> SweepConfig:
    """Validate a sweep mapping (the schema only; the base experiments are not read).

    Raises:
        ConfigError: one line naming ``source`` and the key.
    """
    try:
        return SweepConfig.model_validate(dict(data))
    except ValidationError as exc:
        raise ConfigError(_sweep_error(source, exc)) from None


# ---------------------------------------------------------------------------- values
def _py(v: Any) -> Any:
    """Return a numpy scalar as the plain Python value (so TOML and JSON see int/float)."""
    return v.item() if isinstance(v, np.generic) else v


def grid_values(v: VarySpec) -> list[Any]:
    """Return the grid values of one key, in the key's unit: ``values``, or linspace/geomspace.

    With ``integer = true`` the values are rounded and repeats dropped (order kept).
    """
    if v.values is not None:
        return list(v.values)
    fn = np.geomspace if v.spacing == "log" else np.linspace
    vals = [float(x) for x in fn(v.low, v.high, v.num)]
    vals[0], vals[-1] = float(v.low), float(v.high)  # exact ends, whatever geomspace rounds
    if v.integer:
        vals = list(dict.fromkeys(int(round(x)) for x in vals))
    return vals


def random_values(v: VarySpec, seed: int, n: int) -> list[Any]:
    """Return ``n`` seeded draws of one key, in the key's unit.

    Each key draws from its own stream, seeded by (seed, CRC-32 of the key), so adding,
    removing or reordering other keys leaves a key's draws unchanged. Draws lie in
    [low, high] for uniform and log-uniform (and for normal when both clip bounds are given).
    """
    rng = np.random.default_rng(np.random.SeedSequence([seed, zlib.crc32(v.key.encode())]))
    dist = v.distribution or "choice"
    if dist == "choice":
        idx = rng.integers(0, len(v.values), size=n)
        return [v.values[i] for i in idx]
    if dist == "uniform":
        x = rng.uniform(v.low, v.high, size=n)
    elif dist == "log_uniform":
        x = np.exp(rng.uniform(math.log(v.low), math.log(v.high), size=n))
        x = np.clip(x, v.low, v.high)  # exp(log(low)) may round just below low
    else:
        x = rng.normal(v.mean, v.std, size=n)
        x = np.clip(x, -np.inf if v.low is None else v.low, np.inf if v.high is None else v.high)
    if v.integer:
        return [int(round(float(a))) for a in x]
    return [float(a) for a in x]


def _points(spec: SweepSpec) -> list[dict[str, Any]]:
    keys = [v.key for v in spec.vary]
    if spec.mode == "grid":
        axes = [grid_values(v) for v in spec.vary]
        return [dict(zip(keys, combo, strict=True)) for combo in product(*axes)]
    cols = [random_values(v, spec.seed, spec.samples) for v in spec.vary]
    return [{k: col[i] for k, col in zip(keys, cols, strict=True)} for i in range(spec.samples)]


def _toml_value(v: Any) -> str:
    """Return a value in TOML inline syntax, the form ``apply_overrides`` parses."""
    v = _py(v)
    if isinstance(v, bool):
        return "true" if v else "false"
    if isinstance(v, int):
        return str(v)
    if isinstance(v, float):
        if math.isnan(v):
            return "nan"
        if math.isinf(v):
            return "inf" if v > 0 else "-inf"
        return repr(v)
    if isinstance(v, str):
        return json.dumps(v, ensure_ascii=False)  # a JSON string is a TOML basic string
    if isinstance(v, list | tuple):
        return "[" + ", ".join(_toml_value(x) for x in v) + "]"
    if isinstance(v, Mapping):
        items = ", ".join(f"{json.dumps(str(k))} = {_toml_value(x)}" for k, x in v.items())
        return "{" + items + "}"
    raise ConfigError(f"cannot write {type(v).__name__} value {v!r} as TOML")


def _label(v: Any) -> Any:
    """Return a varied value as a table cell: scalars as are, lists/tables as JSON."""
    v = _py(v)
    if v is None or isinstance(v, bool | int | float | str):
        return v
    if isinstance(v, list | tuple) and all(isinstance(x, str) for x in v):
        return ",".join(v)  # a controller set reads best as impc,dob_mpc
    return json.dumps(v, sort_keys=True)


# ---------------------------------------------------------------------------- expansion
@dataclass(frozen=True)
class RunSpec:
    """One run of a sweep: a (point, base experiment, controller) triple.

    Attributes:
        run_id: 16 hex digits, the SHA-256 of ``config_toml`` (config and controller).
        index: position in the expansion (``--limit N`` keeps indices < N).
        point: index of the varied point (shared by its base experiments and controllers).
        experiment: the base experiment's name.
        controller: the controller's label; controller_type: its registry key.
        seed: the run seed (run.seed) of the run.
        varied: the varied keys and this run's values.
        config_toml: the resolved single-controller experiment config (TOML text).
        base_dir: folder of the base experiment, where its relative files are resolved.
    """

    run_id: str
    index: int
    point: int
    experiment: str
    controller: str
    controller_type: str
    seed: int
    varied: dict[str, Any]
    config_toml: str
    base_dir: str


@dataclass
class Sweep:
    """An expanded sweep: its config, the runs in order and the varied keys (table columns)."""

    name: str
    path: Path
    config: SweepConfig
    runs: list[RunSpec]
    keys: list[str]
    scales: dict[str, str]
    n_points: int
    n_total: int = 0
    source_text: str = ""

    @property
    def unique_runs(self) -> list[RunSpec]:
        """The runs to execute: the first of each run id (identical configs run once)."""
        seen: dict[str, RunSpec] = {}
        for r in self.runs:
            seen.setdefault(r.run_id, r)
        return list(seen.values())


def _override(data: dict[str, Any], key: str, value: Any, where: str) -> dict[str, Any]:
    try:
        return apply_overrides(data, [f"{key}={_toml_value(value)}"], source="")
    except ConfigError as exc:
        detail = str(exc).removeprefix(": ").removeprefix("--set ")
        raise ConfigError(f"{where}: {detail}") from None


def _select_controllers(
    controllers: list[dict[str, Any]], wanted: Any, where: str
) -> list[dict[str, Any]]:
    """Pick controllers by label or registry key; a table (or unknown key) adds a new one."""
    items = wanted if isinstance(wanted, list | tuple) else [wanted]
    chosen = []
    for item in items:
        if isinstance(item, Mapping):
            chosen.append(dict(item))
            continue
        if not isinstance(item, str):
            raise ConfigError(f"{where}: expected controller names or tables, got {item!r}")
        match = [c for c in controllers if c.get("label") == item]
        match = match or [c for c in controllers if c.get("type") == item]
        chosen.append(dict(match[0]) if match else {"type": item})
    if not chosen:
        raise ConfigError(f"{where}: an empty controller set")
    return chosen


def _fixes_seed(overrides: Iterable[str]) -> bool:
    return any(o.partition("=")[0].strip() == "run.seed" for o in overrides)


def load_sweep(path: str | Path, overrides: Sequence[str] = (), limit: int | None = None) -> Sweep:
    """Read, validate and expand a sweep file.

    Args:
        path: the sweep TOML file.
        overrides: ``key=value`` overrides of the base experiment(s), applied after the sweep's
            own ``set`` and before the varied keys (as ``--set`` in ``trms run``).
        limit: keep only the first ``limit`` runs of the expansion.

    Every run's config is validated here, before anything runs.

    Raises:
        ConfigError: one line naming the sweep file (and the base file) and the key.
    """
    from trms_sim.config import parse_experiment
    from trms_sim.experiment import derived_seed

    path = Path(path)
    src = str(path)
    cfg = parse_sweep(read_toml(path), src)
    spec = cfg.sweep
    keys = [v.key for v in spec.vary]
    seed_fixed = "run.seed" in keys or _fixes_seed([*cfg.set_, *overrides])
    bases = []
    for rel in cfg.bases:
        bpath = Path(os.path.normpath(path.parent / rel))
        try:
            exp, data = load_experiment(bpath, [*cfg.set_, *overrides])
        except ConfigError as exc:
            raise ConfigError(f"{src}: base: {exc}") from None
        bases.append((bpath, exp.name, data))
    names = [b[1] for b in bases]
    if len(set(names)) != len(names):
        raise ConfigError(f"{src}: base: experiment names must be unique, got {names}")

    points = _points(spec)
    runs: list[RunSpec] = []
    n_total = 0
    for p, point in enumerate(points):
        seed = None if seed_fixed else derived_seed(spec.seed, p)
        for bpath, bname, base in bases:
            data = base
            for j, (key, value) in enumerate(point.items()):
                if key != CONTROLLERS_KEY:
                    data = _override(data, key, value, f"{src}: sweep.vary[{j}].key")
            wanted = point.get(CONTROLLERS_KEY, cfg.controllers)
            if wanted is not None:
                where = (
                    f"{src}: sweep.vary[{keys.index(CONTROLLERS_KEY)}].values"
                    if CONTROLLERS_KEY in point
                    else f"{src}: controllers"
                )
                data = dict(
                    data, controllers=_select_controllers(data["controllers"], wanted, where)
                )
            if seed is not None:
                data = dict(data, run=dict(data.get("run") or {}, seed=seed))
            shown = ", ".join(f"{k}={_label(v)}" for k, v in point.items())
            exp = parse_experiment(data, f"{src} (base {bpath}; point {p}: {shown})")
            for cdata, cc in zip(data["controllers"], exp.controllers, strict=True):
                n_total += 1
                if limit is not None and len(runs) >= limit:
                    continue
                text = dump_toml(dict(data, controllers=[cdata]))
                runs.append(
                    RunSpec(
                        run_id=hashlib.sha256(text.encode()).hexdigest()[:16],
                        index=len(runs),
                        point=p,
                        experiment=bname,
                        controller=cc.name,
                        controller_type=cc.type,
                        seed=exp.run.seed,
                        varied={k: point[k] for k in keys},
                        config_toml=text,
                        base_dir=str(bpath.parent.resolve()),
                    )
                )
    scales = {}
    for v in spec.vary:
        numeric = v.values is None or all(
            isinstance(_py(x), int | float) and not isinstance(x, bool) for x in v.values
        )
        logish = v.spacing == "log" or v.distribution == "log_uniform"
        scales[v.key] = "log" if logish else ("linear" if numeric else "category")
    return Sweep(
        name=cfg.name or path.stem,
        path=path,
        config=cfg,
        runs=runs,
        keys=keys,
        scales=scales,
        n_points=len(points),
        n_total=n_total,
        source_text=path.read_text(),
    )


# ---------------------------------------------------------------------------- one run
def _spec_dict(run: RunSpec, sweep_name: str, record: bool) -> dict[str, Any]:
    return {
        "run_id": run.run_id,
        "sweep": sweep_name,
        "experiment": run.experiment,
        "controller": run.controller,
        "controller_type": run.controller_type,
        "seed": run.seed,
        "varied": run.varied,
        "config_toml": run.config_toml,
        "base_dir": run.base_dir,
        "record": record,
    }


def _record(spec: Mapping[str, Any], **kw: Any) -> dict[str, Any]:
    rec = {k: spec[k] for k in ("run_id", "sweep", "experiment", "controller", "controller_type")}
    rec.update(seed=spec["seed"], varied=dict(spec["varied"]), status="failed", error=None)
    rec.update(metrics=None, config_toml=spec["config_toml"], version=__version__)
    rec.update(kw)
    return rec


def run_one(spec: Mapping[str, Any]) -> dict[str, Any]:
    """Run one sweep run (the Dask task); never raises.

    Args:
        spec: the run (see :class:`RunSpec`) as a plain dict, plus ``record`` (bool).

    Returns:
        The run record: ids, seed, varied values, ``status`` (ok | diverged | failed),
        ``error`` (the divergence cause or the exception, else None), ``metrics`` (as in
        ``metrics.json``, or None), ``wall_time_s`` and ``cpu_time_s`` (of this process) [s],
        ``host``, ``pid``, the config, and
        with ``record`` the file contents under ``files`` (``rrd``/``npz`` bytes).
    """
    t0, c0 = time.perf_counter(), time.process_time()
    rec = _record(spec, host=socket.gethostname(), pid=os.getpid())
    tmp = None
    try:
        # Imported here: the task runs on workers, and the client need not load the plant.
        from trms_sim.config import parse_experiment
        from trms_sim.experiment import run_controller
        from trms_sim.metrics import metrics
        from trms_sim.model import nominal_model
        from trms_sim.params import TABLE1

        exp = parse_experiment(tomllib.loads(spec["config_toml"]), f"run {spec['run_id']}")
        cc = exp.controllers[0]
        recorder = None
        if spec.get("record"):
            from trms_sim.recording import Recorder

            tmp = Path(tempfile.mkdtemp(prefix="trms-sweep-"))
            recorder = Recorder(
                tmp / "run.rrd",
                recording_name=f"{spec['sweep']}/{spec['run_id']}/{cc.name}",
                rig_rate_hz=exp.recording.rig_rate_hz,
            )
        # run_controller pins BLAS to one thread, so a worker's floats equal an in-process run's.
        traj = run_controller(
            exp,
            cc,
            base_dir=Path(spec["base_dir"]),
            recorder=recorder,
            config_toml=spec["config_toml"],
        )
        lim = nominal_model(TABLE1)
        rec.update(status=traj.status, error=traj.failure)
        rec["metrics"] = metrics(traj, lim.u_min, lim.u_max)
        if tmp is not None:
            traj.save(tmp / "run.npz")
            rec["files"] = {s: (tmp / f"run.{s}").read_bytes() for s in ("rrd", "npz")}
    except Exception as exc:  # a failed run is a result; it must not take the sweep down
        rec.update(status="failed", error=f"{type(exc).__name__}: {exc}", metrics=None)
        rec["traceback"] = traceback.format_exc(limit=-8)
    finally:
        if tmp is not None:
            for f in tmp.iterdir():
                f.unlink()
            tmp.rmdir()
    rec["wall_time_s"] = time.perf_counter() - t0
    rec["cpu_time_s"] = time.process_time() - c0  # below wall time when the core is shared
    return rec


# ---------------------------------------------------------------------------- files
def _write_atomic(path: Path, data: bytes) -> None:
    # tmp + rename in the same folder: a reader (or a resume) sees the whole file or none.
    tmp = path.with_name(f".{path.name}.tmp-{os.getpid()}")
    tmp.write_bytes(data)
    os.replace(tmp, path)


def _json_bytes(doc: Any) -> bytes:
    return (json.dumps(doc, indent=2, allow_nan=True, default=_py) + "\n").encode()


def _save_record(runs_dir: Path, rec: dict[str, Any]) -> None:
    files = rec.pop("files", None) or {}
    for suffix, blob in files.items():  # the data first: a record on disk implies its files
        _write_atomic(runs_dir / f"{rec['run_id']}.{suffix}", blob)
    _write_atomic(runs_dir / f"{rec['run_id']}.json", _json_bytes(rec))


def _load_record(path: Path) -> dict[str, Any] | None:
    try:
        return json.loads(path.read_text())
    except (OSError, ValueError):
        return None  # missing or unreadable: the run is not done


# ---------------------------------------------------------------------------- execution
def default_workers() -> int:
    """Return the default number of local workers: the CPU cores this process may use."""
    try:
        return max(1, len(os.sched_getaffinity(0)))
    except AttributeError:  # not Linux
        return max(1, os.cpu_count() or 1)


def start_local_cluster(n_workers: int = 2) -> Any:
    """Start a Dask LocalCluster of ``n_workers`` processes with one thread each.

    One thread per process: a closed-loop run is single-threaded Python, and MuJoCo and the
    solvers hold the GIL for most of it, so threads would not run in parallel. Worker BLAS
    threads are pinned to one by Dask's nanny (``distributed.nanny.pre-spawn-environ``).
    """
    import logging

    from distributed import LocalCluster

    return LocalCluster(
        n_workers=n_workers,
        threads_per_worker=1,
        processes=True,
        dashboard_address=None,
        # The scheduler's HTTP server (health, metrics) on a free port, not on 8787, which
        # another cluster on this machine may hold.
        scheduler_kwargs={"dashboard_address": ":0"},
        silence_logs=logging.ERROR,
    )


@dataclass
class SweepResult:
    """What :func:`run_sweep` did: counts, and where the outputs are."""

    out_dir: Path
    n_runs: int
    n_skipped: int
    n_executed: int
    status_counts: dict[str, int]
    results_parquet: Path
    results_csv: Path
    wall_time_s: float
    failed: list[dict[str, Any]] = field(default_factory=list)


def run_sweep(
    sweep: Sweep,
    out: Path,
    *,
    client: Any = None,
    record: bool = False,
    retry_failed: bool = False,
    on_start: Callable[[int, int], None] | None = None,
    on_done: Callable[[dict[str, Any]], None] | None = None,
) -> SweepResult:
    """Run the sweep's runs that are not done yet and write ``<out>/<sweep>/``.

    Args:
        sweep: the expanded sweep (:func:`load_sweep`).
        out: output root; the sweep writes ``<out>/<sweep.name>/``.
        client: a ``distributed.Client``; None runs in this process, one run after another.
        record: keep every run's ``.rrd`` and ``.npz`` beside its record.
        retry_failed: also re-run runs recorded as ``failed`` (not ``diverged``).
        on_start: called once with (runs to execute, runs skipped).
        on_done: called with each run's record as it completes.

    A run is done when ``runs/<run_id>.json`` exists (resume). Each record is written as soon
    as its run completes; the tables are rewritten at the end, even after an interrupt.
    """
    t0 = time.perf_counter()
    sweep_dir = out / sweep.name
    runs_dir = sweep_dir / "runs"
    runs_dir.mkdir(parents=True, exist_ok=True)
    _write_atomic(sweep_dir / "sweep.toml", sweep.source_text.encode())
    _write_atomic(sweep_dir / "sweep.json", _json_bytes(_manifest(sweep)))

    todo, skipped = [], 0
    for run in sweep.unique_runs:
        rec = _load_record(runs_dir / f"{run.run_id}.json")
        if rec is not None and not (retry_failed and rec.get("status") == "failed"):
            skipped += 1
        else:
            todo.append(_spec_dict(run, sweep.name, record))
    if on_start is not None:
        on_start(len(todo), skipped)

    failed: list[dict[str, Any]] = []

    def done(rec: dict[str, Any]) -> None:
        _save_record(runs_dir, rec)
        if rec["status"] == "failed":
            failed.append(rec)
        if on_done is not None:
            on_done(rec)

    try:
        if client is None:
            for spec in todo:
                done(run_one(spec))
        else:
            _run_on_dask(client, todo, done)
    finally:
        parquet, csv = write_results(sweep, sweep_dir)
    rows = collect_rows(sweep, sweep_dir)
    counts = {s: sum(r["status"] == s for r in rows) for s in STATUSES}
    return SweepResult(
        out_dir=sweep_dir,
        n_runs=len(sweep.runs),
        n_skipped=skipped,
        n_executed=len(todo),
        status_counts=counts,
        results_parquet=parquet,
        results_csv=csv,
        wall_time_s=time.perf_counter() - t0,
        failed=failed,
    )


def _run_on_dask(client: Any, todo: list[dict[str, Any]], done: Callable[[dict], None]) -> None:
    from distributed import as_completed

    futures = {}
    for spec in todo:
        # pure=False: a re-run must execute, never reuse a result the scheduler still holds.
        fut = client.submit(run_one, spec, key=f"trms-run-{spec['run_id']}", pure=False)
        futures[fut.key] = (fut, spec)
    try:
        for fut in as_completed([f for f, _ in futures.values()]):
            spec = futures[fut.key][1]
            try:
                rec = fut.result()
            except Exception as exc:  # the worker died (e.g. KilledWorker): record, go on
                rec = _record(spec, status="failed", error=f"{type(exc).__name__}: {exc}")
            fut.release()
            done(rec)
    finally:
        client.cancel([f for f, _ in futures.values()])


def _manifest(sweep: Sweep) -> dict[str, Any]:
    import platform

    return {
        "sweep": sweep.name,
        "description": sweep.config.description,
        "source": str(sweep.path),
        "mode": sweep.config.sweep.mode,
        "keys": sweep.keys,
        "scales": sweep.scales,
        "n_points": sweep.n_points,
        "n_runs_total": sweep.n_total,
        "n_runs": len(sweep.runs),
        "version": __version__,
        "python": platform.python_version(),
    }


# ---------------------------------------------------------------------------- table
def flatten_metrics(m: Mapping[str, Any] | None, prefix: str = "") -> dict[str, Any]:
    """Flatten a metrics dict to ``group.key`` columns (``rmse.x1``); lists are dropped.

    ``status`` and ``failure`` are left out: the table has its own status and error columns.
    """
    out: dict[str, Any] = {}
    for k, v in (m or {}).items():
        if not prefix and k in ("status", "failure"):
            continue
        name = f"{prefix}{k}"
        if isinstance(v, Mapping):
            out.update(flatten_metrics(v, f"{name}."))
        elif not isinstance(v, list | tuple):
            out[name] = v
    return out


FIXED_COLUMNS = ("run_id", "index", "point", "experiment", "controller", "controller_type")


def collect_rows(sweep: Sweep, sweep_dir: Path) -> list[dict[str, Any]]:
    """Return one table row per run of the expansion that has a record, in expansion order."""
    runs_dir = sweep_dir / "runs"
    cache: dict[str, dict[str, Any] | None] = {}
    rows = []
    for run in sweep.runs:
        if run.run_id not in cache:
            cache[run.run_id] = _load_record(runs_dir / f"{run.run_id}.json")
        rec = cache[run.run_id]
        if rec is None:
            continue
        row = {k: getattr(run, k) for k in FIXED_COLUMNS}
        row.update({k: _label(v) for k, v in run.varied.items()})
        row.update(seed=run.seed, status=rec.get("status"), error=rec.get("error"))
        row["wall_time_s"] = rec.get("wall_time_s")
        row.update(flatten_metrics(rec.get("metrics")))
        rows.append(row)
    return rows


def _column(values: list[Any]) -> Any:
    import pyarrow as pa

    present = [v for v in values if v is not None]
    if present and all(isinstance(v, bool) for v in present):
        return pa.array(values, type=pa.bool_())
    if present and all(isinstance(v, int) and not isinstance(v, bool) for v in present):
        return pa.array(values, type=pa.int64())
    if all(isinstance(v, int | float) and not isinstance(v, bool) for v in present):
        return pa.array([None if v is None else float(v) for v in values], type=pa.float64())
    return pa.array([None if v is None else str(v) for v in values], type=pa.string())


def write_results(sweep: Sweep, sweep_dir: Path) -> tuple[Path, Path]:
    """Write ``results.parquet`` and ``results.csv``: one row per run with a record.

    Columns: run_id, index, point, experiment, controller, controller_type, the varied keys,
    seed, status, error, wall_time_s [s], then the flattened metrics (``rmse.x1`` [rad], ...).
    The parquet file's metadata (``trms_sweep``) names the varied keys and their scales.
    """
    import pyarrow as pa
    import pyarrow.csv as pacsv
    import pyarrow.parquet as pq

    rows = collect_rows(sweep, sweep_dir)
    cols: dict[str, None] = dict.fromkeys(
        [*FIXED_COLUMNS, *sweep.keys, "seed", "status", "error", "wall_time_s"]
    )
    for r in rows:
        cols.update(dict.fromkeys(r))
    table = pa.table({c: _column([r.get(c) for r in rows]) for c in cols})
    meta = {"name": sweep.name, "keys": sweep.keys, "scales": sweep.scales}
    table = table.replace_schema_metadata({"trms_sweep": json.dumps(meta)})
    parquet, csv = sweep_dir / "results.parquet", sweep_dir / "results.csv"
    tmp = parquet.with_name(f".{parquet.name}.tmp-{os.getpid()}")
    pq.write_table(table, tmp)
    os.replace(tmp, parquet)
    tmp = csv.with_name(f".{csv.name}.tmp-{os.getpid()}")
    pacsv.write_csv(table, tmp)
    os.replace(tmp, csv)
    return parquet, csv


def read_results(sweep_dir: str | Path) -> tuple[dict[str, list[Any]], dict[str, Any]]:
    """Read a sweep's ``results.parquet``: columns as lists, and the sweep metadata.

    Raises:
        ConfigError: the folder has no readable results table.
    """
    import pyarrow.parquet as pq

    path = Path(sweep_dir) / "results.parquet"
    if not path.is_file():
        raise ConfigError(f"{sweep_dir}: no results.parquet (run `trms sweep` first)")
    try:
        table = pq.read_table(path)
    except Exception as exc:  # pyarrow raises several types for a damaged file
        raise ConfigError(f"{path}: cannot read the table ({exc.__class__.__name__})") from None
    raw = (table.schema.metadata or {}).get(b"trms_sweep", b"{}")
    meta = json.loads(raw)
    return {c: table.column(c).to_pylist() for c in table.column_names}, meta


# ---------------------------------------------------------------------------- report
REPORT_METRICS = (
    ("rmse.x1", "RMSE x1 [rad]"),
    ("rmse.x2", "RMSE x2 [rad]"),
    ("iae.x1", "IAE x1 [rad·s]"),
    ("iae.x2", "IAE x2 [rad·s]"),
    ("overshoot_percent.x1", "overshoot x1 [%]"),
    ("overshoot_percent.x2", "overshoot x2 [%]"),
    ("d_rmse.d1", "d̂ RMSE d1 [rad/s²]"),
    ("d_rmse.d2", "d̂ RMSE d2 [rad/s²]"),
    ("saturation_fraction.u1", "saturated u1 [1]"),
    ("saturation_fraction.u2", "saturated u2 [1]"),
)
"""Metrics the report plots (column, axis label), where the table has finite values."""


def _floats(values: list[Any]) -> np.ndarray:
    return np.array([np.nan if v is None else float(v) for v in values], dtype=float)


def _safe_name(key: str) -> str:
    return "".join(c if c.isalnum() or c in "._-" else "_" for c in key)


def report_plots(sweep_dir: str | Path, out_dir: str | Path | None = None) -> list[Path]:
    """Plot a sweep's saved table (headless, Agg): PNG files, returned in order written.

    * ``distributions.png``: box plots of each metric per controller (per experiment and
      controller when the sweep has several bases), over the runs that ended ``ok``;
    * ``vs_<key>.png`` per varied key: each metric against the key, one colour per
      controller; runs that diverged or failed are marked with a red x at the top.

    Args:
        sweep_dir: the sweep's output folder (holding ``results.parquet``).
        out_dir: where the PNGs go; ``<sweep_dir>/report`` by default.

    Raises:
        ConfigError: no readable results table in ``sweep_dir``.
    """
    import matplotlib

    matplotlib.use("Agg")  # headless: no display, and no GUI backend import
    import matplotlib.pyplot as plt

    cols, meta = read_results(sweep_dir)
    out = Path(out_dir) if out_dir is not None else Path(sweep_dir) / "report"
    out.mkdir(parents=True, exist_ok=True)
    n = len(cols.get("run_id", []))
    if n == 0:
        raise ConfigError(f"{sweep_dir}: results.parquet has no runs")
    several = len(set(cols["experiment"])) > 1
    groups_of = [
        f"{e}/{c}" if several else c
        for e, c in zip(cols["experiment"], cols["controller"], strict=True)
    ]
    groups = list(dict.fromkeys(groups_of))
    gidx = np.array([groups.index(g) for g in groups_of])
    ok = np.array([s == "ok" for s in cols["status"]])
    chosen = [
        (c, label)
        for c, label in REPORT_METRICS
        if c in cols and np.isfinite(_floats(cols[c])[ok]).any()
    ]
    colours = plt.rcParams["axes.prop_cycle"].by_key()["color"]
    name = meta.get("name", Path(sweep_dir).name)
    written = []

    def grid(k: int) -> tuple[Any, list[Any]]:
        ncols = min(4, k)
        nrows = math.ceil(k / ncols)
        fig, axes = plt.subplots(nrows, ncols, figsize=(4.2 * ncols, 3.4 * nrows), squeeze=False)
        for ax in axes.flat[k:]:
            ax.set_visible(False)
        return fig, list(axes.flat)

    if chosen:
        fig, axes = grid(len(chosen))
        for ax, (c, label) in zip(axes, chosen, strict=False):
            y = _floats(cols[c])
            data = [y[ok & (gidx == g) & np.isfinite(y)] for g in range(len(groups))]
            ax.boxplot(data, showfliers=True)
            ax.set_xticks(range(1, len(groups) + 1), groups, rotation=20 if several else 0)
            ax.set_title(label, fontsize=10)
            ax.grid(alpha=0.3)
        counts = "; ".join(
            f"{g}: {int(np.sum(ok & (gidx == i)))}/{int(np.sum(gidx == i))} ok"
            for i, g in enumerate(groups)
        )
        fig.suptitle(f"{name}: metric distributions over the runs that ended ok ({counts})")
        fig.tight_layout()
        path = out / "distributions.png"
        fig.savefig(path, dpi=110)
        plt.close(fig)
        written.append(path)

    for key in meta.get("keys") or []:
        if key not in cols or not chosen:
            continue
        scale = meta.get("scales", {}).get(key, "linear")
        raw = cols[key]
        if scale == "category" or not all(v is None or isinstance(v, int | float) for v in raw):
            cats = list(dict.fromkeys(str(v) for v in raw))
            x = np.array([cats.index(str(v)) for v in raw], dtype=float)
        else:
            cats, x = None, _floats(raw)
        fig, axes = grid(len(chosen))
        for ax, (c, label) in zip(axes, chosen, strict=False):
            y = _floats(cols[c])
            for g, gname in enumerate(groups):
                sel = ok & (gidx == g)
                jitter = 0.08 * (g - (len(groups) - 1) / 2) if cats is not None else 0.0
                ax.scatter(
                    x[sel] + jitter,
                    y[sel],
                    s=12,
                    alpha=0.7,
                    label=gname,
                    color=colours[g % len(colours)],
                )
                fin = sel & np.isfinite(y)
                ux = np.unique(x[fin])
                if 1 < len(ux) <= 30:  # a grid: join the per-value medians
                    med = [np.median(y[fin & (x == u)]) for u in ux]
                    ax.plot(ux + jitter, med, "-", lw=1, color=colours[g % len(colours)])
            bad = ~ok
            if bad.any():
                ax.plot(
                    x[bad],
                    np.ones(int(bad.sum())),
                    "x",
                    color="red",
                    ms=6,
                    transform=ax.get_xaxis_transform(),
                    clip_on=False,
                    label="diverged/failed",
                )
            if cats is not None:
                ax.set_xticks(range(len(cats)), cats, rotation=20)
            elif scale == "log":
                ax.set_xscale("log")
            ax.set_xlabel(key, fontsize=8)
            ax.set_title(label, fontsize=10)
            ax.grid(alpha=0.3)
        handles, labels = axes[0].get_legend_handles_labels()
        fig.legend(handles, labels, loc="upper right", fontsize=8)
        fig.suptitle(f"{name}: metrics against {key}")
        fig.tight_layout(rect=(0, 0, 0.92, 1))
        path = out / f"vs_{_safe_name(key)}.png"
        fig.savefig(path, dpi=110)
        plt.close(fig)
        written.append(path)
    return written
