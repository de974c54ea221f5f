"""Experiment configs: the TOML schema, loading, ``--set`` overrides and one-line errors.

A config is validated on load: unknown keys are rejected, units sit in key names
(``duration_s``, ``amplitude_rad``, ``amplitude_Nm``), and components are tables of the form
``{type, parameters}``. Every error is a :class:`ConfigError` whose message is one line naming
the file and the key, and what is allowed.
"""

from __future__ import annotations

import math
import tomllib
from collections.abc import Iterable, Mapping, Sequence
from pathlib import Path
from typing import Annotated, Any, Literal

import tomli_w
from pydantic import BaseModel, ConfigDict, Field, ValidationError, create_model, model_validator

from trms_sim import signals as sig

__all__ = [
    "ConfigError",
    "Experiment",
    "load_experiment",
    "parse_experiment",
    "apply_overrides",
    "dump_toml",
    "REFERENCE_TYPES",
    "DISTURBANCE_TYPES",
    "build_signal",
    "schema_markdown",
]

Finite = Annotated[float, Field(allow_inf_nan=False)]
NonNeg = Annotated[float, Field(ge=0, allow_inf_nan=False)]
Pos = Annotated[float, Field(gt=0, allow_inf_nan=False)]


class ConfigError(ValueError):
    """An invalid experiment config; ``str(err)`` is one line naming the file and the key."""


class _Strict(BaseModel):
    model_config = ConfigDict(extra="forbid", frozen=True)


# ---------------------------------------------------------------------------- signals
# One spec per signal type; "{u}" is the unit of what the signal drives ("rad" for references,
# "Nm" for disturbance torques), so the same shape serves both without two copies.
_REQUIRED = ...
_SIGNAL_SPECS: dict[str, list[tuple[str, Any, Any, str]]] = {
    "constant": [("value_{u}", Finite, _REQUIRED, "the constant value")],
    "step_schedule": [
        ("times_s", list[NonNeg], _REQUIRED, "switching times, non-decreasing"),
        ("values_{u}", list[Finite], _REQUIRED, "the value from each switching time on"),
        ("initial_{u}", Finite, 0.0, "the value before the first switching time"),
    ],
    "step": [
        ("amplitude_{u}", Finite, _REQUIRED, "the value after start_s"),
        ("start_s", NonNeg, 0.0, "switch-on time"),
    ],
    "pulse": [
        ("amplitude_{u}", Finite, _REQUIRED, "the value during the pulse"),
        ("start_s", NonNeg, _REQUIRED, "switch-on time"),
        ("duration_s", Pos, _REQUIRED, "pulse length"),
    ],
    "sinusoid": [
        ("amplitude_{u}", Finite, _REQUIRED, "amplitude"),
        ("frequency_hz", Pos | None, None, "frequency (give this or angular_frequency_rad_s)"),
        ("angular_frequency_rad_s", Pos | None, None, "angular frequency ω in sin(ω t + φ)"),
        ("phase_rad", Finite, 0.0, "phase φ at start_s"),
        ("offset_{u}", Finite, 0.0, "constant offset"),
        ("start_s", NonNeg, 0.0, "start time; offset only before it"),
    ],
    "ramp": [
        ("rate_{u}_per_s", Finite, _REQUIRED, "slope"),
        ("start_s", NonNeg, 0.0, "start time"),
        ("initial_{u}", Finite, 0.0, "value before start_s"),
        ("final_{u}", Finite | None, None, "value at which the ramp stops (none: never)"),
    ],
    "square": [
        ("amplitude_{u}", Finite, _REQUIRED, "half the peak-to-peak swing"),
        ("period_s", Pos, _REQUIRED, "period"),
        ("offset_{u}", Finite, 0.0, "mean value"),
        ("duty", Annotated[float, Field(gt=0, lt=1)], 0.5, "fraction of the period spent high"),
        ("start_s", NonNeg, 0.0, "start time"),
    ],
    "chirp": [
        ("amplitude_{u}", Finite, _REQUIRED, "amplitude"),
        ("f0_hz", NonNeg, _REQUIRED, "start frequency"),
        ("f1_hz", NonNeg, _REQUIRED, "end frequency"),
        ("duration_s", Pos, _REQUIRED, "sweep length"),
        ("offset_{u}", Finite, 0.0, "constant offset"),
        ("start_s", NonNeg, 0.0, "start time"),
    ],
    "table": [
        ("file", str, _REQUIRED, "CSV file, relative to the config file"),
        ("column", str, _REQUIRED, "the value column (in the signal's unit)"),
        ("time_column", str, "t_s", "the time column [s]"),
        ("interpolation", Literal["linear", "previous"], "linear", "between rows"),
    ],
    "random_gust": [
        ("std_{u}", NonNeg, _REQUIRED, "stationary standard deviation"),
        ("correlation_time_s", Pos, _REQUIRED, "correlation time of the Ornstein-Uhlenbeck gust"),
        ("mean_{u}", Finite, 0.0, "mean"),
        ("start_s", NonNeg, 0.0, "start time"),
        ("seed", Annotated[int, Field(ge=0)] | None, None, "seed; derived from run.seed if none"),
    ],
    "discrete_gust": [
        ("amplitude_{u}", Finite, _REQUIRED, "peak of the 1 − cos gust"),
        ("start_s", NonNeg, _REQUIRED, "start time"),
        ("duration_s", Pos, _REQUIRED, "gust length"),
    ],
}
REFERENCE_TYPES = (
    "constant",
    "step_schedule",
    "sinusoid",
    "ramp",
    "square",
    "chirp",
    "table",
)
"""Reference signal types (unit rad)."""
DISTURBANCE_TYPES = (
    "constant",
    "step",
    "pulse",
    "sinusoid",
    "square",
    "chirp",
    "table",
    "random_gust",
    "discrete_gust",
)
"""External disturbance types (unit N·m)."""


