"""Experiment configs: the TOML schema, loading, ``--set`` overrides and one-line errors.

A config is validated on load: unknown keys are rejected, units sit in key names
(``duration_s``, ``amplitude_rad``, ``amplitude_Nm``), and components are tables of the form
``{type, parameters}``. Every error is a :class:`ConfigError` whose message is one line naming
the file and the key, and what is allowed.
"""

from __future__ import annotations

import difflib
import json
import math
import os
import re
import tomllib
from collections.abc import Iterable, Mapping, Sequence
from pathlib import Path
from typing import TYPE_CHECKING, Annotated, Any, Literal, Union

import tomli_w
from pydantic import (
    BaseModel,
    ConfigDict,
    Field,
    ValidationError,
    field_validator,
    model_validator,
)

from trms_sim import signals as sig
from trms_sim.errors import BadInputError
from trms_sim.quantities import Finite, NonNeg, Pos, Seed, whole_steps
from trms_sim.rig_config import RigConfig

__all__ = [
    "ConfigError",
    "Experiment",
    "load_experiment",
    "parse_experiment",
    "apply_overrides",
    "dump_toml",
    "resolved_config",
    "check_safe_name",
    "SAFE_NAME",
    "REFERENCE_TYPES",
    "DISTURBANCE_TYPES",
    "REFERENCE_MODELS",
    "DISTURBANCE_MODELS",
    "model_in",
    "spec_error_line",
    "load_bases",
    "build_signal",
]

SAFE_NAME = r"^[A-Za-z0-9][A-Za-z0-9_+-]{0,63}$"
"""Experiment names and controller labels name folders and files: letters, digits, ``_``, ``-``
and ``+``, starting with a letter or digit, at most 64 characters. So no separator, no ``.`` or
``..``, no hidden name and no empty one: nothing a run writes can land outside ``--out``."""
_SAFE_NAME_RULE = (
    "allowed: letters, digits, _ - +, starting with a letter or digit, at most 64 characters"
)


class ConfigError(BadInputError, ValueError):
    """An invalid experiment config; ``str(err)`` is one line naming the file and the key."""


def check_safe_name(value: str, what: str) -> str:
    """Return ``value`` if it is a safe file name (:data:`SAFE_NAME`), else raise ValueError.

    Args:
        value: an experiment name or a controller label.
        what: what it names, for the message (``"experiment name"``).
    """
    if not isinstance(value, str) or not re.fullmatch(SAFE_NAME, value):
        raise ValueError(f"{value!r} is not a safe {what}; {_SAFE_NAME_RULE}")
    return value


class _Strict(BaseModel):
    model_config = ConfigDict(extra="forbid", frozen=True)


# ---------------------------------------------------------------------------- signals
# Derived from the one registry (trms_sim.signals.SIGNALS): each signal class carries its
# config name and its parameter schema; "{u}" in a key is the unit of what the signal drives
# ("rad" for references, "Nm" for disturbance torques), so one spec serves both roles.
REFERENCE_TYPES = tuple(sig.signal_types("reference"))
"""Reference signal types (unit rad)."""
DISTURBANCE_TYPES = tuple(sig.signal_types("disturbance"))
"""External disturbance types (unit N·m)."""


def _signal_component_models(role: str, extra: Mapping[str, Any]) -> list[type[BaseModel]]:
    return sig.component_models(role, _Strict, extra)


REFERENCE_MODELS = _signal_component_models("reference", {})
"""The ``{type, parameters}`` model of each reference type, in :data:`REFERENCE_TYPES` order."""
DISTURBANCE_MODELS = _signal_component_models(
    "disturbance",
    {"joint": (Literal["yaw", "pitch"], Field(..., description="the MJCF hinge it acts on"))},
)
"""The ``{type, joint, parameters}`` model of each disturbance type, in order."""
if TYPE_CHECKING:  # a union built at run time is no static type; the models check it
    ReferenceComponent = Any
    DisturbanceComponent = Any
