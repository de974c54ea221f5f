"""Time signals shared by references and external disturbances.

Every signal is a frozen dataclass with ``sample(t)``, vectorised over an array of times t [s],
returning values in the unit of whatever it drives (rad for references, N·m for torques).
Random signals are seeded and are a pure function of (seed, t): the same seed always gives
the same values, whatever order the times are asked in.
"""

from __future__ import annotations

import csv
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

__all__ = [
    "Signal",
    "Constant",
    "StepSchedule",
    "Step",
    "Pulse",
    "Sinusoid",
    "Ramp",
    "Square",
    "Chirp",
    "Table",
    "RandomGust",
    "DiscreteGust",
    "Sum",
]


class Signal:
    """Base class: a scalar function of time, sampled on arrays."""

    def sample(self, t: np.ndarray) -> np.ndarray:
        """Return the signal at times ``t`` [s], same shape as ``t``."""
        raise NotImplementedError

    def __call__(self, t: float) -> float:
        """Return the signal at one time ``t`` [s]."""
        return float(self.sample(np.asarray([t], dtype=float))[0])


@dataclass(frozen=True)
class Constant(Signal):
    """A constant ``value``."""

    value: float = 0.0

    def sample(self, t: np.ndarray) -> np.ndarray:
        """Return ``value`` at every time."""
        return np.full(np.shape(t), float(self.value))


@dataclass(frozen=True)
class StepSchedule(Signal):
    """Piecewise-constant: ``values[i]`` from ``times_s[i]`` until the next time.

    Before ``times_s[0]`` the signal is ``initial``. The paper's step scenario is one of these.
    """

    times_s: tuple[float, ...]
    values: tuple[float, ...]
    initial: float = 0.0

    def __post_init__(self) -> None:
        if len(self.times_s) != len(self.values):
            raise ValueError("times_s and values must have the same length")
        if any(b < a for a, b in zip(self.times_s, self.times_s[1:], strict=False)):
            raise ValueError("times_s must be non-decreasing")

    def sample(self, t: np.ndarray) -> np.ndarray:
        """Return the value in force at each time."""
        t = np.asarray(t, dtype=float)
        levels = np.concatenate([[self.initial], np.asarray(self.values, dtype=float)])
        idx = np.searchsorted(np.asarray(self.times_s, dtype=float), t, side="right")
        return levels[idx]


@dataclass(frozen=True)
class Step(Signal):
    """``amplitude`` from ``start_s`` on, zero before."""

    amplitude: float
    start_s: float = 0.0

    def sample(self, t: np.ndarray) -> np.ndarray:
        """Return the step at each time."""
        return np.where(np.asarray(t) >= self.start_s, float(self.amplitude), 0.0)


@dataclass(frozen=True)
class Pulse(Signal):
    """``amplitude`` on [start_s, start_s + duration_s), zero elsewhere."""

    amplitude: float
    start_s: float
    duration_s: float

    def sample(self, t: np.ndarray) -> np.ndarray:
        """Return the pulse at each time."""
        t = np.asarray(t)
        on = (t >= self.start_s) & (t < self.start_s + self.duration_s)
        return np.where(on, float(self.amplitude), 0.0)


@dataclass(frozen=True)
class Sinusoid(Signal):
    """``offset + amplitude·sin(2π frequency_hz (t − start_s) + phase_rad)`` from ``start_s``.

    The paper's circle is x1: 0.3 sin(0.4 t + π/2) and x2: 0.3 sin(0.4 t), with 0.4 rad/s
    = 0.4/(2π) Hz. Before ``start_s`` the signal is ``offset``.
    """

    amplitude: float
    frequency_hz: float
    phase_rad: float = 0.0
    offset: float = 0.0
    start_s: float = 0.0

    def sample(self, t: np.ndarray) -> np.ndarray:
        """Return the sinusoid at each time."""
        t = np.asarray(t, dtype=float)
        wave = self.amplitude * np.sin(
            2.0 * np.pi * self.frequency_hz * (t - self.start_s) + self.phase_rad
        )
        return self.offset + np.where(t >= self.start_s, wave, 0.0)


@dataclass(frozen=True)
class Ramp(Signal):
    """``initial`` until ``start_s``, then slope ``rate_per_s`` until it reaches ``final``."""

    rate_per_s: float
    start_s: float = 0.0
    initial: float = 0.0
    final: float | None = None

    def sample(self, t: np.ndarray) -> np.ndarray:
        """Return the ramp at each time, held at ``final`` once reached."""
        t = np.asarray(t, dtype=float)
        v = self.initial + self.rate_per_s * np.clip(t - self.start_s, 0.0, None)
        if self.final is not None:
            v = np.minimum(v, self.final) if self.rate_per_s >= 0 else np.maximum(v, self.final)
        return v


@dataclass(frozen=True)
class Square(Signal):
    """A square wave between ``offset ± amplitude`` with period ``period_s``, high first."""

    amplitude: float
    period_s: float
    offset: float = 0.0
    duty: float = 0.5
    start_s: float = 0.0

    def __post_init__(self) -> None:
        if self.period_s <= 0 or not 0 < self.duty < 1:
            raise ValueError("period_s must be > 0 and duty in (0, 1)")

    def sample(self, t: np.ndarray) -> np.ndarray:
        """Return the square wave at each time (``offset`` before ``start_s``)."""
        t = np.asarray(t, dtype=float)
        phase = np.mod(t - self.start_s, self.period_s) / self.period_s
        wave = np.where(phase < self.duty, self.amplitude, -self.amplitude)
        return self.offset + np.where(t >= self.start_s, wave, 0.0)


