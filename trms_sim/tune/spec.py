"""The tune file: schema, validation against the controller and the metrics, the search space.

A tune file names one or more base experiments, one controller entry, the parameters to
search (each a range and a scale), an objective (a weighted sum of ``metrics.json`` values
over named experiments and axes) and constraints. :func:`load_tune` validates all of it
before anything runs; every error is one line naming the file and the key.
"""

from __future__ import annotations

import hashlib
import json
import math
import re
import typing
from dataclasses import dataclass
from pathlib import Path
from typing import Annotated, Any, Literal

from pydantic import BaseModel, ConfigDict, Field, ValidationError, model_validator

from trms_sim.config import (
    ConfigError,
    check_bases_and_set,
    dump_toml,
    load_bases,
    read_toml,
    spec_error_line,
)
from trms_sim.metrics import INPUTS, OUTPUTS

__all__ = [
    "METRIC_AXES",
    "ParameterSpec",
    "ObjectiveTerm",
    "MetricBound",
    "Constraints",
    "SearchSpec",
    "TuneConfig",
    "SearchParam",
    "Base",
    "Tune",
    "parse_tune",
    "load_tune",
    "metric_value",
]

Finite = Annotated[float, Field(allow_inf_nan=False)]

METRIC_AXES: dict[str, tuple[str, ...] | None] = {
    **{k: OUTPUTS for k in ("rmse", "iae", "ise", "itae", "max_abs_error", "rmse_vs_hold")},
    **{k: OUTPUTS for k in ("overshoot_percent", "settling_time_2pct_s")},
    **{k: INPUTS for k in ("control_energy", "total_variation", "saturation_fraction")},
    "d_rmse": ("d1", "d2"),
    "compute_time_s": ("p50", "p99", "max"),
    "deadline_s": None,
    "deadline_misses": None,
    "control_steps": None,
    "duration_s": None,
    "solver_fallbacks": None,
}
"""The metrics of ``metrics.json`` (:func:`trms_sim.metrics.metrics`) an objective or a
constraint can name, and their axes (None: a scalar). Units: rmse, max_abs_error [rad];
rmse_vs_hold [1] (the RMSE over that of holding the initial angles); iae
[rad·s]; ise [rad²·s]; itae [rad·s²]; overshoot_percent [%]; settling_time_2pct_s [s];
control_energy [N²·s]; total_variation [N]; saturation_fraction [1]; d_rmse [rad/s²];
compute_time_s [s]; deadline_s [s] (the period deadline_misses counts against);
deadline_misses, control_steps, solver_fallbacks [1]; duration_s [s]."""

_PARAM_NAME = re.compile(r"^([A-Za-z_][A-Za-z0-9_]*)(?:\[(\d+)\])?$")


class _Strict(BaseModel):
    model_config = ConfigDict(extra="forbid", frozen=True, populate_by_name=True)


class ParameterSpec(_Strict):
    """One searched controller parameter: a name, a range (or choices) and a scale."""

    name: str = Field(..., description="a controller parameter, or one element: r_weights[0]")
    low: Finite | None = Field(None, description="lower end of the range, inclusive")
    high: Finite | None = Field(None, description="upper end of the range, inclusive")
    scale: Literal["linear", "log"] = Field("linear", description="uniform in value or in log")
    step: Annotated[float, Field(gt=0, allow_inf_nan=False)] | None = Field(
        None, description="linear only: a grid step from low (integer parameters: 1)"
    )
    choices: list[Any] | None = Field(None, description="the values of a categorical parameter")


class ObjectiveTerm(_Strict):
    """One term: weight · Σ over the experiments and axes of a metric of ``metrics.json``."""

    metric: str = Field(..., description="a metrics.json group, e.g. rmse, iae, control_energy")
    axes: list[str] | None = Field(None, description="its axes (x1, u2, p99, ...); all by default")
    experiments: list[str] | None = Field(None, description="base experiment names; all")
    weight: Finite = Field(1.0, description="multiplies the sum; carries the unit (1/rad, ...)")


class MetricBound(_Strict):
    """A constraint on a metric: every (experiment, axis) value within [min, max]."""

    metric: str = Field(..., description="a metrics.json group")
    axes: list[str] | None = Field(None, description="its axes; all by default")
    experiments: list[str] | None = Field(None, description="base experiment names; all")
    min: Finite | None = Field(None, description="lower bound, in the metric's unit")
    max: Finite | None = Field(None, description="upper bound, in the metric's unit")