def _signal_component_models(unit: str, types: Sequence[str], extra: Mapping[str, Any]):
    models = []
    for typ in types:
        fields = {
            name.format(u=unit): (ann, Field(default, description=desc))
            for name, ann, default, desc in _SIGNAL_SPECS[typ]
        }
        params = create_model(f"{typ}_{unit}_parameters", __base__=_Strict, **fields)
        models.append(
            create_model(
                f"{typ}_{unit}",
                __base__=_Strict,
                type=(Literal[typ], Field(..., description="the signal type")),
                parameters=(params, Field(default_factory=params, description="its parameters")),
                **extra,
            )
        )
    return models


_ReferenceModels = _signal_component_models("rad", REFERENCE_TYPES, {})
_DisturbanceModels = _signal_component_models(
    "Nm",
    DISTURBANCE_TYPES,
    {"joint": (Literal["yaw", "pitch"], Field(..., description="the MJCF hinge it acts on"))},
)
ReferenceComponent = Annotated[
    _ReferenceModels[0]
    | _ReferenceModels[1]
    | _ReferenceModels[2]
    | _ReferenceModels[3]
    | _ReferenceModels[4]
    | _ReferenceModels[5]
    | _ReferenceModels[6],
    Field(discriminator="type"),
]
DisturbanceComponent = Annotated[
    _DisturbanceModels[0]
    | _DisturbanceModels[1]
    | _DisturbanceModels[2]
    | _DisturbanceModels[3]
    | _DisturbanceModels[4]
    | _DisturbanceModels[5]
    | _DisturbanceModels[6]
    | _DisturbanceModels[7]
    | _DisturbanceModels[8],
    Field(discriminator="type"),
]