@dataclass(frozen=True)
class Chirp(Signal):
    """A linear chirp from ``f0_hz`` to ``f1_hz`` over ``duration_s``, from ``start_s``."""

    amplitude: float
    f0_hz: float
    f1_hz: float
    duration_s: float
    offset: float = 0.0
    start_s: float = 0.0

    def sample(self, t: np.ndarray) -> np.ndarray:
        """Return the chirp at each time; ``offset`` outside [start_s, start_s + duration_s]."""
        t = np.asarray(t, dtype=float)
        tau = np.clip(t - self.start_s, 0.0, self.duration_s)
        k = (self.f1_hz - self.f0_hz) / self.duration_s
        wave = self.amplitude * np.sin(2.0 * np.pi * (self.f0_hz * tau + 0.5 * k * tau**2))
        on = (t >= self.start_s) & (t <= self.start_s + self.duration_s)
        return self.offset + np.where(on, wave, 0.0)


@dataclass(frozen=True)
class Table(Signal):
    """Values read from a CSV file with a time column and a value column.

    Between rows the value is interpolated linearly (``interpolation="linear"``) or held
    (``"previous"``); outside the table it is held at the first or last value.
    """

    times_s: tuple[float, ...]
    values: tuple[float, ...]
    interpolation: str = "linear"

    @classmethod
    def from_csv(
        cls, path: str | Path, column: str, time_column: str = "t_s", interpolation: str = "linear"
    ) -> Table:
        """Read ``time_column`` and ``column`` from a CSV file with a header row."""
        with open(path, newline="") as fh:
            reader = csv.DictReader(fh)
            if reader.fieldnames is None or time_column not in reader.fieldnames:
                raise ValueError(f"{path}: no column {time_column!r}")
            if column not in reader.fieldnames:
                raise ValueError(
                    f"{path}: no column {column!r}; columns are {', '.join(reader.fieldnames)}"
                )
            rows = [(float(r[time_column]), float(r[column])) for r in reader]
        if not rows:
            raise ValueError(f"{path}: the table has no rows")
        times, values = zip(*rows, strict=True)
        return cls(tuple(times), tuple(values), interpolation)

    def __post_init__(self) -> None:
        if self.interpolation not in ("linear", "previous"):
            raise ValueError("interpolation must be 'linear' or 'previous'")
        if any(b <= a for a, b in zip(self.times_s, self.times_s[1:], strict=False)):
            raise ValueError("table times must be strictly increasing")

    def sample(self, t: np.ndarray) -> np.ndarray:
        """Return the interpolated table value at each time."""
        ts = np.asarray(self.times_s)
        vs = np.asarray(self.values)
        t = np.asarray(t, dtype=float)
        if self.interpolation == "linear":
            return np.interp(t, ts, vs)
        idx = np.clip(np.searchsorted(ts, t, side="right") - 1, 0, len(vs) - 1)
        return vs[idx]


@dataclass(frozen=True)
class RandomGust(Signal):
    """A seeded random gust: an Ornstein-Uhlenbeck process held on a grid of ``dt_s``.

    Stationary standard deviation ``std`` and correlation time ``correlation_time_s``; mean
    ``mean``. Zero before ``start_s``. The path is drawn once per (seed, grid) so that values
    depend only on t, not on the order of calls.
    """

    std: float
    correlation_time_s: float
    seed: int = 0
    mean: float = 0.0
    start_s: float = 0.0
    dt_s: float = 1e-3
    _cache: dict = field(default_factory=dict, repr=False, compare=False, hash=False)

    def _path(self, n: int) -> np.ndarray:
        path = self._cache.get("path")
        if path is not None and len(path) >= n:
            return path
        n = max(n, 2 * (0 if path is None else len(path)), 1024)
        rng = np.random.default_rng(self.seed)
        a = np.exp(-self.dt_s / self.correlation_time_s)
        e = rng.standard_normal(n) * self.std * np.sqrt(1.0 - a * a)
        out = np.empty(n)
        out[0] = rng.standard_normal() * self.std
        # A first-order recursion; scipy.signal.lfilter runs it in C.
        from scipy.signal import lfilter

        out[1:] = lfilter([1.0], [1.0, -a], e[1:], zi=[a * out[0]])[0]
        self._cache["path"] = out
        return out

    def sample(self, t: np.ndarray) -> np.ndarray:
        """Return the gust at each time."""
        t = np.asarray(t, dtype=float)
        k = np.floor(np.clip(t - self.start_s, 0.0, None) / self.dt_s + 1e-9).astype(np.int64)
        path = self._path(int(k.max(initial=0)) + 1)
        return np.where(t >= self.start_s, self.mean + path[k], 0.0)


@dataclass(frozen=True)
class DiscreteGust(Signal):
    """A "1 − cosine" discrete gust of peak ``amplitude`` lasting ``duration_s``."""

    amplitude: float
    start_s: float
    duration_s: float

    def sample(self, t: np.ndarray) -> np.ndarray:
        """Return the gust at each time."""
        t = np.asarray(t, dtype=float)
        tau = (t - self.start_s) / self.duration_s
        on = (tau >= 0) & (tau <= 1)
        return np.where(on, 0.5 * self.amplitude * (1.0 - np.cos(2.0 * np.pi * tau)), 0.0)


@dataclass(frozen=True)
class Sum(Signal):
    """The sum of several signals."""

    terms: tuple[Signal, ...]

    def sample(self, t: np.ndarray) -> np.ndarray:
        """Return the sum of the terms at each time."""
        t = np.asarray(t, dtype=float)
        out = np.zeros(np.shape(t))
        for term in self.terms:
            out = out + term.sample(t)
        return out