class Constraints(_Strict):
    """What makes a trial infeasible (it is recorded and penalised, never the best)."""

    no_divergence: bool = Field(True, description="a run that diverged makes the trial infeasible")
    max_deadline_miss_fraction: Annotated[float, Field(ge=0, le=1)] | None = Field(
        None, description="largest share of control steps over their deadline (wall clock) [1]"
    )
    metric: list[MetricBound] = Field(default_factory=list, description="bounds on metrics")


class SearchSpec(_Strict):
    """The ``[search]`` table: the sampler, its seed and the budget."""

    sampler: Literal["tpe", "cmaes", "random"] = Field("tpe", description="optuna sampler")
    trials: int = Field(32, ge=1, description="the budget: finished trials (--trials overrides)")
    seed: int = Field(0, ge=0, description="seeds the sampler (--seed overrides)")
    startup_trials: int | None = Field(
        None, ge=0, description="TPE/CMA-ES: random trials before the model (optuna's default)"
    )
    evaluate_defaults: bool = Field(
        True, description="trial 0 evaluates the controller's default parameters"
    )
    importance: Literal["fanova", "ped_anova"] = Field(
        "fanova", description="parameter-importance evaluator (fANOVA needs scikit-learn)"
    )
    parameters: list[ParameterSpec] = Field(..., min_length=1, description="searched params")


class ControllerEntry(_Strict):
    """The controller entry: as a ``[[controllers]]`` table of an experiment."""

    type: str = Field(..., description="registry key, e.g. impc or dob_mpc")
    label: str | None = Field(None, description="name of its outputs; the key by default")
    parameters: dict[str, Any] = Field(default_factory=dict, description="fixed parameters")


class TuneConfig(_Strict):
    """A validated tune file (the schema only; see :func:`load_tune` for the rest)."""

    name: str | None = Field(None, description="tune name (output folder); the file stem")
    description: str = ""
    base: str | list[str] = Field(..., description="base experiment file(s), relative to here")
    set_: list[str] = Field(default_factory=list, alias="set", description="key=value overrides")
    controller: ControllerEntry
    search: SearchSpec
    objective: list[ObjectiveTerm] = Field(..., min_length=1, description="the weighted sum")
    constraints: Constraints = Field(default_factory=Constraints)

    @property
    def bases(self) -> list[str]:
        """The base experiment paths as written (relative to the tune file)."""
        return [self.base] if isinstance(self.base, str) else list(self.base)

    @model_validator(mode="after")
    def _check(self) -> TuneConfig:
        check_bases_and_set(self.bases, self.set_)
        names = [p.name for p in self.search.parameters]
        for i, p in enumerate(self.search.parameters):
            where = f"search.parameters[{i}]"
            if p.name in names[:i]:
                raise ValueError(f"{where}.name: {p.name!r} is searched twice")
            _check_parameter(where, p)
        for i, t in enumerate(self.objective):
            _check_metric(f"objective[{i}]", t.metric, t.axes)
        for i, b in enumerate(self.constraints.metric):
            where = f"constraints.metric[{i}]"
            _check_metric(where, b.metric, b.axes)
            if b.min is None and b.max is None:
                raise ValueError(f"{where}.max: give min, max or both")
            if b.min is not None and b.max is not None and b.min > b.max:
                raise ValueError(f"{where}.max: must be >= min ({b.min}), got {b.max}")
        return self


def _check_parameter(where: str, p: ParameterSpec) -> None:
    """Check one searched parameter: choices alone, or a range (low < high, log: low > 0)."""
    if p.choices is not None:
        extra = [k for k in ("low", "high", "step") if getattr(p, k) is not None]
        if extra or p.scale != "linear":
            raise ValueError(f"{where}.{extra[0] if extra else 'scale'}: not with choices")
        if not p.choices:
            raise ValueError(f"{where}.choices: empty")
        return
    for k in ("low", "high"):
        if getattr(p, k) is None:
            raise ValueError(f"{where}.{k}: required (or give choices)")
    assert p.low is not None and p.high is not None  # checked just above
    if not p.low < p.high:
        raise ValueError(f"{where}.high: must be > low ({p.low}), got {p.high}")
    if p.scale == "log" and p.low <= 0:
        raise ValueError(f"{where}.low: scale = 'log' needs low > 0, got {p.low}")
    if p.scale == "log" and p.step is not None:
        raise ValueError(f"{where}.step: only with scale = 'linear'")


