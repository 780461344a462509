"""The compiled engine: the sample's one sequence compiled with numba, on records of the objects.

:func:`~friction_control.sim.sample.run_samples` runs here compiled, its stages on records:
the plant in its standard form (:class:`~friction_control.physics.stickslip.StandardPlant`)
with its state, its last interval and the encoder's draws read ahead from the encoder's own
generator (:class:`PlantRecord`; a stage with LuGre friction, its model and bristle state:
:class:`LuGreRecord`), the reference's plan, the controller's law and estimator with
their memories (:class:`ControllerRecord`, :class:`EstimatorRecord`). :func:`records` derives
them from the very objects the Python engine runs (their parameters, memories, matrices per
interval), and the stages call the functions those objects call, compiled; numba keeps IEEE
arithmetic in the order written (no fast-math), so every column equals the Python engine's on
the same plant path bit for bit. The plant takes the Dormand-Prince path (the closed form's
matrix products stay Python): equal to ``simulate(method='general')``, and to the default path
to the closed form's agreement with it (about 1e-11 m on the paper's scenario). A LuGre stage
takes its own Radau IIA integrator, the functions of :mod:`~friction_control.physics.lugre`,
and its record is a type of its own: the loop compiles for it apart, only when one runs.

The records hold data only: where a step calls a function of another part's handle
(:data:`~friction_control.sim.sample.HANDLES` and the like: the plant's model, the estimator,
a friction model, a force), this module overloads that function for the record, so the shared
steps compile unchanged and the loop takes no function as an argument.

It runs every force, load, encoder, reference, law and estimator of the package; a part of a
kind of its own (a user's force class, a controller subclass with its own ``update``) has no
record, and :func:`records` says which. numba is imported on first use, never by the nodes.
The loop compiles once for every configuration and is kept on disk, stamped with a hash of
every source file it compiles in (:func:`sources_stamp`; numba's own stamp covers the one file
of the function it caches), so a later process loads it and an edit anywhere recompiles.
"""
from __future__ import annotations

import functools
import hashlib
import math
import threading
from pathlib import Path
from typing import Any, Callable, NamedTuple, get_type_hints

import numpy as np

from friction_control.control import estimators as est
from friction_control.control import laws
from friction_control.control.estimators import (DisturbanceObserver, ExtendedStateObserver,
                                                 KalmanEstimator, ModelResidualEstimator,
                                                 PredictiveEstimator)
from friction_control.control.laws import (ForceBalanceController, ForceBalanceEstimator,
                                           HoldIntervalIdealController, IdealController,
                                           PDController)
from friction_control.physics import encoder as encoder_kernels
from friction_control.physics import forces, friction, lugre, reference, stickslip as ss
from friction_control.physics.encoder import EncoderParameters
from friction_control.physics.forces import Forcing
from friction_control.physics.friction import FrictionLaw, FrictionModel
from friction_control.physics.lugre import LuGreModel, LuGreStage
from friction_control.physics.plant import PlantDivergedError, standard_parameters
from friction_control.physics.reference import ReferencePlan
from friction_control.physics.stickslip import SlipModel, SlipState, StandardPlant
from friction_control.sim import sample
from friction_control.sim.metrics import COLUMNS
from friction_control.sim.sample import (COMMAND_DIVERGED, OK, CommandDivergedError, Reading,
                                         columns, command_diverged_message)
from friction_control.sim.sampled_plant import SampledPlant
from friction_control.sim.scenario import Scenario

NO_LAW, FORCE_BALANCE, PD, IDEAL, HOLD_IDEAL = range(5)
"""Laws of a :class:`ControllerRecord`."""
BALANCE, ESO, DOB, PREDICTIVE, MODEL_RESIDUAL, KALMAN = range(6)
"""Estimators of an :class:`EstimatorRecord`."""
ESTIMATOR_KINDS = {ForceBalanceEstimator: BALANCE, ExtendedStateObserver: ESO,
                   DisturbanceObserver: DOB, PredictiveEstimator: PREDICTIVE,
                   ModelResidualEstimator: MODEL_RESIDUAL, KalmanEstimator: KALMAN}
"""The estimator classes with a record (exactly these: a subclass may step otherwise)."""
LAW_KINDS = {ForceBalanceController: FORCE_BALANCE, PDController: PD, IdealController: IDEAL,
             HoldIntervalIdealController: HOLD_IDEAL}
"""The controller classes with a record."""
TAU1_SINE, TAU1_FORCING = range(2)
"""How a :class:`LuGreRecord`'s model evaluates ``tau1``: as the stage's own
:func:`~friction_control.physics.lugre.sine_tau1` (a sine or no force) or packed
(:func:`~friction_control.physics.forces.forcing_at`, what the force object computes)."""
LOAD_LINEAR, LOAD_TABLE = range(2)
"""How a :class:`LuGreRecord`'s model evaluates its load: as the stage's own
:func:`~friction_control.physics.lugre.linear_load` (constant or eq. 4) or a table (through
:func:`~friction_control.physics.lugre.object_load`, on the load's own function)."""