def build_signal(component: BaseModel, unit: str, base_dir: Path, seed: int = 0) -> sig.Signal:
    """Turn a validated ``{type, parameters}`` component into a :class:`signals.Signal`.

    Args:
        component: a reference or disturbance component from an :class:`Experiment`.
        unit: ``"rad"`` or ``"Nm"``, the suffix of its value keys.
        base_dir: folder that relative table files are resolved against.
        seed: run seed, used by random signals that give none.
    """
    # Only the spec's "{u}" keys carry the unit; phase_rad, for one, keeps its name.
    plain = {
        name.format(u=unit): name.replace("_{u}", "") for name, *_ in _SIGNAL_SPECS[component.type]
    }
    p = {plain[k]: v for k, v in component.parameters.model_dump().items()}
    typ = component.type
    if typ == "constant":
        return sig.Constant(p["value"])
    if typ == "step_schedule":
        return sig.StepSchedule(tuple(p["times_s"]), tuple(p["values"]), p["initial"])
    if typ == "step":
        return sig.Step(p["amplitude"], p["start_s"])
    if typ == "pulse":
        return sig.Pulse(p["amplitude"], p["start_s"], p["duration_s"])
    if typ == "sinusoid":
        hz = p["frequency_hz"]
        if hz is None:
            hz = p["angular_frequency_rad_s"] / (2.0 * math.pi)
        return sig.Sinusoid(p["amplitude"], hz, p["phase_rad"], p["offset"], p["start_s"])
    if typ == "ramp":
        return sig.Ramp(p["rate_per_s"], p["start_s"], p["initial"], p["final"])
    if typ == "square":
        return sig.Square(p["amplitude"], p["period_s"], p["offset"], p["duty"], p["start_s"])
    if typ == "chirp":
        return sig.Chirp(
            p["amplitude"], p["f0_hz"], p["f1_hz"], p["duration_s"], p["offset"], p["start_s"]
        )
    if typ == "table":
        path = Path(p["file"])
        path = path if path.is_absolute() else base_dir / path
        return sig.Table.from_csv(path, p["column"], p["time_column"], p["interpolation"])
    if typ == "random_gust":
        s = p["seed"] if p["seed"] is not None else seed
        return sig.RandomGust(p["std"], p["correlation_time_s"], s, p["mean"], p["start_s"])
    if typ == "discrete_gust":
        return sig.DiscreteGust(p["amplitude"], p["start_s"], p["duration_s"])
    raise AssertionError(f"unhandled signal type {typ}")  # the schema admits no other


# ---------------------------------------------------------------------------- plant
class SensorConfig(_Strict):
    """Corruption of one sensor, in the sensor's own SI unit (rad, rad/s or N)."""

    noise_std: NonNeg = Field(0.0, description="standard deviation of white Gaussian noise")
    bias: Finite = Field(0.0, description="constant offset")
    resolution: NonNeg = Field(0.0, description="quantisation step; 0 for none")


class MeasurementConfig(_Strict):
    """The measurement model, per sensor label; off unless a sensor is listed."""

    seed: Annotated[int, Field(ge=0)] | None = Field(
        None, description="noise seed; derived from run.seed if none"
    )
    x1: SensorConfig | None = Field(None, description="the x1 angle sensor [rad]")
    x2: SensorConfig | None = Field(None, description="the x2 angle sensor [rad]")
    x3: SensorConfig | None = Field(None, description="the x3 rate sensor [rad/s]")
    x4: SensorConfig | None = Field(None, description="the x4 rate sensor [rad/s]")
    F1: SensorConfig | None = Field(None, description="the rotor-1 thrust sensor [N]")
    F2: SensorConfig | None = Field(None, description="the rotor-2 thrust sensor [N]")


Factor = Pos | tuple[Pos, Pos]


class MismatchConfig(_Strict):
    """Plant-only scale factors (> 0); a pair applies per hinge or per rotor."""

    mass_factor: Pos = Field(1.0, description="scales the beam mass M")
    inertia_factor: Factor = Field(1.0, description="scales the joint armature J")
    damping_factor: Factor = Field(1.0, description="scales b1, b2")
    thrust_gain_factor: Factor = Field(1.0, description="scales the rotor thrust per command")