def _check_metric(where: str, metric: str, axes: list[str] | None) -> None:
    if metric not in METRIC_AXES:
        raise ValueError(
            f"{where}.metric: unknown metric {metric!r}; allowed: {', '.join(METRIC_AXES)}"
        )
    allowed = METRIC_AXES[metric]
    if axes is None:
        return
    if allowed is None:
        raise ValueError(f"{where}.axes: {metric!r} is a scalar, it has no axes")
    if not axes:
        raise ValueError(f"{where}.axes: empty (leave it out for all axes)")
    for j, a in enumerate(axes):
        if a not in allowed:
            raise ValueError(
                f"{where}.axes[{j}]: {metric!r} has no axis {a!r}; allowed: {', '.join(allowed)}"
            )


def parse_tune(data: typing.Mapping[str, Any], source: str = "<tune>") -> TuneConfig:
    """Validate a tune mapping against the schema (bases and controller not read yet).

    Raises:
        ConfigError: one line naming ``source`` and the key.
    """
    try:
        return TuneConfig.model_validate(dict(data))
    except ValidationError as exc:
        raise ConfigError(spec_error_line(source, exc, TuneConfig)) from None


# ---------------------------------------------------------------------------- the space
@dataclass(frozen=True)
class SearchParam:
    """One searched parameter, resolved against the controller's schema.

    Attributes:
        name: as in the tune file (``horizon_steps``, ``r_weights[1]``); the optuna name.
        field: the controller parameter; index: the tuple element, or None.
        kind: ``"float"``, ``"int"`` or ``"categorical"``.
        low, high, log, step: the range (numeric kinds), in the parameter's unit.
        choices: the values (categorical).
        default: the value with no search (the tune file's fixed value, else the default).
        tuple_default: for an element, the whole list with no search.
    """

    name: str
    field: str
    index: int | None
    kind: str
    low: float | None
    high: float | None
    log: bool
    step: float | None
    choices: tuple[Any, ...] | None
    default: Any
    tuple_default: tuple[Any, ...] | None = None

    def distribution(self) -> Any:
        """Return the optuna distribution of this parameter."""
        from optuna.distributions import (
            CategoricalDistribution,
            FloatDistribution,
            IntDistribution,
        )

        if self.kind == "categorical":
            return CategoricalDistribution(list(self.choices or ()))
        low, high = self.bounds
        if self.kind == "int":
            step = 1 if self.step is None else int(self.step)
            return IntDistribution(int(low), int(high), log=self.log, step=step)
        return FloatDistribution(low, high, log=self.log, step=self.step)

    @property
    def bounds(self) -> tuple[float, float]:
        """The range (low, high) of an int or float parameter, in its unit.

        Raises:
            ValueError: a categorical parameter has no range.
        """
        if self.low is None or self.high is None:
            raise ValueError(f"{self.name}: a categorical parameter has no range")
        return self.low, self.high

    def contains(self, value: Any) -> bool:
        """Return True when ``value`` lies in the search space of this parameter."""
        if self.kind == "categorical":
            return value in (self.choices or ())
        if isinstance(value, bool) or not isinstance(value, int | float):
            return False
        low, high = self.bounds
        return low <= value <= high


def _strip(ann: Any) -> Any:
    """Return an annotation without Annotated and without an Optional None."""
    while typing.get_origin(ann) is Annotated:
        ann = typing.get_args(ann)[0]
    args = typing.get_args(ann)
    if type(None) in args:
        rest = [a for a in args if a is not type(None)]
        if len(rest) == 1:
            return _strip(rest[0])
    return ann


def _resolve_param(where: str, p: ParameterSpec, cls: Any, checked: Any) -> SearchParam:
    """Return the searched parameter ``p`` resolved against the controller class's schema.

    ``checked``: the controller's validated parameters (the fixed values, else defaults).

    Raises:
        ConfigError: naming ``where`` and the key.
    """
    m = _PARAM_NAME.match(p.name)
    fields = cls.Params.model_fields
    if m is None or m.group(1) not in fields:
        raise ConfigError(
            f"{where}.name: {cls.key or cls.__name__} has no parameter {p.name!r}; "
            f"parameters: {', '.join(fields)}"
        )
    field, index = m.group(1), (int(m.group(2)) if m.group(2) is not None else None)
    ann = _strip(fields[field].annotation)
    default = getattr(checked, field)  # the fixed value, else the schema's default
    tuple_default = None
    if typing.get_origin(ann) is tuple:
        ann, tuple_default, default = _element(where, field, index, ann, default)
    elif index is not None:
        raise ConfigError(f"{where}.name: {field!r} is a single value, not a list")
    return SearchParam(
        name=p.name,
        field=field,
        index=index,
        kind=_kind(where, p, field, ann),
        low=None if p.low is None else float(p.low),
        high=None if p.high is None else float(p.high),
        log=p.scale == "log",
        step=p.step,
        choices=None if p.choices is None else tuple(p.choices),
        default=default,
        tuple_default=tuple_default,
    )