# -- the records -----------------------------------------------------------------------------
class IntervalMatrices(NamedTuple):
    """An estimator's matrices for the one sample interval of a run (``key`` in ns), flat."""

    key: int
    first: Any
    second: Any
    third: Any


class EstimatorRecord(NamedTuple):
    """An estimator as the compiled loop takes it: its kind, and the parameters and memory of
    every kind (the others' stand unused: one type, one compilation, for all)."""

    kind: int
    balance: laws.BalanceParameters
    balance_memory: Any
    eso_order: int
    eso_memory: Any
    eso_matrices: IntervalMatrices
    dob: est.DobParameters
    dob_memory: est.DobMemory
    predictive: est.PredictiveParameters
    predictive_memory: est.TrackedMemory
    residual: est.ResidualParameters
    residual_memory: est.TrackedMemory
    kalman_variance: float
    kalman_has_friction: bool
    kalman_memory: Any
    kalman_matrices: IntervalMatrices
    friction: FrictionLaw
    """The friction model of ``model_residual`` and of the Kalman filter's jumps."""


class ControllerRecord(NamedTuple):
    """A controller as the compiled loop takes it (the fields of the other laws unused)."""

    law: int
    tracking: laws.TrackingLaw
    memory: Any
    max_sample_gap: float
    hold_prediction: bool
    position_only: bool
    estimator: EstimatorRecord
    friction: FrictionLaw
    forcing: Forcing
    sample_period: float


class PlantRecord(NamedTuple):
    """The sampled plant as the compiled loop takes it: the standard form (a
    :class:`~friction_control.physics.stickslip.SlipModel` without functions: the overloads of
    the model's functions are the standard form's), the state
    (:class:`~friction_control.physics.stickslip.SlipState` as floats), the last interval (an
    :class:`~friction_control.physics.plant.IntervalReport`), the time (ns), room for an
    interval's stops, the actuator's limit, the encoder and its draws, and what the diverged
    interval reached (``x, v, t_end, x0, v0, t_start, u``)."""

    model: SlipModel
    breakpoints: Any
    state: Any
    report: Any
    t_ns: Any
    stops: Any
    force_limit: float
    encoder: EncoderParameters
    normals: Any
    draw: Any
    diverged: Any


class LuGreForce(NamedTuple):
    """A LuGre model's ``force`` in its record: the numbers of
    :func:`~friction_control.physics.lugre.sine_tau1` (``TAU1_SINE``) and the force packed,
    which also gives ``tau1`` at an interval's end as the force object does."""

    sine: tuple[float, float, float, float, float]
    forcing: Forcing


class LuGreLoad(NamedTuple):
    """A LuGre model's ``load_p`` in its record: the numbers of
    :func:`~friction_control.physics.lugre.linear_load` (``LOAD_LINEAR``) and the load as a
    friction law (``LOAD_TABLE``)."""

    linear: tuple[int, float, float]
    law: FrictionLaw


class LuGreRecord(NamedTuple):
    """The sampled plant with LuGre friction as the compiled loop takes it: the stage's
    :class:`~friction_control.physics.lugre.LuGreModel` with the kinds of its force and load
    for functions (``TAU1_*``, ``LOAD_*``) and their numbers (:class:`LuGreForce`,
    :class:`LuGreLoad`), the state ``(t, x, v, z, direction, h, reversals, steps)`` as
    floats, and the rest as :class:`PlantRecord`'s, with the bristle deflection at each
    sample read (``deflections``, ``reads`` of them so far); ``diverged`` is ``x, v, t_end,
    t_start, u``."""

    model: LuGreModel
    breakpoints: Any
    state: Any
    report: Any
    t_ns: Any
    stops: Any
    force_limit: float
    encoder: EncoderParameters
    normals: Any
    draw: Any
    diverged: Any
    deflections: Any
    reads: Any


# -- the stages on the records -----------------------------------------------------------------
def read_record(p: PlantRecord) -> Reading:
    """:meth:`~friction_control.sim.sampled_plant.SampledPlant.read` on the record."""
    rep, s = p.report, p.state
    r, draw = sample.reading(rep[0], rep[1], rep[2], rep[3], rep[4], rep[5], rep[6], rep[7],
                             p.encoder, p.normals, p.draw[0], p.t_ns[0] / 1e9, s[1], s[2])
    p.draw[0] = draw
    return r