class PlantConfig(_Strict):
    """The plant: model, physics step, initial state, sensors, mismatch."""

    model: str = Field("trms", description="shipped model name or path to an MJCF file")
    timestep_s: Pos = Field(0.001, description="physics timestep")
    initial_angles_rad: tuple[Finite, Finite] = Field((0.0, 0.0), description="(x1, x2) at t=0")
    initial_rates_rad_s: tuple[Finite, Finite] = Field((0.0, 0.0), description="(x3, x4) at t=0")
    measurement: MeasurementConfig = Field(
        default_factory=MeasurementConfig, description="sensor noise, bias, quantisation"
    )
    mismatch: MismatchConfig = Field(
        default_factory=MismatchConfig, description="plant-only scale factors"
    )


# ---------------------------------------------------------------------------- the rest
class ControllerConfig(_Strict):
    """One controller: a registry key and its parameters (validated against the registry)."""

    type: str = Field(..., description="registry key, e.g. impc or dob_mpc")
    label: str | None = Field(None, description="name of its outputs; the key by default")
    parameters: dict[str, Any] = Field(
        default_factory=dict, description="the controller's parameters (see `trms list`)"
    )

    @property
    def name(self) -> str:
        """The label under which this controller's outputs are written."""
        return self.label or self.type


class References(_Strict):
    """One reference per output, in rad."""

    x1: ReferenceComponent | None = Field(None, description="reference r1 for x1 [rad]")
    x2: ReferenceComponent | None = Field(None, description="reference r2 for x2 [rad]")


class RunConfig(_Strict):
    """Run settings."""

    duration_s: Pos = Field(..., description="simulated time")
    seed: Annotated[int, Field(ge=0)] = Field(0, description="seeds noise and random gusts")
    control_period_s: Pos | None = Field(
        None, description="controller period, a whole multiple of the physics step (default: it)"
    )
    max_abs_x1_rad: Pos = Field(4 * math.pi, description="divergence: |x1| above this")
    max_abs_x2_rad: Pos = Field(math.pi / 2, description="divergence: |x2| above this")
    max_abs_rate_rad_s: Pos = Field(100.0, description="divergence: |x3| or |x4| above this")


class RecordingConfig(_Strict):
    """What a run records."""

    enabled: bool = Field(True, description="write <controller>.rrd")
    rig_rate_hz: Annotated[float, Field(ge=50, le=1000)] = Field(
        50.0, description="rate of the 3D rig view"
    )
    chunk_s: Pos = Field(0.5, description="simulated time between sends to the recording")


class Experiment(_Strict):
    """A validated experiment config."""

    name: str | None = Field(None, description="experiment name; the file stem by default")
    description: str = Field("", description="one line on what the experiment shows")
    run: RunConfig = Field(..., description="run settings")
    plant: PlantConfig = Field(default_factory=PlantConfig, description="the plant")
    references: References = Field(default_factory=References, description="per output")
    disturbances: list[DisturbanceComponent] = Field(
        default_factory=list, description="external torques [N·m], each on a named joint"
    )
    controllers: list[ControllerConfig] = Field(
        ..., min_length=1, description="one or more controllers, each run separately"
    )
    recording: RecordingConfig = Field(
        default_factory=RecordingConfig, description="recording options"
    )

    @model_validator(mode="after")
    def _check_period_and_labels(self) -> Experiment:
        dt = self.plant.timestep_s
        period = self.run.control_period_s or dt
        ratio = period / dt
        if abs(ratio - round(ratio)) > 1e-9 * max(1.0, ratio) or round(ratio) < 1:
            raise ValueError(
                f"run.control_period_s: {period} s is not a whole multiple of "
                f"plant.timestep_s = {dt} s"
            )
        comps = [(f"references.{k}", getattr(self.references, k)) for k in ("x1", "x2")]
        comps += [(f"disturbances[{i}]", d) for i, d in enumerate(self.disturbances)]
        for where, comp in comps:
            if comp is not None and comp.type == "sinusoid":
                p = comp.parameters
                if (p.frequency_hz is None) == (p.angular_frequency_rad_s is None):
                    raise ValueError(
                        f"{where}.parameters: give exactly one of frequency_hz and "
                        "angular_frequency_rad_s"
                    )
        names = [c.name for c in self.controllers]
        if len(set(names)) != len(names):
            raise ValueError(f"controllers: labels must be unique, got {names} (set label=...)")
        return self

    @property
    def control_period_steps(self) -> int:
        """The controller period in physics steps."""
        return round((self.run.control_period_s or self.plant.timestep_s) / self.plant.timestep_s)


