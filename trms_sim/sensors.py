"""The plant's measurement model: what each sensor adds to the truth, and its noise stream.

`SensorModel` and `MeasurementModel` are the ``[plant.measurement]`` settings;
`SensorCorruption` applies them to one plant's true measurements, drawing its noise from
its own stream (``numpy.random.default_rng(seed)``, in blocks of 4096 samples).
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from dataclasses import dataclass, field

import numpy as np

from trms_sim.mjcf import ModelError
from trms_sim.symbols import MEASUREMENT_LABELS

__all__ = ["SensorModel", "MeasurementModel", "SensorCorruption", "with_encoders"]


@dataclass(frozen=True)
class SensorModel:
    """What one sensor adds to the truth: bias, Gaussian noise, then quantisation.

    Attributes:
        noise_std: standard deviation of additive white Gaussian noise, sensor units.
        bias: constant offset, sensor units.
        resolution: quantisation step, sensor units; 0 means none.
    """

    noise_std: float = 0.0
    bias: float = 0.0
    resolution: float = 0.0

    def __post_init__(self) -> None:
        if not (self.noise_std >= 0 and self.resolution >= 0 and np.isfinite(self.bias)):
            raise ModelError("noise_std and resolution must be >= 0 and bias finite")


@dataclass(frozen=True)
class MeasurementModel:
    """Per-sensor corruption, keyed by measurement label (``x1``..``x4``, ``F1``, ``F2``).

    Off by default. Noise is drawn from ``numpy.random.default_rng(seed)``.
    """

    sensors: Mapping[str, SensorModel] = field(default_factory=dict)
    seed: int = 0

    def __post_init__(self) -> None:
        unknown = set(self.sensors) - set(MEASUREMENT_LABELS)
        if unknown:
            raise ModelError(
                f"unknown sensor(s) {sorted(unknown)}; allowed: {', '.join(MEASUREMENT_LABELS)}"
            )

    @property
    def active(self) -> bool:
        """True when any sensor is corrupted."""
        return any(s != SensorModel() for s in self.sensors.values())

    def vectors(self) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Return (noise_std, bias, resolution) as arrays in :data:`MEASUREMENT_LABELS` order."""
        models = [self.sensors.get(k, SensorModel()) for k in MEASUREMENT_LABELS]
        return (
            np.array([s.noise_std for s in models]),
            np.array([s.bias for s in models]),
            np.array([s.resolution for s in models]),
        )


def with_encoders(meas: MeasurementModel, counts_per_rev: int) -> MeasurementModel:
    """Return ``meas`` with angle encoders on x1, x2 where no resolution is given.

    Args:
        meas: the measurement model as configured.
        counts_per_rev: the encoders' counts per revolution (a step of 2π/counts [rad]);
            0 leaves ``meas`` as it is.
    """
    if counts_per_rev == 0:
        return meas
    step = 2 * math.pi / counts_per_rev
    sensors = dict(meas.sensors)
    for label in ("x1", "x2"):
        s = sensors.get(label, SensorModel())
        if s.resolution == 0:
            sensors[label] = SensorModel(s.noise_std, s.bias, step)
    return MeasurementModel(sensors, meas.seed)


class SensorCorruption:
    """A measurement model applied to one plant's sensors, with the plant's noise stream.

    Args:
        measurement: the per-sensor bias, noise and quantisation.

    Attributes:
        measurement: as given.
        active: True when :meth:`corrupt` changes a measurement.
    """

    NOISE_BLOCK = 4096
    """Noise samples drawn per numpy call: one call per 4096 measurements, not per one."""

    def __init__(self, measurement: MeasurementModel) -> None:
        self.measurement = measurement
        self._noise_std, self._bias, self._resolution = measurement.vectors()
        self.active = measurement.active
        # Sensors that are only quantised (no bias, no noise anywhere): (index, step) pairs.
        only_q = not np.any(self._noise_std) and not np.any(self._bias)
        self._quantise_only = (
            [(int(i), float(self._resolution[i])) for i in np.flatnonzero(self._resolution)]
            if self.active and only_q
            else []
        )
        self.reseed(measurement.seed)

    def reseed(self, seed: int) -> None:
        """Restart the noise stream from ``seed`` (as at a plant's reset)."""
        # The generator is made at the first draw: making it (SeedSequence) costs a fifth
        # of an env reset, and a plant with ideal sensors never draws.
        self._seed = seed
        self._rng: np.random.Generator | None = None
        self._noise = np.empty((0, len(MEASUREMENT_LABELS)))
        self._noise_i = 0

    def corrupt(self, y: np.ndarray) -> np.ndarray:
        """Add bias, noise and quantisation to the true measurement ``y`` in place; return it.

        Each call draws the next noise sample of the stream (labels: MEASUREMENT_LABELS).
        """
        if self._quantise_only:
            # Quantisation alone (the rig's encoders): Python's round is numpy's (half to
            # even), at a fraction of the masked numpy path's cost per physics step.
            for i, res in self._quantise_only:
                y[i] = round(float(y[i]) / res) * res
        elif self.active:
            if self._noise_i >= len(self._noise):
                if self._rng is None:
                    self._rng = np.random.default_rng(self._seed)
                shape = (self.NOISE_BLOCK, len(MEASUREMENT_LABELS))
                self._noise = self._rng.standard_normal(shape) * self._noise_std
                self._noise_i = 0
            y += self._bias + self._noise[self._noise_i]
            self._noise_i += 1
            q = self._resolution > 0
            if q.any():
                y[q] = np.round(y[q] / self._resolution[q]) * self._resolution[q]
        return y