def advance_record(p: PlantRecord, t_ns: int, tau2: float) -> bool:
    """:meth:`~friction_control.sim.sampled_plant.SampledPlant.advance_to` on the record; False
    (the state kept) when the interval diverged."""
    if t_ns <= p.t_ns[0]:
        return True
    s = p.state
    before = SlipState(s[0], s[1], s[2], s[3] != 0.0, s[4], s[5], s[6], int(s[7]), int(s[8]))
    t_end = t_ns / 1e9
    u = ss.saturate(tau2, p.force_limit)
    n = ss.interval_stops(p.breakpoints, before.t, t_end, p.stops)
    ok, after, means = ss.close_interval(p.model, None, before, p.stops, n, u)
    if not ok:
        d = p.diverged
        d[0], d[1], d[2], d[3], d[4], d[5], d[6] = (after.x, after.v, t_end, before.x,
                                                    before.v, before.t, u)
        return False
    s[0], s[1], s[2], s[3] = after.t, after.x, after.v, 1.0 if after.stuck else 0.0
    s[4], s[5], s[6] = after.direction, after.h_step, after.hold_until
    s[7], s[8] = after.grazes, after.zero_crossings
    rep = p.report
    rep[0], rep[1], rep[2] = before.t, t_end, u
    rep[3], rep[4], rep[5], rep[6], rep[7] = means
    p.t_ns[0] = t_ns
    return True


def read_lugre_record(p: LuGreRecord) -> Reading:
    """:meth:`~friction_control.sim.sampled_plant.SampledPlant.read` on a LuGre record, the
    bristle deflection noted as ``simulate`` notes it."""
    rep, s = p.report, p.state
    r, draw = sample.reading(rep[0], rep[1], rep[2], rep[3], rep[4], rep[5], rep[6], rep[7],
                             p.encoder, p.normals, p.draw[0], p.t_ns[0] / 1e9, s[1], s[2])
    p.draw[0] = draw
    p.deflections[p.reads[0]] = s[3]
    p.reads[0] += 1
    return r


def advance_lugre_record(p: LuGreRecord, t_ns: int, tau2: float) -> bool:
    """:meth:`~friction_control.sim.sampled_plant.SampledPlant.advance_to` on a LuGre record
    (:meth:`~friction_control.physics.lugre.LuGreStage.advance`'s functions); False (the
    state kept) when the interval diverged."""
    if t_ns <= p.t_ns[0]:
        return True
    s = p.state
    t_start = s[0]
    t_end = t_ns / 1e9
    u = ss.saturate(tau2, p.force_limit)
    n = ss.interval_stops(p.breakpoints, t_start, t_end, p.stops)
    (ok, t, x, v, z, direction, h, reversals, steps, f_int, q_int) = lugre.lugre_interval(
        p.model, t_start, s[1], s[2], s[3], s[4], s[5], int(s[6]), int(s[7]), p.stops, n, u)
    if not ok:
        d = p.diverged
        d[0], d[1], d[2], d[3], d[4] = x, v, t_end, t_start, u
        return False
    means = lugre.lugre_means(p.model, t_start, t_end, x, v, z, direction, f_int, q_int,
                              forces.forcing_at(p.model.force.forcing, t_end))
    s[0], s[1], s[2], s[3], s[4], s[5], s[6], s[7] = t, x, v, z, direction, h, reversals, steps
    rep = p.report
    rep[0], rep[1], rep[2] = t_start, t_end, u
    rep[3], rep[4], rep[5], rep[6], rep[7] = means[0], means[1], means[2], means[3], 0.0
    p.t_ns[0] = t_ns
    return True


def lugre_tau1(model: LuGreModel, t: float) -> float:
    """:func:`~friction_control.physics.lugre.tau1_of` on a LuGre record's model."""
    if model.tau1 == TAU1_SINE:
        return lugre.sine_tau1(t, model.force.sine)
    return forces.forcing_at(model.force.forcing, t)


def lugre_load(model: LuGreModel, x: float) -> tuple[float, float]:
    """:func:`~friction_control.physics.lugre.load_of` on a LuGre record's model."""
    if model.load == LOAD_LINEAR:
        return lugre.linear_load(x, model.load_p.linear)
    return lugre.object_load(x, model.load_p.law)


def interval_matrices(m: IntervalMatrices, dt: float) -> tuple[Any, Any, Any]:
    """The ``matrices`` of the ESO's and the Kalman filter's steps: the run's one interval."""
    if int(round(dt * 1e9)) != m.key:
        raise ValueError('the compiled loop holds the matrices of the sample period only')
    return m.first, m.second, m.third


