"""The plant node's plant without ROS: the stage and its encoder under zero-order-hold commands.

:class:`SampledPlant` is what the plant node runs and what :func:`~friction_control.sim.
simulation.simulate` steps on the Python engine; the compiled engine
(:mod:`friction_control.sim.compiled`) builds its records from one. A module of its own, below
both, so that neither engine imports the other's module to reach it.
"""
from __future__ import annotations

import math
from typing import NamedTuple

from friction_control.control.laws import Oracle
from friction_control.physics.encoder import Encoder, Measurement
from friction_control.physics.forces import ExternalForce
from friction_control.physics.lugre import LuGreFriction, LuGreStage
from friction_control.physics.plant import (IntervalReport, PlantParameters, StickSlipPlant,
                                            merge_reports)
from friction_control.sim.clock import ns_to_s
from friction_control.sim.sample import Reading, reading
from friction_control.sim.scenario import Scenario


class GroundTruth(NamedTuple):
    """What the plant really did, for analysis and for the oracle baseline only.

    Instantaneous values at ``t``; ``applied_force``, ``psi_mean`` and ``stuck_time`` refer to
    the interval since the previous sample. A named tuple, like the plant's records: one is
    built every sample.
    """

    t: float
    x: float
    v: float
    friction: float
    tau1: float
    applied_force: float
    psi_mean: float
    stuck_time: float

    @property
    def psi(self) -> float:
        return self.tau1 - self.friction

    def oracle(self) -> Oracle:
        return Oracle(x=self.x, v=self.v, tau1=self.tau1)


class SampledPlant:
    """The stage plus its encoder, advanced under zero-order-hold commands.

    Between two samples the command may change any number of times (realtime mode: a command
    takes effect when it arrives); :meth:`sample` reports the time-mean force actually applied
    since the previous sample, which is what an exact force balance needs.
    """

    def __init__(self, params: PlantParameters, external_force: ExternalForce,
                 encoder: Encoder, *, x0: float = 0.0, v0: float = 0.0,
                 t0_ns: int = 0, method: str = 'auto') -> None:
        self.plant: StickSlipPlant | LuGreStage
        if isinstance(params.friction, LuGreFriction):  # its own integrator: no method
            self.plant = LuGreStage.from_parameters(params, external_force, x0=x0, v0=v0,
                                                    t0=ns_to_s(t0_ns))
        else:
            self.plant = StickSlipPlant(params, external_force, x0=x0, v0=v0,
                                        t0=ns_to_s(t0_ns), method=method)
        self.encoder = encoder
        self.t_ns = t0_ns
        self.has_memory = isinstance(self.plant, LuGreStage)
        """Whether the friction has a state of its own (LuGre's bristle deflection z)."""
        self.bristle_deflections: list[float] | None = None
        """Set to a list (``simulate`` does, for a plant with memory): z (m) is appended at
        each sample read."""
        self._reports: list[IntervalReport] = []
        t0 = self.plant.state.t
        self._last = IntervalReport(t_start=t0, t_end=t0, applied_force=0.0,
                                    friction_mean=self.plant.friction_now(0.0),
                                    tau1_mean=external_force(t0),
                                    friction_end=self.plant.friction_now(0.0),
                                    tau1_end=external_force(t0), stuck_time=0.0)

    @classmethod
    def from_scenario(cls, scenario: Scenario, method: str = 'auto') -> 'SampledPlant':
        """The scenario's plant; ``method`` as :class:`StickSlipPlant`'s (``'general'``: the
        reference integrator everywhere)."""
        pl = scenario.values['plant']
        return cls(scenario.plant_parameters(), scenario.external_force(), scenario.encoder(),
                   x0=pl['initial_position_m'], v0=pl['initial_velocity_m_s'], method=method)

    @property
    def bristle_deflection(self) -> float:
        """LuGre's bristle deflection z (m) now; NaN for a static law."""
        return self.plant.z if isinstance(self.plant, LuGreStage) else math.nan

    @property
    def last_report(self) -> IntervalReport:
        """The last sampled interval's report (before any: the initial state's)."""
        return self._last

    def advance_to(self, t_ns: int, tau2: float) -> None:
        """Integrate to ``t_ns`` holding ``tau2`` (already validated as finite)."""
        if t_ns <= self.t_ns:
            return
        self._reports.append(self.plant.advance(ns_to_s(t_ns), tau2))
        self.t_ns = t_ns

    def read(self) -> Reading:
        """The sample at the current time, as the loop takes it
        (:func:`~friction_control.sim.sample.reading`)."""
        if self._reports:
            self._last = merge_reports(self._reports)
            self._reports = []
        x, v = self.plant.position_velocity()
        if self.bristle_deflections is not None:
            self.bristle_deflections.append(self.bristle_deflection)
        return reading(*self._last, self.encoder.parameters(), self.encoder.normals(), 0,
                       ns_to_s(self.t_ns), x, v)[0]

    def sample(self) -> tuple[Measurement, GroundTruth]:
        """Encoder reading and ground truth at the current time."""
        r = self.read()
        meas = Measurement(r.t, r.x_meas, r.v_meas if self.encoder.measure_velocity else None,
                           r.applied_measured)
        return meas, GroundTruth(r.t, r.x, r.v, r.friction, r.tau1, r.applied, r.psi_mean,
                                 r.stuck_time)
