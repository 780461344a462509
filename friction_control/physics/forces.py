"""External forces ``tau1(t)``: the unknown loads and noise acting on the stage.

Every force is a deterministic function of time (random ones are fixed by a seed), evaluated
continuously by the integrator. Forces also say where they are not smooth
(:meth:`ExternalForce.breakpoints`) and how fast they can change (``bandwidth``, rad/s), so the
plant can stop its steps at kinks and scan a sticking interval finely enough not to miss a
break-away. Every force here is, exactly, a sum of sinusoids and piecewise-linear profiles
(:meth:`ExternalForce.closed_form`, :class:`ForceTerms`); that is what lets the plant solve a slip
phase in closed form instead of integrating it numerically.
"""
from __future__ import annotations

import bisect
import math
from dataclasses import dataclass, field
from typing import Sequence

import numpy as np


class ExternalForce:
    """Base class: ``tau1(t)`` in newtons."""

    bandwidth: float = 0.0

    def __call__(self, t: float) -> float:
        raise NotImplementedError

    def breakpoints(self, t0: float, t1: float) -> list[float]:
        """Times in the open interval ``(t0, t1)`` where the force or its slope jumps."""
        return []

    def closed_form(self) -> 'ForceTerms | None':
        """This force as sinusoids plus piecewise-linear profiles, exactly; ``None`` if it is
        not of that form (the plant then integrates numerically)."""
        return None

    def __add__(self, other: 'ExternalForce') -> 'ExternalForce':
        return SumForce((self, other))


@dataclass(frozen=True)
class ZeroForce(ExternalForce):
    """No external force."""

    def __call__(self, t: float) -> float:
        return 0.0

    def closed_form(self) -> 'ForceTerms':
        return ForceTerms()


@dataclass(frozen=True)
class SineForce(ExternalForce):
    """``A sin(Omega t + phase)``: the paper's harmonic forcing."""

    amplitude: float
    omega: float
    phase: float = 0.0

    @property
    def bandwidth(self) -> float:  # type: ignore[override]
        return abs(self.omega)

    def __call__(self, t: float) -> float:
        return self.amplitude * math.sin(self.omega * t + self.phase)

    def closed_form(self) -> 'ForceTerms':
        return ForceTerms(((self.amplitude, self.omega, self.phase),))


@dataclass(frozen=True)
class BandLimitedNoise(ExternalForce):
    """Random force with standard deviation ``std`` and spectrum flat up to ``cutoff`` rad/s.

    Realised as a sum of ``components`` sinusoids with seeded random frequencies and phases,
    so it is smooth, reproducible from the seed, and can be evaluated at any time.
    """

    std: float
    cutoff: float
    seed: int = 0
    components: int = 32
    _freqs: np.ndarray = field(init=False, repr=False, compare=False)
    _phases: np.ndarray = field(init=False, repr=False, compare=False)

    def __post_init__(self) -> None:
        if not (self.std >= 0.0 and self.cutoff > 0.0 and self.components >= 1):
            raise ValueError('band-limited noise needs std >= 0, cutoff > 0, components >= 1')
        rng = np.random.default_rng(self.seed)
        object.__setattr__(self, '_freqs',
                           rng.uniform(0.05 * self.cutoff, self.cutoff, self.components))
        object.__setattr__(self, '_phases', rng.uniform(0.0, 2.0 * math.pi, self.components))

    @property
    def bandwidth(self) -> float:  # type: ignore[override]
        return self.cutoff

    def __call__(self, t: float) -> float:
        amplitude = self.std * math.sqrt(2.0 / self.components)
        return amplitude * float(np.sum(np.sin(self._freqs * t + self._phases)))

    def closed_form(self) -> 'ForceTerms':
        amplitude = self.std * math.sqrt(2.0 / self.components)
        return ForceTerms(tuple((amplitude, float(w), float(p))
                                for w, p in zip(self._freqs, self._phases)))