def estimate_record(c: ControllerRecord, t: float, x: float, v: float, applied: float,
                    force: float) -> tuple[float, float, float, bool]:
    """:func:`~friction_control.control.laws.estimate_with` on the record: the estimator's own
    step."""
    e = c.estimator
    kind = e.kind
    if kind == BALANCE:
        psi_hat, velocity = laws.balance_update(e.balance, e.balance_memory, t, x, v, force)
    elif kind == ESO:
        psi_hat, velocity = est.eso_update(e.eso_order, e.eso_memory, e.eso_matrices, t, x, v,
                                           force)
    elif kind == DOB:
        psi_hat, velocity = est.dob_update(e.dob, e.dob_memory, t, x, v, force)
    elif kind == PREDICTIVE:
        psi_hat, velocity = est.predictive_update(e.predictive, e.predictive_memory, t, x, v,
                                                  force)
    elif kind == MODEL_RESIDUAL:
        psi_hat, velocity = est.residual_update(e.residual, e.residual_memory, e.friction, t,
                                                x, v, force)
    else:
        psi_hat, velocity, position = est.kalman_update(e.kalman_variance, e.kalman_memory,
                                                        e.kalman_matrices, t, x, v, force)
        return psi_hat, velocity, position, True
    return psi_hat, velocity, math.nan, False


def predict_record(c: ControllerRecord, interval: float, acceleration: float,
                   reversal: bool, psi_hat: float) -> float:
    """:func:`~friction_control.control.laws.predict_with` on the record: the Kalman filter's
    :meth:`~friction_control.control.estimators.KalmanEstimator.predict_hold`, ``psi_hat`` for
    the others."""
    e = c.estimator
    if e.kind == KALMAN:
        return est.kalman_predict_hold(e.kalman_has_friction, e.kalman_memory, e.friction,
                                       interval, acceleration, reversal)
    return psi_hat


def reset_record(e: EstimatorRecord) -> None:
    """The estimator's ``reset``."""
    kind = e.kind
    if kind == BALANCE:
        laws.balance_reset(e.balance_memory)
    elif kind == ESO:
        for i in range(e.eso_memory.shape[0]):
            e.eso_memory[i] = math.nan
    elif kind == DOB:
        est.dob_reset(e.dob_memory)
    elif kind == PREDICTIVE:
        est.predictive_reset(e.predictive_memory)
    elif kind == MODEL_RESIDUAL:
        est.residual_reset(e.residual_memory)
    else:
        est.kalman_reset(e.kalman_memory)


def control_record(c: ControllerRecord, r: Reading, y: float, yd: float,
                   ydd: float) -> tuple[float, float]:
    """:func:`~friction_control.sim.simulation.control_sample` on the record: the stamp gate,
    then the law's step."""
    if c.law == NO_LAW:
        return 0.0, math.nan
    accepted, forget = laws.accept_sample(c.memory, r.t, c.max_sample_gap)
    if forget:
        laws.forget_previous(c.memory)
        if c.law == FORCE_BALANCE:
            reset_record(c.estimator)
    if c.law == FORCE_BALANCE:
        out = laws.force_balance_command(c.tracking, c.hold_prediction, c.memory, c, r.t,
                                         r.x_meas, r.v_meas, r.applied_measured, y, yd, ydd)
    elif c.law == PD:
        out = laws.pd_command(c.tracking, c.position_only, c.memory, r.t, r.x_meas, r.v_meas,
                              y, yd, ydd)
    elif c.law == IDEAL:
        out = laws.ideal_command(c.tracking, c.memory, c.friction, r.x, r.v, r.tau1, y, yd,
                                 ydd)
    else:
        out = laws.hold_ideal_command(c.tracking, c.memory, c.friction, c.forcing,
                                      c.sample_period, r.t, r.x, r.v, r.tau1, y, yd, ydd)
    return out[0], out[1]


# -- compiling --------------------------------------------------------------------------------
KERNELS = (*forces.KERNELS, *friction.KERNELS, *encoder_kernels.KERNELS, *reference.KERNELS,
           *ss.KERNELS, *lugre.KERNELS, *laws.KERNELS, *est.KERNELS, *sample.KERNELS,
           interval_matrices)
"""Every function the loop compiles as it is."""
RECORD_STAGES = (read_record, advance_record, read_lugre_record, advance_lugre_record,
                 estimate_record, predict_record, reset_record, control_record)
"""The stages on the records, compiled into their callers (inlined): a record passed as an
argument would be copied, all of it, at every call."""


def _standard(name: str) -> Callable:
    """The overload of the model's function ``name`` for the standard form."""
    standard = getattr(ss, f'standard_{name}')
    if name == 'rhs':
        return lambda model, t, x, v, s, u: standard(t, x, v, s, u, model.p)
    if name == 'sliding_force':
        return lambda model, x, v, s: standard(x, v, s, model.p)
    if name == 'tau1_integral':
        return lambda model, t0, t1, panel: standard(t0, t1, panel, model.p)
    return lambda model, y: standard(y, model.p)


