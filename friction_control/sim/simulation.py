"""The sampled loop, without ROS: plant and encoder, reference, controller, one sample at a time.

:class:`SampledPlant` is exactly what the plant node runs; the reference and controller steps
are the core objects the other two nodes run. :func:`simulate` runs the sample's one sequence
(:func:`~friction_control.sim.sample.run_samples`) on them, in the order a lockstep run through
DDS takes, so the two agree sample for sample; with ``engine='compiled'`` the same sequence
runs compiled on their records (:mod:`friction_control.sim.compiled`). Time is the sample
clock's (:class:`~friction_control.sim.clock.SampleClock`), the nodes' own.
"""
from __future__ import annotations

import math
from typing import NamedTuple

import numpy as np

from friction_control.control.laws import Controller, Oracle
from friction_control.control.plugins import CheckedEstimator
from friction_control.physics.encoder import Encoder, Measurement
from friction_control.physics.forces import ExternalForce
from friction_control.physics.lugre import LuGreFriction, LuGreStage
from friction_control.physics.plant import (IntervalReport, PlantDivergedError,
                                            PlantParameters, StickSlipPlant, merge_reports)
from friction_control.physics.reference import Reference
from friction_control.sim.clock import ns_to_s
from friction_control.sim.metrics import COLUMNS
from friction_control.sim.sample import (OK, CommandDivergedError, Reading, columns,
                                         command_diverged_message, reading, run_samples)
from friction_control.sim.scenario import Scenario

DIVERGED = (PlantDivergedError, CommandDivergedError)
"""What :func:`simulate` raises when the closed loop runs away (a study records the point as
failed with the message; the command line prints it)."""

ENGINES = ('compiled', 'python')
"""What runs :func:`simulate`'s loop: ``compiled`` (:mod:`friction_control.sim.compiled`: the
sample's functions compiled with numba, on the plant's Dormand-Prince path or LuGre's Radau
IIA) or ``python`` (the objects the nodes run, any scenario and any controller)."""


def fast_engine() -> str:
    """The engine the commands run unless told otherwise: ``compiled`` where numba imports,
    ``python`` where it does not (the same numbers either way: :func:`run_offline`)."""
    try:
        import numba  # noqa: F401  (the compiled engine's; imported here only to know)
    except ImportError:
        return 'python'
    return 'compiled'


PLUGIN_ENGINE_NOTE = ('runs on the Python engine: the compiled engine compiles the '
                      "package's own estimators, not one another package registers")
"""Why a run of a plugin estimator is not compiled (the commands print it)."""


def engine_for(controller: Controller | None, engine: str) -> tuple[str, str]:
    """The engine that runs ``controller`` when ``engine`` is asked for, and why, when it is
    another: an estimator of another package (a plugin) runs on the Python engine (every
    plant the scenario files make, LuGre's too, has a record)."""
    estimator = getattr(controller, 'estimator', None)
    if engine == 'compiled' and isinstance(estimator, CheckedEstimator):
        return 'python', f'estimator {estimator.name} is a plugin: it {PLUGIN_ENGINE_NOTE}'
    return engine, ''


def run_offline(scenario: Scenario, duration: float | None = None,
                controller: Controller | None = None, reference: Reference | None = None,
                *, engine: str) -> dict[str, np.ndarray]:
    """What the commands (``simulate``, ``compare``, ``sweep``) run: :func:`simulate` on
    ``engine``, on the plant path the two engines share (Dormand-Prince,
    ``method='general'``; a LuGre plant its own Radau IIA integrator), so that the choice of
    engine changes no number. A plugin estimator runs on the Python engine
    (:func:`engine_for`; the commands say so)."""
    controller = controller if controller is not None else scenario.controller()
    return simulate(scenario, duration, controller, reference, method='general',
                    engine=engine_for(controller, engine)[0])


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


def simulate(scenario: Scenario, duration: float | None = None,
             controller: Controller | None = None,
             reference: Reference | None = None,
             method: str | None = None, engine: str = 'python') -> dict[str, np.ndarray]:
    """Run the scenario's closed (or open) loop offline; one row per sample.

    A LuGre plant (``friction_dynamics: lugre``) adds the column ``z``, the bristle
    deflection (m) at each sample.

    The scenario's ``timing_mode`` is irrelevant here: this is the lockstep sequence. With
    ``controller=None`` the scenario's own controller is used; ``law: none`` is open loop
    (``tau2 = 0``). ``method`` selects the plant's slip integration (see
    :class:`~friction_control.physics.plant.StickSlipPlant`; default ``'auto'``).
    ``engine='compiled'`` runs the loop compiled, on the Dormand-Prince path (``method`` must
    be ``'general'`` or left out; a LuGre plant on its Radau IIA integrator, ``z`` included):
    equal to ``engine='python', method='general'`` bit for bit;
    it raises ValueError for a part it has no record of
    (:func:`friction_control.sim.compiled.records`).

    :raises PlantDivergedError: the stage's state overflowed under a finite command.
    :raises CommandDivergedError: the controller's command is beyond ``max_command_n``
        (what the plant node drops as implausible), inf or NaN.
    """
    if engine not in ENGINES:
        raise ValueError(f'engine must be one of {ENGINES}, got {engine!r}')
    if engine == 'compiled':
        if method not in (None, 'general'):
            raise ValueError("the compiled engine runs the plant's Dormand-Prince path: "
                             f"method='general' (or none), not {method!r}")
        from friction_control.sim.compiled import simulate_compiled
        return simulate_compiled(scenario, duration, controller, reference)
    clock = scenario.clock(duration)
    plant = SampledPlant.from_scenario(scenario, method=method or 'auto')
    if plant.has_memory:
        plant.bristle_deflections = []
    ref = reference if reference is not None else scenario.reference()
    ctrl = controller if controller is not None else scenario.controller()
    rows = np.empty((clock.samples, len(COLUMNS)))
    plausible = scenario.values['plant']['max_command_n']
    status, k, tau2, t, x_meas, v = run_samples(clock.last_index, clock.period_ns, plant, ref,
                                                ctrl, plausible, rows)
    if status != OK:  # on the objects the plant raises itself
        raise CommandDivergedError(command_diverged_message(k, tau2, t, x_meas, v, plausible))
    out = columns(rows)
    if plant.bristle_deflections is not None:  # LuGre: its state beyond x and v
        out['z'] = np.array(plant.bristle_deflections)
    return out


def write_trajectory_csv(columns: dict[str, np.ndarray], path: str) -> None:
    """One row per sample, header line first."""
    names = list(columns)
    data = np.column_stack([columns[c] for c in names])
    np.savetxt(path, data, delimiter=',', header=','.join(names), comments='', fmt='%.17g')