@dataclass(frozen=True)
class PiecewiseLinearForce(ExternalForce):
    """Load profile through ``(t_i, f_i)``, linear between, constant outside the table.

    With ``hold=True`` the profile is a staircase instead: ``f_i`` from ``t_i`` until
    ``t_{i+1}`` (steps in the load).
    """

    times: tuple[float, ...]
    values: tuple[float, ...]
    hold: bool = False

    def __init__(self, times: Sequence[float], values: Sequence[float],
                 hold: bool = False) -> None:
        ts = tuple(float(v) for v in times)
        fs = tuple(float(v) for v in values)
        if not ts or len(ts) != len(fs):
            raise ValueError('load profile needs as many times as values, at least one')
        if any(b <= a for a, b in zip(ts, ts[1:])):
            raise ValueError('load profile times must be strictly increasing')
        if any(not math.isfinite(v) for v in ts + fs):
            raise ValueError('load profile entries must be finite')
        object.__setattr__(self, 'times', ts)
        object.__setattr__(self, 'values', fs)
        object.__setattr__(self, 'hold', bool(hold))

    def __call__(self, t: float) -> float:
        ts, fs = self.times, self.values
        if t < ts[0]:
            return fs[0]
        if t >= ts[-1]:
            return fs[-1]
        i = bisect.bisect_right(ts, t) - 1
        if self.hold:
            return fs[i]
        return fs[i] + (fs[i + 1] - fs[i]) * (t - ts[i]) / (ts[i + 1] - ts[i])

    def breakpoints(self, t0: float, t1: float) -> list[float]:
        return [t for t in self.times if t0 < t < t1]

    def closed_form(self) -> 'ForceTerms':
        return ForceTerms(profiles=(self,))

    def piece(self, t_a: float, t_b: float) -> tuple[float, float]:
        """Value at ``t_a`` and slope of the linear piece that covers ``(t_a, t_b)``.

        ``(t_a, t_b)`` must hold no breakpoint. At a breakpoint ``t_a`` this is the limit from
        the right, and at ``t_b`` the piece's own value, not the next piece's: what a smooth
        interval ending at a step needs.
        """
        ts, fs = self.times, self.values
        mid = 0.5 * (t_a + t_b)
        if mid < ts[0]:
            return fs[0], 0.0
        if mid >= ts[-1]:
            return fs[-1], 0.0
        i = bisect.bisect_right(ts, mid) - 1
        if self.hold:
            return fs[i], 0.0
        slope = (fs[i + 1] - fs[i]) / (ts[i + 1] - ts[i])
        return fs[i] + slope * (t_a - ts[i]), slope

    def integral(self, t0: float, t1: float) -> float:
        """Exact ``int_t0^t1 f dt`` (piece by piece), for ``t1 >= t0``."""
        cuts = [t0, *self.breakpoints(t0, t1), t1]
        total = 0.0
        for a, b in zip(cuts, cuts[1:]):
            value, slope = self.piece(a, b)
            total += (b - a) * (value + 0.5 * slope * (b - a))
        return total


def StepForce(time: float, value: float, initial: float = 0.0) -> PiecewiseLinearForce:
    """A step from ``initial`` to ``value`` at ``time`` (a load put on the stage)."""
    return PiecewiseLinearForce((time - 1.0, time), (initial, value), hold=True)


@dataclass(frozen=True)
class SumForce(ExternalForce):
    """Sum of forces."""

    terms: tuple[ExternalForce, ...]

    @property
    def bandwidth(self) -> float:  # type: ignore[override]
        return max((f.bandwidth for f in self.terms), default=0.0)

    def __call__(self, t: float) -> float:
        return sum(f(t) for f in self.terms)

    def breakpoints(self, t0: float, t1: float) -> list[float]:
        return sorted({b for f in self.terms for b in f.breakpoints(t0, t1)})

    def closed_form(self) -> 'ForceTerms | None':  # type: ignore[override]
        parts = [f.closed_form() for f in self.terms]
        if any(p is None for p in parts):
            return None
        return ForceTerms(sum((p.sines for p in parts), ()),  # type: ignore[union-attr]
                          sum((p.profiles for p in parts), ()))  # type: ignore[union-attr]


@dataclass(frozen=True)
class ForceTerms:
    """``tau1(t) = sum_j A_j sin(Omega_j t + phi_j) + sum of piecewise-linear profiles``.

    :param sines: ``(A_j, Omega_j, phi_j)`` of each sinusoid (N, rad/s, rad).
    :param profiles: the piecewise-linear load profiles.
    """

    sines: tuple[tuple[float, float, float], ...] = ()
    profiles: tuple[PiecewiseLinearForce, ...] = ()

    def piece(self, t_a: float, t_b: float) -> tuple[float, float]:
        """Value at ``t_a`` and slope of the profiles' sum on ``(t_a, t_b)`` (no breakpoint
        inside): between breakpoints that part of the force is one straight line."""
        value = slope = 0.0
        for profile in self.profiles:
            v, s = profile.piece(t_a, t_b)
            value += v
            slope += s
        return value, slope

    def integral(self, t0: float, t1: float) -> float:
        """Exact ``int_t0^t1 tau1 dt``; each sinusoid as ``2 A sin(Omega d/2) / Omega`` times
        the sine at the mid-phase (``d = t1 - t0``), which stays exact as ``Omega -> 0``."""
        d = t1 - t0
        mid = 0.5 * (t0 + t1)
        total = 0.0
        for amplitude, omega, phase in self.sines:
            half = 0.5 * omega * d
            sinc = math.sin(half) / half if half != 0.0 else 1.0
            total += amplitude * d * sinc * math.sin(omega * mid + phase)
        for profile in self.profiles:
            total += profile.integral(t0, t1)
        return total