OVERLOADS: dict[Callable, Callable] = {
    ss.tau1_of: _standard('tau1'), ss.static_limit_of: _standard('static_limit'),
    ss.sliding_force_of: _standard('sliding_force'), ss.rhs_of: _standard('rhs'),
    ss.tau1_integral_of: _standard('tau1_integral'),
    ss.slip_with: lambda solver, model, t, x, v, direction, h_step, t_stop, u, hold_until,
    grazes, zero_crossings, friction_int, tau1_int: ss.slip_until(
        model, t, x, v, direction, h_step, t_stop, u, hold_until, grazes, zero_crossings,
        friction_int, tau1_int),
    lugre.tau1_of: lugre_tau1, lugre.load_of: lugre_load,
    lugre.load_value: lambda load, x: friction.law_load(load, x),
    laws.estimate_with: estimate_record, laws.predict_with: predict_record,
    laws.sliding_with: friction.law_sliding_force,
    laws.static_limit_with: friction.law_static_limit, laws.tau1_with: forces.forcing_at,
    est.flat_matrices: interval_matrices, sample.evaluate_reference: reference.reference_at,
    sample.control_sample: control_record}
"""What each function of a handle is on the records: every one of the ``HANDLES`` of
:mod:`~friction_control.physics.stickslip`, :mod:`~friction_control.physics.lugre`,
:mod:`~friction_control.control.laws`, :mod:`~friction_control.control.estimators` and
:mod:`~friction_control.sim.sample` but the plant's stages (:data:`PLANT_STAGES`)."""
PLANT_STAGES: dict[Callable, tuple[Callable, Callable]] = {
    sample.read_plant: (read_record, read_lugre_record),
    sample.advance_plant: (advance_record, advance_lugre_record)}
"""The plant's stages on a :class:`PlantRecord` and on a :class:`LuGreRecord`: each record
type compiles the loop with its own (and only its own), so a LuGre plant costs the other
runs no compile time."""


def _plant_stage(stick_slip: Callable, with_memory: Callable) -> Callable:
    """The typing of a plant stage's overload: the stage of the record's type."""
    def typed(plant: Any, *args: Any) -> Callable:
        return with_memory if getattr(plant, 'instance_class', None) is LuGreRecord else (
            stick_slip)
    return typed


SOURCE_LAYERS = ('physics', 'control', 'sim')
"""The layers whose source the loop compiles in (with ``interface.py``)."""


def sources_stamp(root: Path | None = None) -> str:
    """A hash of every source file the loop compiles in: ``interface.py`` and every module of
    :data:`SOURCE_LAYERS` under ``root`` (the package's directory)."""
    root = Path(__file__).resolve().parents[1] if root is None else root
    digest = hashlib.sha256()
    for path in [root / 'interface.py'] + sorted(
            p for layer in SOURCE_LAYERS for p in (root / layer).glob('*.py')):
        digest.update(path.relative_to(root).as_posix().encode())
        digest.update(path.read_bytes())
    return digest.hexdigest()


_lock = threading.Lock()
_compiled: dict[str, Any] = {}


def _cache_locators(stamp: str) -> list[type]:
    """numba's own cache locators (a user-given directory, the source tree's __pycache__,
    the user's cache directory), for this package's functions stamped with ``stamp``."""
    from numba.core import caching

    def stamped(base: type) -> type:
        class Stamped(base):  # type: ignore[misc, valid-type]
            __doc__ = f'{base.__name__}, stamped with every source the loop compiles in.'

            def get_source_stamp(self) -> str:
                return stamp

            @classmethod
            def from_function(cls, py_func: Any, py_file: str) -> Any:
                if not py_func.__module__.startswith(__package__.split('.')[0] + '.'):
                    return None
                return super().from_function(py_func, py_file)
        Stamped.__name__ = Stamped.__qualname__ = f'Sources{base.__name__}'
        return Stamped
    return [stamped(c) for c in (caching.UserProvidedCacheLocator,
                                 caching.InTreeCacheLocator, caching.UserWideCacheLocator)]


def _compile() -> dict[str, Any]:
    """The compiled loop and stages (made once per process; the loop is loaded from the disk
    cache, or compiles at its first call and is saved there)."""
    with _lock:
        if not _compiled:
            import numba
            from numba.core import caching
            from numba.extending import overload, register_jitable

            # No reference counting (_nrt=False): the steps allocate nothing, and every array
            # they touch is held by the records for the whole run; counted, each array read out
            # of a record costs an atomic increment and decrement, most of a step's time.
            for fn in KERNELS:
                register_jitable(_nrt=False)(fn)
            for fn in RECORD_STAGES:
                register_jitable(_nrt=False, inline='always')(fn)
            for fn, implementation in OVERLOADS.items():
                inline = 'always' if implementation in RECORD_STAGES else 'never'
                overload(fn, jit_options={'_nrt': False}, strict=False, inline=inline)(
                    lambda *args, implementation=implementation: implementation)
            for fn, (stick_slip, with_memory) in PLANT_STAGES.items():
                overload(fn, jit_options={'_nrt': False}, strict=False, inline='always')(
                    _plant_stage(stick_slip, with_memory))
            locators = _cache_locators(sources_stamp())
            caching.CacheImpl._locator_classes[:0] = locators
            _compiled['run_samples'] = numba.njit(sample.run_samples, cache=True, _nrt=False)
            for name, fn in (('advance', advance_record),
                             ('advance_lugre', advance_lugre_record)):
                _compiled[name] = numba.njit(fn, _nrt=False)
        return _compiled