# ---------------------------------------------------------------------------- loading
def _loc(loc: Iterable[Any]) -> str:
    parts = []
    for p in loc:
        if isinstance(p, int):
            parts.append(f"[{p}]")
        elif isinstance(p, str) and (p in REFERENCE_TYPES or p in DISTURBANCE_TYPES):
            continue  # the discriminator tag pydantic inserts; it is not a key of the file
        elif isinstance(p, str) and p.endswith(("_rad", "_Nm")) and p[:-4] in _SIGNAL_SPECS:
            continue
        else:
            parts.append(("." if parts else "") + str(p))
    return "".join(parts) or "<top level>"


def _one_line(source: str, exc: ValidationError) -> str:
    e = exc.errors()[0]
    key = _loc(e["loc"])
    msg = e["msg"]
    if e["type"] == "extra_forbidden":
        msg = "unknown key"
        parent = _parent_model_fields(e["loc"])
        if parent:
            msg += f"; allowed: {', '.join(parent)}"
    elif e["type"] == "union_tag_invalid":
        ctx = e.get("ctx", {})
        msg = f"unknown type {ctx.get('tag')!r}; allowed: {ctx.get('expected_tags')}"
    elif "input" in e and not isinstance(e["input"], dict | list):
        msg += f" (got {e['input']!r})"
    elif e["type"] == "value_error":
        # Our own validators already name the key in their message.
        msg = msg.removeprefix("Value error, ")
        if key == "<top level>":
            return f"{source}: {msg}"
    more = f" (+{len(exc.errors()) - 1} more)" if len(exc.errors()) > 1 else ""
    return f"{source}: {key}: {msg}{more}"


def _parent_model_fields(loc: Sequence[Any]) -> list[str]:
    """Return the keys allowed where an unknown key was found, by walking the schema."""
    model: Any = Experiment
    for p in list(loc)[:-1]:
        if isinstance(p, int):
            continue
        if isinstance(p, str) and hasattr(model, "model_fields") and p in model.model_fields:
            ann = model.model_fields[p].annotation
            model = _model_in(ann)
        else:
            model = _tagged_model(p) or model
    return list(model.model_fields) if hasattr(model, "model_fields") else []


def _model_in(ann: Any) -> Any:
    import typing

    if isinstance(ann, type) and issubclass(ann, BaseModel):
        return ann
    for arg in typing.get_args(ann):
        found = _model_in(arg)
        if found is not None:
            return found
    return None


def _tagged_model(tag: Any) -> Any:
    for m in _ReferenceModels + _DisturbanceModels:
        if m.__name__ == f"{tag}_rad" or m.__name__ == f"{tag}_Nm" or m.__name__ == tag:
            return m
    return None


def parse_experiment(data: Mapping[str, Any], source: str = "<config>") -> Experiment:
    """Validate a config mapping; controller types and parameters are checked against the registry.

    Raises:
        ConfigError: one line naming ``source`` and the key.
    """
    from controllers.base import ControllerError, registry

    try:
        exp = Experiment.model_validate(dict(data))
    except ValidationError as exc:
        raise ConfigError(_one_line(source, exc)) from None
    reg = registry()
    for i, c in enumerate(exp.controllers):
        if c.type not in reg:
            raise ConfigError(
                f"{source}: controllers[{i}].type: unknown controller {c.type!r}; "
                f"available: {', '.join(reg)}"
            )
        try:
            reg[c.type].validate_params(c.parameters)
        except ControllerError as exc:
            raise ConfigError(f"{source}: controllers[{i}].parameters: {exc}") from None
    return exp


