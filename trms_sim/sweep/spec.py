"""The sweep file's schema: ``[sweep]``, ``[[sweep.vary]]``, validated with one-line errors."""

from __future__ import annotations

from collections.abc import Callable, Mapping
from typing import Annotated, Any, Literal

from pydantic import BaseModel, ConfigDict, Field, ValidationError, model_validator

from trms_sim.config import ConfigError, check_bases_and_set, spec_error_line

__all__ = [
    "CONTROLLERS_KEY",
    "STATUSES",
    "VarySpec",
    "SweepSpec",
    "SweepConfig",
    "parse_sweep",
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
        check_bases_and_set(self.bases, self.set_)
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
    """Check one ``sweep.vary`` entry: the keys its mode and distribution use, and no others.

    Raises:
        ValueError: naming ``where`` and the key.
    """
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
        _check_grid(where, v, only)
    else:
        _check_random(where, v, only)


def _check_grid(where: str, v: VarySpec, only: Callable[[set[str], str], None]) -> None:
    """Check a grid entry: values, or low, high and num (``only`` refuses the other keys)."""
    if v.distribution is not None:
        raise ValueError(
            f'{where}.distribution: only for mode = "random"; a grid uses values or low/high/num'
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
    assert v.low is not None and v.high is not None  # checked just above
    if v.spacing == "log" and not (v.low > 0 and v.high > 0):
        raise ValueError(f"{where}.low: spacing = 'log' needs low > 0 and high > 0")


def _check_random(where: str, v: VarySpec, only: Callable[[set[str], str], None]) -> None:
    """Check a random entry: its distribution and the keys it takes (``only``: no others)."""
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
        return
    need = ("mean", "std") if dist == "normal" else ("low", "high")
    for k in need:
        if getattr(v, k) is None:
            raise ValueError(f"{where}.{k}: required for {dist!r}")
    if dist == "normal":  # optionally clipped to [low, high]
        only({"mean", "std", "low", "high"}, "'normal'")
    else:
        only({"low", "high"}, repr(dist))
    if v.low is not None and v.high is not None and v.low > v.high:
        raise ValueError(f"{where}.high: must be >= low ({v.low}), got {v.high}")
    if dist == "log_uniform" and v.low is not None and v.low <= 0:
        raise ValueError(f"{where}.low: 'log_uniform' needs low > 0, got {v.low}")


def parse_sweep(data: Mapping[str, Any], source: str = "<sweep>") -> SweepConfig:
    """Validate a sweep mapping (the schema only; the base experiments are not read).

    Raises:
        ConfigError: one line naming ``source`` and the key.
    """
    try:
        return SweepConfig.model_validate(dict(data))
    except ValidationError as exc:
        raise ConfigError(spec_error_line(source, exc, SweepConfig)) from None