def _element(
    where: str, field: str, index: int | None, ann: Any, default: Any
) -> tuple[Any, tuple[Any, ...], Any]:
    """Return (annotation, whole default list, default) of element ``index`` of a list.

    Raises:
        ConfigError: no index, an index past the end, or no default list.
    """
    elems = typing.get_args(ann)
    if index is None:
        raise ConfigError(
            f"{where}.name: {field!r} is a list of {len(elems)}; search one element, "
            f"e.g. {field}[0]"
        )
    if index >= len(elems):
        raise ConfigError(f"{where}.name: {field!r} has elements [0] to [{len(elems) - 1}]")
    if default is None:
        raise ConfigError(
            f"{where}.name: {field!r} has no default list; fix it in controller.parameters"
        )
    whole = tuple(default)
    return _strip(elems[index]), whole, whole[index]


def _kind(where: str, p: ParameterSpec, field: str, ann: Any) -> str:
    """Return the search kind of ``p``: categorical (choices), int or float (its annotation).

    Raises:
        ConfigError: a non-integer range of an integer, or a range of a non-number.
    """
    if p.choices is not None:
        return "categorical"
    if ann is int:
        for k in ("low", "high"):
            if float(getattr(p, k)) != int(getattr(p, k)):
                raise ConfigError(f"{where}.{k}: {field!r} is an integer; got {getattr(p, k)}")
        if p.step is not None and float(p.step) != int(p.step):
            raise ConfigError(f"{where}.step: {field!r} is an integer; got {p.step}")
        return "int"
    if ann is float:
        return "float"
    raise ConfigError(
        f"{where}.name: {p.name!r} is not a number ({getattr(ann, '__name__', ann)}); "
        "search it with choices = [...]"
    )


def controller_parameters(
    space: typing.Sequence[SearchParam], fixed: dict[str, Any], values: dict[str, Any]
) -> dict[str, Any]:
    """Return the controller's parameters: the fixed ones with the searched values set.

    An element of a list parameter (``r_weights[1]``) is set inside the list, whose other
    elements keep their fixed or default values.
    """
    out = {k: (list(v) if isinstance(v, list | tuple) else v) for k, v in fixed.items()}
    for sp in space:
        if sp.name not in values:
            continue
        v = values[sp.name]
        if sp.kind == "int":
            v = int(v)
        elif sp.kind == "float":
            v = float(v)
        if sp.index is None:
            out[sp.field] = v
        else:
            cur = out.get(sp.field)
            cur = list((sp.tuple_default or ()) if cur is None else cur)
            cur[sp.index] = v
            out[sp.field] = cur
    return out


# ---------------------------------------------------------------------------- loading
@dataclass(frozen=True)
class Base:
    """One base experiment of a tune: its name, folder and resolved mapping."""

    name: str
    path: Path
    data: dict[str, Any]


@dataclass
class Tune:
    """A validated, resolved tune: the config, the bases, the search space, the controller."""

    name: str
    path: Path
    config: TuneConfig
    bases: list[Base]
    space: list[SearchParam]
    controller_type: str
    controller_label: str
    fixed: dict[str, Any]
    source_text: str

    @property
    def defaults(self) -> dict[str, Any]:
        """The searched parameters' values with no search (fixed value, else the default)."""
        return {sp.name: sp.default for sp in self.space}

    def entry(self, values: dict[str, Any]) -> dict[str, Any]:
        """Return the ``[[controllers]]`` table for the searched ``values``."""
        entry: dict[str, Any] = {"type": self.controller_type}
        if self.config.controller.label is not None:
            entry["label"] = self.config.controller.label
        params = controller_parameters(self.space, self.fixed, values)
        if params:
            entry["parameters"] = params
        return entry

    def run_configs(self, values: dict[str, Any]) -> list[tuple[Base, str]]:
        """Return (base, resolved single-controller config TOML) per base experiment."""
        entry = self.entry(values)
        return [(b, dump_toml(dict(b.data, controllers=[entry]))) for b in self.bases]

    def fingerprint(self) -> str:
        """Return a hash of everything that defines the trials (not the budget)."""
        cfg = self.config.model_dump(by_alias=True)
        cfg["search"].pop("trials", None)
        cfg["search"].pop("seed", None)
        cfg["bases"] = [b.data for b in self.bases]
        text = json.dumps(cfg, sort_keys=True, default=str)
        return hashlib.sha256(text.encode()).hexdigest()[:16]