# -- records of the objects -------------------------------------------------------------------
@functools.lru_cache(maxsize=None)
def _hints(cls: type) -> dict[str, str]:
    """The declared types of a named tuple's fields, as text."""
    return {name: str(hint) for name, hint in get_type_hints(cls).items()}


def _arrays(record: Any) -> Any:
    """``record`` (a named tuple) with its sequences as numpy arrays (of ints where the field
    is declared so) and its numbers as floats, recursively: what numba types alike for every
    run."""
    hints = _hints(type(record))
    values = []
    for name, value in zip(record._fields, record):
        hint = hints.get(name, '')
        if isinstance(value, tuple) and hasattr(value, '_fields'):
            values.append(_arrays(value))
        elif isinstance(value, (list, tuple, np.ndarray)):
            dtype = np.int64 if 'Sequence[int]' in hint else np.float64
            values.append(np.asarray(value, dtype=dtype))
        elif isinstance(value, bool) or not isinstance(value, (int, float)):
            values.append(value)
        elif hint == "<class 'int'>":
            values.append(int(value))
        else:
            values.append(float(value))
    return type(record)(*values)


def _remember(memory: Any, arrays: Any) -> None:
    """Back into the object's memory what the compiled run left in its arrays."""
    if isinstance(memory, tuple) and hasattr(memory, '_fields'):
        for m, a in zip(memory, arrays):
            m[:] = a.tolist()
    else:
        memory[:] = arrays.tolist()


_NO_FRICTION = FrictionModel().law()
_NO_MATRICES = IntervalMatrices(0, np.zeros(0), np.zeros(0), np.zeros(0))


def _matrices(estimator: Any, interval: float) -> IntervalMatrices:
    """The estimator's matrices for the run's interval, as its own cache holds them."""
    first, second, third = estimator.per_interval.flat(interval)
    return IntervalMatrices(int(round(interval * 1e9)), np.array(first), np.array(second),
                            np.array(third))


class _Unrunnable(ValueError):
    """A part the compiled loop has no record of."""


def estimator_record(estimator: Any, interval: float) -> tuple[EstimatorRecord, Any]:
    """The record of ``estimator`` and the memory it copies (for :func:`_remember`)."""
    kind = ESTIMATOR_KINDS.get(type(estimator))
    if kind is None:
        raise _Unrunnable(f'its estimator (a {type(estimator).__name__})')
    blank = ForceBalanceEstimator(1.0, 0.0)
    tracked = PredictiveEstimator(1.0, 0.0)
    residual = ModelResidualEstimator(1.0, 0.0, FrictionModel())
    fields: dict[str, Any] = dict(
        kind=kind, balance=blank.parameters, balance_memory=blank.memory, eso_order=1,
        eso_memory=[math.nan] * 4, eso_matrices=_NO_MATRICES,
        dob=est.DobParameters(blank.parameters, 0.0), dob_memory=est.DobMemory(
            blank.memory, [math.nan]), predictive=tracked.parameters,
        predictive_memory=tracked.memory, residual=residual.parameters,
        residual_memory=residual.memory, kalman_variance=1.0, kalman_has_friction=False,
        kalman_memory=[0.0] * est.KALMAN_MEMORY, kalman_matrices=_NO_MATRICES,
        friction=_NO_FRICTION)
    memory = estimator.memory
    if kind == BALANCE:
        fields.update(balance=estimator.parameters, balance_memory=memory)
    elif kind == ESO:
        fields.update(eso_order=estimator.disturbance_order, eso_memory=memory,
                      eso_matrices=_matrices(estimator, interval))
    elif kind == DOB:
        fields.update(dob=estimator.parameters, dob_memory=memory)
    elif kind == PREDICTIVE:
        fields.update(predictive=estimator.parameters, predictive_memory=memory)
    elif kind == MODEL_RESIDUAL:
        fields.update(residual=estimator.parameters, residual_memory=memory,
                      friction=_law(estimator.model, "its estimator's friction model"))
    else:
        fields.update(kalman_variance=estimator.measurement_variance,
                      kalman_has_friction=estimator.friction is not None, kalman_memory=memory,
                      kalman_matrices=_matrices(estimator, interval),
                      friction=(_law(estimator.friction, "its Kalman filter's friction model")
                                if estimator.friction is not None else _NO_FRICTION))
    record = _arrays(EstimatorRecord(**fields))
    return record, (memory, getattr(record, _MEMORY_OF[kind]))