def read_toml(path: str | Path) -> dict[str, Any]:
    """Read a TOML file; errors are :class:`ConfigError` naming the file."""
    path = Path(path)
    try:
        text = path.read_text()
    except FileNotFoundError:
        raise ConfigError(f"{path}: no such file") from None
    except (OSError, UnicodeDecodeError) as exc:
        raise ConfigError(f"{path}: cannot read the file ({exc.__class__.__name__})") from None
    try:
        return tomllib.loads(text)
    except tomllib.TOMLDecodeError as exc:
        raise ConfigError(f"{path}: invalid TOML: {exc}") from None


def load_experiment(
    path: str | Path, overrides: Sequence[str] = ()
) -> tuple[Experiment, dict[str, Any]]:
    """Load, override (``key=value`` strings) and validate an experiment file.

    Returns:
        The validated experiment and the resolved mapping (name filled in, paths absolute),
        which is what gets saved beside the run as ``config.toml``.
    """
    path = Path(path)
    data = apply_overrides(read_toml(path), overrides, source=str(path))
    data.setdefault("name", path.stem)
    _absolutise_tables(data, path.parent)
    return parse_experiment(data, str(path)), data


def _absolutise_tables(data: dict[str, Any], base: Path) -> None:
    # Table files are relative to the config; the saved config must still find them.
    comps = list((data.get("references") or {}).values()) + list(data.get("disturbances") or [])
    for comp in comps:
        if isinstance(comp, dict) and comp.get("type") == "table":
            params = comp.get("parameters") or {}
            if isinstance(params.get("file"), str) and not Path(params["file"]).is_absolute():
                params["file"] = str((base / params["file"]).resolve())


def _parse_value(text: str) -> Any:
    try:
        return tomllib.loads(f"v = {text}")["v"]
    except tomllib.TOMLDecodeError:
        return text  # a bare word: take it as a string (e.g. plant.model=trms)


def apply_overrides(
    data: dict[str, Any], overrides: Sequence[str], source: str = "<config>"
) -> dict[str, Any]:
    """Apply ``dotted.key=value`` overrides (value in TOML syntax) to a config mapping.

    List items are addressed by index (``controllers.0.parameters.horizon_steps=50``) or, for
    lists of tables, by their ``label`` or ``type`` (``controllers.impc.parameters...``).

    Raises:
        ConfigError: for a malformed override or a path through a non-table.
    """
    import copy

    data = copy.deepcopy(data)
    for item in overrides:
        if "=" not in item:
            raise ConfigError(f"{source}: --set {item!r}: expected key=value")
        key, _, raw = item.partition("=")
        parts = [p for p in key.strip().split(".") if p]
        if not parts:
            raise ConfigError(f"{source}: --set {item!r}: empty key")
        node: Any = data
        for i, part in enumerate(parts):
            last = i == len(parts) - 1
            where = ".".join(parts[: i + 1])
            if isinstance(node, list):
                idx = _list_index(node, part)
                if idx is None:
                    raise ConfigError(
                        f"{source}: --set {key}: no item {part!r} in {where.rsplit('.', 1)[0]}"
                    )
                if last:
                    node[idx] = _parse_value(raw)
                else:
                    node = node[idx]
            elif isinstance(node, dict):
                if last:
                    node[part] = _parse_value(raw)
                else:
                    node = node.setdefault(part, {})
            else:
                raise ConfigError(f"{source}: --set {key}: {where} is not a table")
    return data


def _list_index(items: list[Any], part: str) -> int | None:
    if part.lstrip("-").isdigit():
        i = int(part)
        return i if -len(items) <= i < len(items) else None
    for i, it in enumerate(items):
        if isinstance(it, dict) and (it.get("label") == part or it.get("type") == part):
            return i
    return None


