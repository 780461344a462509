"""Reference trajectories ``y(t)`` with exact first and second derivatives."""
from __future__ import annotations

import bisect
import math
from dataclasses import dataclass
from typing import NamedTuple, Sequence


class ReferenceSample(NamedTuple):
    """Desired position ``y`` (m), velocity ``yd`` (m/s) and acceleration ``ydd`` (m/s^2).

    A named tuple, like the other records of a sample: one is built every sample.
    """

    y: float
    yd: float
    ydd: float

    def extrapolate(self, dt: float) -> 'ReferenceSample':
        """Constant-acceleration extrapolation by ``dt`` seconds (for a late reference)."""
        return ReferenceSample(self.y + self.yd * dt + 0.5 * self.ydd * dt * dt,
                               self.yd + self.ydd * dt, self.ydd)


class Reference:
    """Base class: ``evaluate(t)`` gives y, y', y'' at time ``t`` (s)."""

    def evaluate(self, t: float) -> ReferenceSample:
        raise NotImplementedError


@dataclass(frozen=True)
class SineReference(Reference):
    """``y = offset + B sin(Omega_bar t + phase)``; the paper's is B = 1, Omega_bar = 1."""

    amplitude: float = 1.0
    omega: float = 1.0
    phase: float = 0.0
    offset: float = 0.0

    def evaluate(self, t: float) -> ReferenceSample:
        return ReferenceSample(*sine_reference(t, self.amplitude, self.omega, self.phase,
                                               self.offset))


def sine_reference(t: float, amplitude: float, omega: float, phase: float,
                   offset: float) -> tuple[float, float, float]:
    """``(y, y', y'')`` of :class:`SineReference` on floats (what the compiled loop runs)."""
    arg = omega * t + phase
    s, c = math.sin(arg), math.cos(arg)
    return offset + amplitude * s, amplitude * omega * c, -amplitude * omega * omega * s


@dataclass(frozen=True)
class ConstantReference(Reference):
    """Hold a set point."""

    value: float = 0.0

    def evaluate(self, t: float) -> ReferenceSample:
        return ReferenceSample(self.value, 0.0, 0.0)


class PointToPointReference(Reference):
    """Smooth moves through ``(t_i, p_i)``: a quintic from rest to rest on each segment.

    Position, velocity and acceleration are continuous (acceleration starts and ends at 0);
    repeating a position makes a dwell. Before ``t_0`` and after ``t_n`` the end points hold.
    """

    def __init__(self, times: Sequence[float], positions: Sequence[float]) -> None:
        ts = tuple(float(v) for v in times)
        ps = tuple(float(v) for v in positions)
        if len(ts) < 1 or len(ts) != len(ps):
            raise ValueError('point-to-point reference needs as many times as positions')
        if any(b <= a for a, b in zip(ts, ts[1:])):
            raise ValueError('point-to-point reference times must be strictly increasing')
        if any(not math.isfinite(v) for v in ts + ps):
            raise ValueError('point-to-point reference entries must be finite')
        self.times, self.positions = ts, ps

    def evaluate(self, t: float) -> ReferenceSample:
        ts, ps = self.times, self.positions
        if t <= ts[0]:
            return ReferenceSample(ps[0], 0.0, 0.0)
        if t >= ts[-1]:
            return ReferenceSample(ps[-1], 0.0, 0.0)
        i = bisect.bisect_right(ts, t) - 1
        duration = ts[i + 1] - ts[i]
        dp = ps[i + 1] - ps[i]
        s = (t - ts[i]) / duration
        # s(τ) = 10τ³ - 15τ⁴ + 6τ⁵ and its derivatives.
        shape = s ** 3 * (10.0 + s * (-15.0 + 6.0 * s))
        rate = 30.0 * s * s * (1.0 - s) ** 2
        curvature = 60.0 * s * (1.0 - s) * (1.0 - 2.0 * s)
        return ReferenceSample(ps[i] + dp * shape, dp * rate / duration,
                               dp * curvature / duration ** 2)