_MEMORY_OF = {BALANCE: 'balance_memory', ESO: 'eso_memory', DOB: 'dob_memory',
              PREDICTIVE: 'predictive_memory', MODEL_RESIDUAL: 'residual_memory',
              KALMAN: 'kalman_memory'}


def _law(model: FrictionModel, what: str) -> FrictionLaw:
    law = model.law()
    if law is None:
        raise _Unrunnable(f'{what} (a load {type(model.load).__name__} of its own)')
    return law


def controller_record(controller: Any, interval: float,
                      clock_period: float) -> tuple[ControllerRecord, list[tuple[Any, Any]]]:
    """The record of ``controller`` (None: open loop) and the memories it copies."""
    blank = PDController(1.0, 0.0, laws.TrackingGains())
    no_force = forces.ZeroForce().forcing()
    fields: dict[str, Any] = dict(law=NO_LAW, tracking=blank.law, memory=blank.memory,
                                  max_sample_gap=math.inf, hold_prediction=False,
                                  position_only=False, friction=_NO_FRICTION, forcing=no_force,
                                  sample_period=clock_period)
    copies: list[tuple[Any, Any]] = []
    estimator, estimator_copy = estimator_record(ForceBalanceEstimator(1.0, 0.0), interval)
    if controller is not None:
        kind = LAW_KINDS.get(type(controller))
        if kind is None:
            raise _Unrunnable(f'its controller (a {type(controller).__name__})')
        fields.update(law=kind, tracking=controller.law, memory=controller.memory,
                      max_sample_gap=controller.max_sample_gap)
        if kind == FORCE_BALANCE:
            estimator, estimator_copy = estimator_record(controller.estimator, interval)
            fields.update(hold_prediction=controller.hold_prediction)
            copies.append(estimator_copy)
        elif kind == PD:
            fields.update(position_only=controller.variant == 'position_only')
        else:
            fields.update(friction=_law(controller.friction, "its oracle's friction model"))
            if kind == HOLD_IDEAL:
                forcing = controller.external_force.forcing()
                if forcing is None:
                    raise _Unrunnable("its oracle's external force (a "
                                      f'{type(controller.external_force).__name__})')
                fields.update(forcing=forcing, sample_period=controller.sample_period)
    record = _arrays(ControllerRecord(**fields, estimator=estimator))
    if controller is not None:
        copies.append((controller.memory, record.memory))
    return record, copies


def lugre_record(sampled: Any, n: int) -> LuGreRecord:
    """The record of a sampled plant with LuGre friction (a
    :class:`~friction_control.sim.sampled_plant.SampledPlant` of a
    :class:`~friction_control.physics.lugre.LuGreStage`), with ``n + 1`` readings' draws of
    the encoder's generator and room for as many deflections."""
    stage: LuGreStage = sampled.plant
    encoder, model = sampled.encoder, stage.model
    forcing = stage.external_force.forcing()
    if forcing is None:
        raise _Unrunnable(f'its external force (a {type(stage.external_force).__name__})')
    sine = model.force if model.tau1 is lugre.sine_tau1 else (0.0, 0.0, 0.0, 0.0, 0.0)
    load = stage.friction.load
    if model.load is lugre.linear_load:
        load_kind, linear, law = LOAD_LINEAR, model.load_p, _NO_FRICTION
    else:
        law = FrictionModel(load=load).law()
        if law is None:
            raise _Unrunnable(f'its normal load (a {type(load).__name__})')
        load_kind, linear = LOAD_TABLE, (0, 0.0, 1.0)
    record_model = LuGreModel(
        TAU1_SINE if model.tau1 is lugre.sine_tau1 else TAU1_FORCING,
        LuGreForce(tuple(float(q) for q in sine), _arrays(forcing)), load_kind,
        LuGreLoad((int(linear[0]), float(linear[1]), float(linear[2])), _arrays(law)),
        tuple(float(q) for q in model.p), float(model.rtol), float(model.atol))
    breakpoints = np.array(sorted(set(stage.external_force.breakpoints(-math.inf, math.inf))),
                           dtype=np.float64)
    state = (stage.t, stage.x, stage.v, stage.z, stage.direction, stage.h, stage.reversals,
             stage.steps)
    return LuGreRecord(
        record_model, breakpoints, np.array(state, dtype=np.float64),
        np.array(sampled.last_report, dtype=np.float64),
        np.array([sampled.t_ns], dtype=np.int64), np.zeros(len(breakpoints) + 1),
        float(stage.force_limit), _arrays(encoder.parameters()),
        encoder.standard_normals(encoder.draws_per_sample * (n + 1)),
        np.zeros(1, dtype=np.int64), np.zeros(5), np.zeros(n + 1), np.zeros(1, dtype=np.int64))


