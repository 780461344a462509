"""The stage's sensors: a position encoder sampled every Delta, optionally a velocity sensor.

Quantisation (counts per metre) and additive Gaussian noise are seeded, so a noisy run is
reproducible sample for sample, in the offline simulation and in the plant node alike.
"""
from __future__ import annotations

import math
from typing import NamedTuple

import numpy as np


class Measurement(NamedTuple):
    """One encoder sample as the controller sees it (a named tuple: one is built every sample).

    :param t: sample time (s).
    :param x: measured position (m).
    :param v: measured velocity (m/s), or ``None`` when only position is measured.
    :param applied_force: mean force (N) the actuator delivered over the interval that ends at
        ``t`` (the drive's current measurement), or NaN when unknown.
    """

    t: float
    x: float
    v: float | None = None
    applied_force: float = math.nan


class Encoder:
    """Turns the true state into a :class:`Measurement`.

    :param counts_per_metre: resolution; 0 for an ideal (unquantised) encoder.
    :param position_noise_std: standard deviation of additive position noise (m).
    :param velocity_noise_std: standard deviation of additive velocity noise (m/s).
    :param measure_velocity: whether a velocity sensor exists (full-state variant).
    :param seed: seed of the noise generator.
    """

    def __init__(self, *, counts_per_metre: float = 0.0, position_noise_std: float = 0.0,
                 velocity_noise_std: float = 0.0, measure_velocity: bool = True,
                 seed: int = 0) -> None:
        for name, value in (('counts_per_metre', counts_per_metre),
                            ('position_noise_std', position_noise_std),
                            ('velocity_noise_std', velocity_noise_std)):
            if not (math.isfinite(value) and value >= 0.0):
                raise ValueError(f'encoder {name} must be finite and >= 0, got {value}')
        self.counts_per_metre = float(counts_per_metre)
        self.position_noise_std = float(position_noise_std)
        self.velocity_noise_std = float(velocity_noise_std)
        self.measure_velocity = bool(measure_velocity)
        self._rng = np.random.default_rng(seed)

    @property
    def draws_per_sample(self) -> int:
        """Normal draws :meth:`measure` takes from the generator per sample (0, 1 or 2)."""
        velocity_draws = self.measure_velocity and self.velocity_noise_std > 0.0
        return int(self.position_noise_std > 0.0) + int(velocity_draws)

    def standard_normals(self, count: int) -> np.ndarray:
        """The generator's next ``count`` standard normals, in the order :meth:`measure` would
        draw them one by one (position, then velocity; what a compiled loop reads ahead)."""
        return self._rng.standard_normal(count)

    def measure(self, t: float, x: float, v: float,
                applied_force: float = math.nan) -> Measurement:
        """Sample the true position ``x`` and velocity ``v`` at time ``t``."""
        xm = x
        if self.position_noise_std > 0.0:
            xm += self.position_noise_std * float(self._rng.standard_normal())
        if self.counts_per_metre > 0.0:
            xm = quantize(xm, self.counts_per_metre)
        vm = None
        if self.measure_velocity:
            vm = v
            if self.velocity_noise_std > 0.0:
                vm += self.velocity_noise_std * float(self._rng.standard_normal())
        return Measurement(t, xm, vm, applied_force)


def quantize(x: float, counts_per_metre: float) -> float:
    """``x`` (m) rounded to the nearest count (half to even), as an encoder reports it."""
    return round(x * counts_per_metre) / counts_per_metre