def dump_toml(data: Mapping[str, Any]) -> str:
    """Serialise a resolved config mapping to TOML text (None values are dropped)."""

    def clean(v: Any) -> Any:
        if isinstance(v, Mapping):
            return {k: clean(x) for k, x in v.items() if x is not None}
        if isinstance(v, list | tuple):
            return [clean(x) for x in v]
        return v

    return tomli_w.dumps(clean(data))


def _type_name(ann: Any) -> str:
    """Return a short human name for a field annotation (``float > 0``, ``[float, float]``)."""
    import types
    import typing

    origin, args = typing.get_origin(ann), typing.get_args(ann)
    if origin is Annotated:
        base, bounds = _type_name(args[0]), []
        for meta in args[1:]:
            for attr, sym in (("gt", ">"), ("ge", ">="), ("lt", "<"), ("le", "<=")):
                for m in getattr(meta, "metadata", [meta]):
                    if getattr(m, attr, None) is not None:
                        bounds.append(f"{sym} {getattr(m, attr)}")
        return " ".join([base, *bounds]) if bounds else base
    if origin in (typing.Union, types.UnionType):
        names = [_type_name(a) for a in args if a is not type(None)]
        return " or ".join(names) + (" (optional)" if type(None) in args else "")
    if origin is tuple:
        return "[" + ", ".join(_type_name(a) for a in args) + "]"
    if origin is list:
        return f"list of {_type_name(args[0])}"
    if origin is dict:
        return "table"
    if origin is Literal:
        return "one of " + ", ".join(f"`{a}`" for a in args)
    return getattr(ann, "__name__", str(ann))


def _cell(text: str) -> str:
    return text.replace("|", "\\|")


def _rows(model: type[BaseModel], prefix: str) -> list[tuple[str, str, str, str]]:
    rows = []
    for name, fld in model.model_fields.items():
        key = f"{prefix}{name}"
        sub = _model_in(fld.annotation)
        default = (
            "required" if fld.is_required() else repr(fld.get_default(call_default_factory=False))
        )
        if (
            sub is not None
            and sub.__name__ not in ("BaseModel",)
            and not key.startswith(("references.", "disturbances"))
        ):
            rows.append((key, "table", "", _cell(fld.description or "")))
            rows.extend(_rows(sub, f"{key}." if sub is not ControllerConfig else f"{key}[]."))
            continue
        # pydantic moves a bare Annotated's constraints into the field's own metadata.
        ann = Annotated[(fld.annotation, *fld.metadata)] if fld.metadata else fld.annotation
        rows.append((key, _cell(_type_name(ann)), _cell(default), _cell(fld.description or "")))
    return rows


def schema_markdown() -> str:
    """Return Markdown tables of every config key and every signal type's parameters."""
    from trms_sim.docgen import markdown_table

    out = [markdown_table(["key", "type", "default", "meaning"], _rows(Experiment, ""))]
    for unit, types, title in (
        ("rad", REFERENCE_TYPES, "Reference types (`references.x1`, `references.x2`)"),
        ("Nm", DISTURBANCE_TYPES, "Disturbance types (`[[disturbances]]`, with `joint`)"),
    ):
        out.append(f"### {title}")
        for typ in types:
            rows = [
                (
                    name.format(u=unit),
                    _cell(_type_name(ann)),
                    "required" if d is _REQUIRED else repr(d),
                    _cell(desc),
                )
                for name, ann, d, desc in _SIGNAL_SPECS[typ]
            ]
            out.append(
                f'`type = "{typ}"`\n\n'
                + markdown_table(["parameter", "type", "default", "meaning"], rows)
            )
    return "\n\n".join(out)


if __name__ == "__main__":
    from trms_sim.docgen import replace_block

    replace_block(
        Path(__file__).resolve().parent.parent / "docs" / "experiments.md",
        "schema",
        schema_markdown(),
        "python -m trms_sim.config",
    )