def plant_record(scenario: Scenario, n: int) -> PlantRecord | LuGreRecord:
    """The scenario's sampled plant, on the Dormand-Prince path (LuGre: its own integrator),
    with ``n + 1`` readings' draws of the encoder's generator."""
    sampled = SampledPlant.from_scenario(scenario, method='general')
    if sampled.has_memory:
        return lugre_record(sampled, n)
    plant, encoder = sampled.plant, sampled.encoder
    p = standard_parameters(plant.params, plant.external_force)
    if p is None:
        law = plant.params.friction.law()
        raise _Unrunnable(f'its external force (a {type(plant.external_force).__name__})'
                          if law is not None else
                          f'its normal load (a {type(plant.params.friction.load).__name__})')
    p = _arrays(p)
    model = SlipModel(None, None, None, None, None, p, float(plant.params.stiffness),
                      float(plant.external_force.bandwidth), float(plant.rtol),
                      float(plant.atol))
    s = plant.slip_state()
    breakpoints = np.array(sorted(set(plant.external_force.breakpoints(-math.inf, math.inf))),
                           dtype=np.float64)
    return PlantRecord(
        model, breakpoints, np.array(s, dtype=np.float64),
        np.array(sampled.last_report, dtype=np.float64),
        np.array([sampled.t_ns], dtype=np.int64), np.zeros(len(breakpoints) + 1),
        float(plant.params.force_limit), _arrays(encoder.parameters()),
        encoder.standard_normals(encoder.draws_per_sample * (n + 1)),
        np.zeros(1, dtype=np.int64), np.zeros(7))


def records(scenario: Scenario, duration: float | None = None, controller: Any = None,
            reference: Any = None) -> tuple[PlantRecord | LuGreRecord, ReferencePlan,
                                            ControllerRecord, list[tuple[Any, Any]]]:
    """The compiled loop's records of ``scenario`` (its own controller and reference unless
    given), and the objects' memories they copy.

    :raises ValueError: naming a part that has no record (the Python engine runs it).
    """
    clock = scenario.clock(duration)
    try:
        plant = plant_record(scenario, clock.last_index)
        ref = reference if reference is not None else scenario.reference()
        plan = ref.plan()
        if plan is None:
            raise _Unrunnable(f'its reference (a {type(ref).__name__})')
        ctrl = controller if controller is not None else scenario.controller()
        interval = clock.time_s(1) - clock.time_s(0)
        record, copies = controller_record(ctrl, interval, clock.period_s)
    except _Unrunnable as exc:
        raise ValueError(f'{scenario.source}: the compiled engine has no record of {exc}: '
                         f'run it on the Python engine') from None
    if getattr(ctrl, 'needs_velocity', False) and not plant.encoder.measure_velocity:
        raise ValueError(f'{scenario.source}: the controller differences measured velocities '
                         f'(variant full_state) and the stage has no velocity sensor')
    return plant, _arrays(plan), record, copies


def simulate_compiled(scenario: Scenario, duration: float | None = None,
                      controller: Any = None, reference: Any = None) -> dict[str, np.ndarray]:
    """:func:`~friction_control.sim.simulation.simulate` of ``scenario``, compiled.

    :raises ValueError: for a part the compiled loop has no record of (:func:`records`).
    :raises PlantDivergedError, CommandDivergedError: as ``simulate``.
    """
    plant, plan, record, copies = records(scenario, duration, controller, reference)
    fns = _compile()
    clock = scenario.clock(duration)
    plausible = float(scenario.values['plant']['max_command_n'])
    rows = np.empty((clock.samples, len(COLUMNS)))
    status, k, tau2, t, x_meas, v = fns['run_samples'](clock.last_index, clock.period_ns,
                                                       plant, plan, record, plausible, rows)
    for memory, arrays in copies:
        _remember(memory, arrays)
    if status == COMMAND_DIVERGED:
        raise CommandDivergedError(command_diverged_message(k, tau2, t, x_meas, v, plausible))
    if status != OK:
        raise PlantDivergedError(lugre.diverged_message(*plant.diverged)
                                 if isinstance(plant, LuGreRecord)
                                 else ss.diverged_message(*plant.diverged))
    out = columns(rows)
    if isinstance(plant, LuGreRecord):  # its state beyond x and v, as simulate adds it
        out['z'] = plant.deflections.copy()
    return out


__all__ = ['records', 'simulate_compiled', 'StandardPlant']