else:
    ReferenceComponent = Annotated[Union[tuple(REFERENCE_MODELS)], Field(discriminator="type")]  # noqa: UP007 - a union of a tuple
    DisturbanceComponent = Annotated[
        Union[tuple(DISTURBANCE_MODELS)],  # noqa: UP007 - a union of a tuple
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
    typ = getattr(component, "type")  # noqa: B009 - a field of a model derived at run time
    return sig.SIGNALS[typ].from_config(_signal_parameters(component, unit), base_dir, seed)


def _signal_parameters(component: Any, unit: str) -> dict[str, Any]:
    return sig.component_arguments(component, unit)


# ---------------------------------------------------------------------------- plant
class SensorConfig(_Strict):
    """Corruption of one sensor, in the sensor's own SI unit (rad, rad/s or N)."""

    noise_std: NonNeg = Field(0.0, description="standard deviation of white Gaussian noise")
    bias: Finite = Field(0.0, description="constant offset")
    resolution: NonNeg = Field(0.0, description="quantisation step; 0 for none")


class MeasurementConfig(_Strict):
    """The measurement model, per sensor label; off unless a sensor is listed."""

    seed: Seed | None = Field(
        None, description="noise seed (0 <= seed < 2**63); derived from run.seed if none"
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
    rig: RigConfig | None = Field(
        None, description="the laboratory rig's parameters, inputs and sensors (model trms_rig)"
    )


# ---------------------------------------------------------------------------- the rest
class ControllerConfig(_Strict):
    """One controller: a registry key and its parameters (validated against the registry)."""

    type: str = Field(..., description="registry key, e.g. impc or dob_mpc")
    label: str | None = Field(
        None, description="name of its output files (letters, digits, _ - +); the type by default"
    )
    parameters: dict[str, Any] = Field(
        default_factory=dict, description="the controller's parameters (see `trms list`)"
    )

    @field_validator("label")
    @classmethod
    def _safe_label(cls, v: str | None) -> str | None:
        return None if v is None else check_safe_name(v, "label (it names output files)")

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
    seed: Seed = Field(0, description="seeds noise and random gusts (0 <= seed < 2**63)")
    control_period_s: Pos | None = Field(
        None, description="controller period, a whole multiple of the physics step (default: it)"
    )
    max_abs_x1_rad: Pos = Field(4 * math.pi, description="divergence: |x1| above this")
    max_abs_x2_rad: Pos = Field(math.pi / 2, description="divergence: |x2| above this")
    max_abs_rate_rad_s: Pos = Field(100.0, description="divergence: |x3| or |x4| above this")
    latency: Literal["none", "measured"] | NonNeg = Field(
        "none",
        description="compute latency: none, measured (the controller's own time, rounded up to "
        "physics steps; not deterministic) or a time [s]",
    )


class RecordingConfig(_Strict):
    """What a run records."""

    enabled: bool = Field(True, strict=True, description="write <controller>.rrd")
    rig_rate_hz: Annotated[float, Field(strict=True, ge=50, le=1000)] = Field(
        50.0, description="rate of the 3D rig view"
    )
    chunk_s: Pos = Field(0.5, description="simulated time between sends to the recording")
    prediction_rate_hz: Annotated[float, Field(strict=False, ge=0, allow_inf_nan=False)] = Field(
        20.0,
        description="how often a predictive controller's plan is stored and recorded [Hz]"
        " (at least this rate, on control instants; 0 stores none)",
    )


class EnvConfig(_Strict):
    """The task of the Gymnasium environment (:class:`trms_sim.envs.TRMSEnv`): reward, timing.

    ``trms run`` does not use it; it makes one config file the whole definition of a task.
    The reward's terms are normalised to [0, 1] and the weights are relative: the per-step
    reward lies in [−1, 0] whatever they are (docs/integrations.md, "Reward").
    """

    error_scale_rad: tuple[Pos, Pos] = Field(
        (0.5, 0.5),
        description="(E1, E2): the angle errors the tracking terms saturate at [rad]",
    )
    tracking_weights: tuple[NonNeg, NonNeg] = Field(
        (1.0, 1.0), description="(q1, q2) on the normalised squared angle errors min(1, (e/E)²)"
    )
    effort_weights: tuple[NonNeg, NonNeg] = Field(
        (0.01, 0.01), description="(ρ1, ρ2) on the squared applied inputs over their bound"
    )
    rate_weights: tuple[NonNeg, NonNeg] = Field(
        (0.01, 0.01),
        description="(κ1, κ2) on the squared change of the action per step over its range",
    )
    control_period_s: Pos | None = Field(
        None,
        description="the env step (action repeat) [s]; default run.control_period_s if set,"
        " else 0.01",
    )


class Experiment(_Strict):
    """A validated experiment config."""

    name: str | None = Field(
        None,
        description="experiment name, its output folder (letters, digits, _ - +); the file stem"
        " by default",
    )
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
    env: EnvConfig = Field(
        default_factory=EnvConfig,
        description="the Gymnasium environment's task: reward and env step",
    )

    @field_validator("name")
    @classmethod
    def _safe_name(cls, v: str | None) -> str | None:
        return None if v is None else check_safe_name(v, "experiment name (it names a folder)")

    @model_validator(mode="after")
    def _check_period_and_labels(self) -> Experiment:
        dt = self.plant.timestep_s
        period = self.run.control_period_s or dt
        if whole_steps(period, dt) is None:
            raise ValueError(
                f"run.control_period_s: {period} s is not a whole multiple of "
                f"plant.timestep_s = {dt} s"
            )
        comps = [(f"references.{k}", "rad", getattr(self.references, k)) for k in ("x1", "x2")]
        comps += [(f"disturbances[{i}]", "Nm", d) for i, d in enumerate(self.disturbances)]
        for where, unit, comp in comps:
            if comp is not None:
                why = sig.SIGNALS[comp.type].check_parameters(_signal_parameters(comp, unit))
                if why is not None:
                    raise ValueError(f"{where}.parameters: {why}")
        names = [c.name for c in self.controllers]
        for i, c in enumerate(self.controllers):
            if c.label is None and not re.fullmatch(SAFE_NAME, c.type):
                # A type that is not a registered key is the error to report, not its shape:
                # "os:system" is an unknown controller first (and nothing is imported for it).
                raise ValueError(f"controllers[{i}].type: {_unsafe_type_problem(c.type)}")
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
        elif isinstance(p, str) and p.endswith(("_rad", "_Nm")) and p[:-4] in sig.SIGNALS:
            continue
        else:
            parts.append(("." if parts else "") + str(p))
    return "".join(parts) or "<top level>"


def _one_line(source: str, exc: ValidationError) -> str:
    # An unknown key comes first: a typo (duraton_s) also makes the real key "missing", and the
    # typo is the thing to fix.
    errors = sorted(exc.errors(), key=lambda e: e["type"] != "extra_forbidden")
    e = errors[0]
    key = _loc(e["loc"])
    msg = e["msg"]
    if e["type"] == "extra_forbidden":
        msg = "unknown key"
        parent = _parent_model_fields(e["loc"])
        close = difflib.get_close_matches(str(e["loc"][-1]), parent, n=1, cutoff=0.6)
        if close:
            msg += f" (did you mean {close[0]}?)"
        if parent:
            msg += f"; allowed: {', '.join(parent)}"
    elif e["type"] == "union_tag_invalid":
        ctx = e.get("ctx", {})
        msg = f"unknown type {ctx.get('tag')!r}; allowed: {ctx.get('expected_tags')}"
    elif e["type"] == "value_error":
        # Our own validators already name the key in their message.
        msg = msg.removeprefix("Value error, ")
        if key == "<top level>":
            return f"{source}: {msg}"
    elif key.endswith("seed") and e["type"] in ("less_than", "greater_than_equal"):
        msg = f"a seed must be 0 <= seed < 2**63 (got {e['input']!r})"
    elif "input" in e and not isinstance(e["input"], dict | list):
        msg += f" (got {_shown(e['input'])})"
    return f"{source}: {key}: {msg}{_more_errors(len(errors) - 1)}"


def _more_errors(n: int) -> str:
    """Return the note that a file has ``n`` errors besides the one reported (or nothing).

    Said in words after a ``;``, so it cannot be read as one more item of an ``allowed:``
    list; the next one is reported once this one is fixed (``trms validate FILE``).
    """
    if n <= 0:
        return ""
    return f"; and {n} more error{'s' if n > 1 else ''} in this file (fix this one first)"


def _unsafe_type_problem(type_: str) -> str:
    """Say why a controller type that is not a safe file name cannot be run (for messages)."""
    from trms_sim.controller import ControllerError, registry

    try:
        keys = list(registry())
    except ControllerError as exc:  # a broken plugin: say so rather than hide it
        return f"unknown controller {type_!r} ({exc})"
    if type_ not in keys:
        return (
            f"unknown controller {type_!r}; registered: {', '.join(keys) or '(none installed)'} "
            "(trms list shows their parameters)"
        )
    return f"{type_!r} is not a safe file name; set label=... ({_SAFE_NAME_RULE})"


def _shown(value: Any) -> str:
    # Say what TOML type was given: a quoted "2.5" is a string, true is a bool, not numbers.
    if isinstance(value, bool):
        return f"the boolean {str(value).lower()}"
    if isinstance(value, str):
        return f"the string {value!r}"
    return repr(value)


def _parent_model_fields(loc: Sequence[Any]) -> list[str]:
    """Return the keys allowed where an unknown key was found, by walking the schema."""
    model: Any = Experiment
    for p in list(loc)[:-1]:
        if isinstance(p, int):
            continue
        if isinstance(p, str) and hasattr(model, "model_fields") and p in model.model_fields:
            ann = model.model_fields[p].annotation
            model = model_in(ann)
        else:
            model = _tagged_model(p) or model
    return list(model.model_fields) if hasattr(model, "model_fields") else []


def load_bases(
    path: Path, bases: Sequence[str], overrides: Sequence[str], source: str
) -> list[tuple[Path, Experiment, dict[str, Any]]]:
    """Load the base experiments a sweep or tune file names, relative to the file.

    Args:
        path: the sweep or tune file.
        bases: its ``base`` entries (paths relative to it).
        overrides: ``dotted.key=value`` overrides applied to every base (its ``set``, then the
            command line's).
        source: how errors name the file.

    Returns:
        (path, experiment, resolved mapping) per base, in order.

    Raises:
        ConfigError: a base fails to load (one line, ``<source>: base: ...``), or two bases
            have the same experiment name (their outputs would collide).
    """
    out = []
    for rel in bases:
        bpath = Path(os.path.normpath(path.parent / rel))
        try:
            exp, data = load_experiment(bpath, list(overrides))
        except ConfigError as exc:
            raise ConfigError(f"{source}: base: {exc}") from None
        out.append((bpath, exp, data))
    names = [exp.name or bpath.stem for bpath, exp, _ in out]
    if len(set(names)) != len(names):
        raise ConfigError(f"{source}: base: experiment names must be unique, got {names}")
    return out


def check_bases_and_set(bases: Sequence[str], set_: Sequence[str]) -> None:
    """Check a sweep or tune file's ``base`` (at least one) and ``set`` (``key=value`` items).

    Raises:
        ValueError: naming the key (a model validator's error, turned into one line).
    """
    if not bases:
        raise ValueError("base: give at least one experiment file")
    for i, item in enumerate(set_):
        if "=" not in item:
            raise ValueError(f"set[{i}]: expected key=value, got {item!r}")


def spec_error_line(source: str, exc: ValidationError, root: type[BaseModel]) -> str:
    """One line naming ``source`` and the key of the first error of a sweep or tune file.

    The form the experiment files' errors take, for the schemas of the files built on them
    (``root``: their top-level model): an unknown key first (usually a typo, and the cause
    of the "missing" errors beside it) with the keys allowed there, else the first error.
    """
    errors = exc.errors()
    e = next((x for x in errors if x["type"] == "extra_forbidden"), errors[0])
    loc = e["loc"]
    key = "".join(f"[{p}]" if isinstance(p, int) else f".{p}" for p in loc).lstrip(".")
    msg = e["msg"]
    if e["type"] == "extra_forbidden":
        allowed = _allowed_keys(root, loc)
        msg = "unknown key" + (f"; allowed: {', '.join(allowed)}" if allowed else "")
    elif e["type"] == "value_error":
        msg = msg.removeprefix("Value error, ")
        if not key:
            return f"{source}: {msg}"  # the validators name the key in the message
    elif "input" in e and not isinstance(e["input"], dict | list):
        msg += f" (got {e['input']!r})"
    return f"{source}: {key or '<top level>'}: {msg}{_more_errors(len(errors) - 1)}"


def _allowed_keys(root: type[BaseModel], loc: Sequence[Any]) -> list[str]:
    """Return the keys (aliases where set) allowed where ``loc`` ends, walking from ``root``."""
    model: Any = root
    for p in list(loc)[:-1]:
        if isinstance(p, int) or not hasattr(model, "model_fields"):
            continue
        fields = {(f.alias or n): f for n, f in model.model_fields.items()}
        model = model_in(fields[p].annotation) if p in fields else None
    if not hasattr(model, "model_fields"):
        return []
    return [f.alias or n for n, f in model.model_fields.items()]


def model_in(ann: Any) -> Any:
    """Return the first pydantic model class inside a type annotation (``X | None``, ...), or None.

    The error messages use it to list the keys allowed where an unknown key was written.
    """
    import typing

    if isinstance(ann, type) and issubclass(ann, BaseModel):
        return ann
    for arg in typing.get_args(ann):
        found = model_in(arg)
        if found is not None:
            return found
    return None


def _tagged_model(tag: Any) -> Any:
    for m in REFERENCE_MODELS + DISTURBANCE_MODELS:
        if m.__name__ == f"{tag}_rad" or m.__name__ == f"{tag}_Nm" or m.__name__ == tag:
            return m
    return None


def parse_experiment(data: Mapping[str, Any], source: str = "<config>") -> Experiment:
    """Validate a config mapping; controller types and parameters are checked against the registry.

    Controller parameters are checked strictly, as the rest of the config is: a bool or a quoted
    string where a number is meant is an error.

    Raises:
        ConfigError: one line naming ``source`` and the key.
    """
    from trms_sim.controller import ControllerError, registry

    if "sweep" in data and "run" not in data:
        raise ConfigError(
            f"{source}: this is a sweep file (it has [sweep]): use `trms sweep {source}`"
        )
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
        _check_strict_params(reg[c.type], c.parameters, f"{source}: controllers[{i}].parameters")
    return exp


def _check_strict_params(cls: Any, params: Mapping[str, Any], where: str) -> None:
    # Strict validation in JSON mode: a JSON array is a valid tuple there, while a bool is no
    # number and a string no float (python-mode strict would also refuse TOML's lists).
    try:
        text = json.dumps(dict(params))
    except (TypeError, ValueError):
        return  # a TOML date or the like; lax validation above has already judged it
    try:
        cls.Params.model_validate_json(text, strict=True)
    except ValidationError as exc:
        e = exc.errors()[0]
        key = "".join(f"[{p}]" if isinstance(p, int) else f".{p}" for p in e["loc"])
        got = f" (got {_shown(e['input'])})" if "input" in e else ""
        raise ConfigError(f"{where}{key}: {e['msg']}{got}") from None


def resolved_config(
    exp: Experiment,
    base_dir: Path = Path("."),
    controllers: Sequence[str] | None = None,
    name: str | None = None,
) -> dict[str, Any]:
    """Return the experiment as a mapping with every value resolved, defaults included.

    Every key of the schema and every controller parameter is written with the value the run
    used, so the mapping alone (saved as ``config.toml``) reproduces the run, whatever defaults
    a later version has. Relative model files become absolute (table files already are).

    Args:
        exp: the validated experiment.
        base_dir: the folder of the config file, where a relative ``plant.model`` is found.
        controllers: names of the controllers to keep (all when None).
        name: the experiment name to write (``exp.name`` when None).
    """
    from trms_sim.controller import registry

    data = exp.model_dump(mode="json")
    data["name"] = name or exp.name
    model = data["plant"]["model"]
    if not Path(model).is_absolute() and (base_dir / model).is_file():
        data["plant"]["model"] = str((base_dir / model).resolve())
    reg = registry()
    ctrls = []
    for cc, cdata in zip(exp.controllers, data["controllers"], strict=True):
        if controllers is not None and cc.name not in controllers:
            continue
        params = reg[cc.type].validate_params(cc.parameters).model_dump(mode="json")
        cdata["parameters"] = params
        ctrls.append(cdata)
    data["controllers"] = ctrls
    return data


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
    raw = read_toml(path)
    if "sweep" in raw and "run" not in raw:
        raise ConfigError(f"{path}: this is a sweep file (it has [sweep]): use `trms sweep {path}`")
    data = apply_overrides(raw, overrides, source=str(path))
    if "name" not in data and not re.fullmatch(SAFE_NAME, path.stem):
        raise ConfigError(
            f"{path}: name: the file name {path.stem!r} is not a safe experiment name "
            f'({_SAFE_NAME_RULE}); set name = "..." in the file'
        )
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
