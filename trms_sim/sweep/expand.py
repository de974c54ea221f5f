"""Expansion of a sweep into runs: grid and random values, one resolved config per run."""

from __future__ import annotations

import hashlib
import json
import math
import zlib
from collections.abc import Iterable, Mapping, Sequence
from dataclasses import dataclass
from itertools import product
from pathlib import Path
from typing import Any, TypeVar

import numpy as np

from trms_sim.config import ConfigError, apply_overrides, dump_toml, load_bases, read_toml
from trms_sim.jsonio import dumps
from trms_sim.sweep.spec import CONTROLLERS_KEY, SweepConfig, SweepSpec, VarySpec, parse_sweep

T = TypeVar("T")

__all__ = [
    "RunSpec",
    "Sweep",
    "load_sweep",
    "grid_values",
    "random_values",
    "plain_value",
    "toml_value",
    "cell_value",
]


# ---------------------------------------------------------------------------- values
def plain_value(v: Any) -> Any:
    """Return a numpy scalar as the plain Python value (so TOML and JSON see int/float).

    Anything else is returned as it is.
    """
    return v.item() if isinstance(v, np.generic) else v


def _given(value: T | None) -> T:
    # The schema's validators (trms_sim.sweep.spec) made every key a mode needs present.
    assert value is not None
    return value


def grid_values(v: VarySpec) -> list[Any]:
    """Return the grid values of one key, in the key's unit: ``values``, or linspace/geomspace.

    With ``integer = true`` the values are rounded and repeats dropped (order kept).
    """
    if v.values is not None:
        return list(v.values)
    low, high, num = _given(v.low), _given(v.high), _given(v.num)
    fn = np.geomspace if v.spacing == "log" else np.linspace
    vals: list[Any] = [float(x) for x in fn(low, high, num)]
    vals[0], vals[-1] = float(low), float(high)  # exact ends, whatever geomspace rounds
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
        values = _given(v.values)
        idx = rng.integers(0, len(values), size=n)
        return [values[i] for i in idx]
    if dist == "uniform":
        x = rng.uniform(_given(v.low), _given(v.high), size=n)
    elif dist == "log_uniform":
        low, high = _given(v.low), _given(v.high)
        x = np.exp(rng.uniform(math.log(low), math.log(high), size=n))
        x = np.clip(x, low, high)  # exp(log(low)) may round just below low
    else:
        x = rng.normal(_given(v.mean), _given(v.std), size=n)
        x = np.clip(x, -np.inf if v.low is None else v.low, np.inf if v.high is None else v.high)
    if v.integer:
        return [int(round(float(a))) for a in x]
    return [float(a) for a in x]


def _points(spec: SweepSpec) -> list[dict[str, Any]]:
    keys = [v.key for v in spec.vary]
    if spec.mode == "grid":
        axes = [grid_values(v) for v in spec.vary]
        return [dict(zip(keys, combo, strict=True)) for combo in product(*axes)]
    samples = _given(spec.samples)
    cols = [random_values(v, spec.seed, samples) for v in spec.vary]
    return [{k: col[i] for k, col in zip(keys, cols, strict=True)} for i in range(samples)]


def toml_value(v: Any) -> str:
    """Return a value in TOML inline syntax, the form ``apply_overrides`` parses.

    Raises:
        ConfigError: the value has no TOML form.
    """
    v = plain_value(v)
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
        return "[" + ", ".join(toml_value(x) for x in v) + "]"
    if isinstance(v, Mapping):
        items = ", ".join(f"{json.dumps(str(k))} = {toml_value(x)}" for k, x in v.items())
        return "{" + items + "}"
    raise ConfigError(f"cannot write {type(v).__name__} value {v!r} as TOML")


def cell_value(v: Any) -> Any:
    """Return a varied value as a table cell: scalars as are, lists/tables as JSON."""
    v = plain_value(v)
    if v is None or isinstance(v, bool | int | float | str):
        return v
    if isinstance(v, list | tuple) and all(isinstance(x, str) for x in v):
        return ",".join(v)  # a controller set reads best as impc,dob_mpc
    return dumps(v, indent=None, sort_keys=True)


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
        return apply_overrides(data, [f"{key}={toml_value(value)}"], source="")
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


def _point_data(
    src: str, cfg: SweepConfig, base: dict[str, Any], point: dict[str, Any], seed: int | None
) -> dict[str, Any]:
    """Return a base experiment's mapping at one sweep point (its controllers chosen).

    ``seed``: the point's derived run seed, or None when the sweep fixes the seed.
    """
    keys = [v.key for v in cfg.sweep.vary]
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
        data = dict(data, controllers=_select_controllers(data["controllers"], wanted, where))
    if seed is not None:
        data = dict(data, run=dict(data.get("run") or {}, seed=seed))
    return data


def _scales(spec: SweepSpec) -> dict[str, str]:
    """Return each varied key's axis scale for the report: log, linear or category."""
    scales = {}
    for v in spec.vary:
        numeric = v.values is None or all(
            isinstance(plain_value(x), int | float) and not isinstance(x, bool) for x in v.values
        )
        logish = v.spacing == "log" or v.distribution == "log_uniform"
        scales[v.key] = "log" if logish else ("linear" if numeric else "category")
    return scales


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
    loaded = load_bases(path, cfg.bases, [*cfg.set_, *overrides], src)
    # The loader names every experiment.
    bases = [(bpath, _given(exp.name), data) for bpath, exp, data in loaded]

    points = _points(spec)
    runs: list[RunSpec] = []
    n_total = 0
    for p, point in enumerate(points):
        seed = None if seed_fixed else derived_seed(spec.seed, p)
        for bpath, bname, base in bases:
            data = _point_data(src, cfg, base, point, seed)
            shown = ", ".join(f"{k}={cell_value(v)}" for k, v in point.items())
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
    return Sweep(
        name=cfg.name or path.stem,
        path=path,
        config=cfg,
        runs=runs,
        keys=keys,
        scales=_scales(spec),
        n_points=len(points),
        n_total=n_total,
        source_text=path.read_text(),
    )