def load_tune(path: str | Path, overrides: typing.Sequence[str] = ()) -> Tune:
    """Read and validate a tune file, its bases and its search space against the controller.

    Args:
        path: the tune TOML file.
        overrides: ``key=value`` overrides of the base experiment(s), after the file's ``set``.

    Checked here: the schema (unknown keys, ranges with low >= high, log ranges with low <= 0),
    the metrics and axes of the objective and the constraints, the experiment names they use,
    the controller type, every searched parameter (it exists, it is a number or has choices,
    an integer range for an integer parameter) and that the controller accepts the ends of
    every range.

    Raises:
        ConfigError: one line naming the tune file and the key.
    """
    from trms_sim.config import parse_experiment

    path = Path(path)
    src = str(path)
    cfg = parse_tune(read_toml(path), src)
    bases = [
        Base(name=exp.name or bpath.stem, path=bpath, data=data)
        for bpath, exp, data in load_bases(path, cfg.bases, [*cfg.set_, *overrides], src)
    ]
    _check_experiment_names(src, cfg, [b.name for b in bases])
    cc = cfg.controller
    cls, checked = _controller_class(src, cc)
    space = []
    for i, p in enumerate(cfg.search.parameters):
        where = f"{src}: search.parameters[{i}]"
        sp = _resolve_param(where, p, cls, checked)
        if sp.field in cc.parameters and sp.index is None:
            raise ConfigError(
                f"{where}.name: {sp.field!r} is also fixed in controller.parameters; "
                "give it in one place"
            )
        space.append(sp)
    fixed = dict(cc.parameters)
    _check_range_ends(src, cls, space, fixed)
    for b in bases:  # the controller entry with its defaults must make a valid experiment
        entry = {"type": cc.type, "parameters": controller_parameters(space, fixed, {})}
        parse_experiment(dict(b.data, controllers=[entry]), f"{src} (base {b.path})")
    return Tune(
        name=cfg.name or path.stem,
        path=path,
        config=cfg,
        bases=bases,
        space=space,
        controller_type=cc.type,
        controller_label=cc.label or cc.type,
        fixed=fixed,
        source_text=path.read_text(),
    )


def _check_experiment_names(src: str, cfg: TuneConfig, names: list[str]) -> None:
    """Refuse an objective term or a bound that names an experiment no base has."""
    groups: list[tuple[str, typing.Sequence[ObjectiveTerm | MetricBound]]] = [
        ("objective", cfg.objective),
        ("constraints.metric", cfg.constraints.metric),
    ]
    for key, items in groups:
        for i, item in enumerate(items):
            for j, e in enumerate(item.experiments or []):
                if e not in names:
                    raise ConfigError(
                        f"{src}: {key}[{i}].experiments[{j}]: no base experiment {e!r}; "
                        f"bases: {', '.join(names)}"
                    )


def _controller_class(src: str, cc: ControllerEntry) -> tuple[Any, Any]:
    """Return (the registered class of ``controller.type``, its validated fixed parameters)."""
    from trms_sim.controller import ControllerError, registry

    reg = registry()
    if cc.type not in reg:
        raise ConfigError(
            f"{src}: controller.type: unknown controller {cc.type!r}; available: {', '.join(reg)}"
        )
    cls = reg[cc.type]
    try:
        checked = cls.validate_params(cc.parameters)
    except ControllerError as exc:
        raise ConfigError(f"{src}: controller.parameters: {exc}") from None
    return cls, checked


def _check_range_ends(src: str, cls: Any, space: list[SearchParam], fixed: dict[str, Any]) -> None:
    """Refuse a range end (or a choice) that the controller's own validation refuses."""
    from trms_sim.controller import ControllerError

    for i, sp in enumerate(space):
        ends = list(sp.choices or ()) if sp.kind == "categorical" else list(sp.bounds)
        for end in ends:
            try:
                cls.validate_params(controller_parameters(space, fixed, {sp.name: end}))
            except ControllerError as exc:
                key = "low" if end == sp.low else "high"
                key = "choices" if sp.kind == "categorical" else key
                raise ConfigError(
                    f"{src}: search.parameters[{i}].{key}: the controller refuses "
                    f"{sp.name} = {end!r}: {exc}"
                ) from None


# ---------------------------------------------------------------------------- metric values
def metric_value(metrics: dict[str, Any], metric: str, axis: str | None) -> float:
    """Return one value of a ``metrics.json`` controller entry as a float (NaN when null)."""
    v = metrics.get(metric)
    if axis is not None:
        v = v.get(axis) if isinstance(v, dict) else None
    if v is None or isinstance(v, bool) or not isinstance(v, int | float):
        return math.nan
    return float(v)
