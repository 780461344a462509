"""One sample of the loop, as one sequence of stage functions, written once.

:func:`run_samples` is the sampled loop: read the plant (encoder and ground truth,
:func:`reading`), the reference at the sample's time, the controller, the divergence check, the
row (:func:`store_row`), then the hold interval to the next sample. Its stages come in as a
handle and a function of it: :func:`friction_control.sim.simulation.simulate` passes the objects
the nodes run (:class:`~friction_control.sim.sampled_plant.SampledPlant`, the controllers, the
references) and functions calling their methods; the compiled engine
(:mod:`friction_control.sim.compiled`) passes their records and the same steps compiled. So
the order of a sample, the encoder's draws, the row's layout and the checks exist once, and
the two engines give the same numbers bit for bit on the same plant path.
"""
from __future__ import annotations

import math
from typing import Any, NamedTuple

import numpy as np

from friction_control.control.laws import Oracle
from friction_control.physics.encoder import EncoderParameters, Measurement, encode
from friction_control.physics.reference import ReferenceSample
from friction_control.sim.metrics import COLUMNS

OK, COMMAND_DIVERGED, PLANT_DIVERGED = 0, 1, 2
"""How :func:`run_samples` ended."""


class CommandDivergedError(ValueError):
    """The controller's command left the plausible range (beyond the scenario's
    ``max_command_n``, inf or NaN): the closed loop diverged. The plant node drops such a
    command as implausible, so a run through ROS would part from ``simulate`` there."""


class Reading(NamedTuple):
    """What a sample reads of the plant: its time, the true state, the encoder's reading
    (``v_meas`` NaN without a velocity sensor), the applied force as the encoder reports it
    (NaN before any interval) and, over the interval since the previous sample, ``tau1`` and
    the friction at its end, the force applied, the mean of psi and the time stuck."""

    t: float
    x: float
    v: float
    x_meas: float
    v_meas: float
    applied_measured: float
    tau1: float
    applied: float
    friction: float
    psi_mean: float
    stuck_time: float


def reading(t_start: float, t_end: float, applied: float, friction_mean: float,
            tau1_mean: float, friction_end: float, tau1_end: float, stuck_time: float,
            encoder: EncoderParameters, normals: Any, draw: int, t: float, x: float,
            v: float) -> tuple[Reading, int]:
    """The sample at ``t`` of the true ``(x, v)`` after the interval ``[t_start, t_end]``
    (the plant's :class:`~friction_control.physics.plant.IntervalReport`), the encoder's noise
    from ``normals[draw:]``; ``(reading, next draw)``."""
    known = t_end > t_start
    xm, vm, draw = encode(encoder, x, v, normals, draw)
    return Reading(t, x, v, xm, vm, applied if known else math.nan, tau1_end, applied,
                   friction_end, tau1_mean - friction_mean, stuck_time), draw


def store_row(rows: Any, k: int, r: Reading, y: float, yd: float, ydd: float, tau2: float,
              psi_hat: float) -> None:
    """Sample ``k``'s row, in the order of :data:`~friction_control.sim.metrics.COLUMNS`."""
    rows[k] = (r.t, r.x, r.v, r.x_meas, r.v_meas, y, yd, ydd, r.tau1, tau2, r.applied,
               r.friction, r.tau1 - r.friction, r.psi_mean, psi_hat, r.stuck_time)


# -- the stages, on their handles -----------------------------------------------------------
def read_plant(plant: Any) -> Reading:
    """The sample's :class:`Reading` of the plant (a SampledPlant's ``read``)."""
    return plant.read()


def advance_plant(plant: Any, t_ns: int, tau2: float) -> bool:
    """The hold interval to ``t_ns`` under ``tau2``; False when the stage's state left the
    float range (a SampledPlant raises :class:`PlantDivergedError` instead)."""
    plant.advance_to(t_ns, tau2)
    return True


def evaluate_reference(reference: Any, t: float) -> tuple[float, float, float]:
    """``(y, y', y'')`` at ``t`` (a reference's ``evaluate``)."""
    return reference.evaluate(t)


def control_sample(controller: Any, r: Reading, y: float, yd: float,
                   ydd: float) -> tuple[float, float]:
    """The controller node's step on a sample: the stamp gate (offline every sample is
    fresh), then the law; ``(tau2, psi_hat)``. Open loop (``None``) commands nothing."""
    if controller is None:
        return 0.0, math.nan
    meas = Measurement(r.t, r.x_meas, r.v_meas if r.v_meas == r.v_meas else None,
                       r.applied_measured)
    controller.accept(meas)
    out = controller.update(meas, ReferenceSample(y, yd, ydd),
                            Oracle(r.x, r.v, r.tau1) if controller.requires_oracle else None)
    return out.tau2, out.psi_hat


HANDLES = (read_plant, advance_plant, evaluate_reference, control_sample)
"""The stages' functions of their handles, which the compiled loop overloads."""


def run_samples(n: int, period_ns: int, plant: Any, reference: Any, controller: Any,
                plausible: float, rows: Any) -> tuple[int, int, float, float, float, float]:
    """Samples ``0 .. n`` every ``period_ns`` into ``rows``: the plant, the reference and the
    controller as the stages' handles.

    :param plausible: the largest plausible command (N): the plant node's ``max_command_n``.
    :returns: ``(status, k, tau2, t, x_meas, v)``: :data:`OK`, or where the loop stopped and
        why (:data:`COMMAND_DIVERGED`: ``tau2`` left ``plausible`` at sample ``k``;
        :data:`PLANT_DIVERGED`: the interval after it overflowed).
    """
    for k in range(n + 1):
        r = read_plant(plant)
        y, yd, ydd = evaluate_reference(reference, r.t)
        tau2, psi_hat = control_sample(controller, r, y, yd, ydd)
        if not abs(tau2) <= plausible:
            return COMMAND_DIVERGED, k, tau2, r.t, r.x_meas, r.v
        store_row(rows, k, r, y, yd, ydd, tau2, psi_hat)
        if k < n and not advance_plant(plant, (k + 1) * period_ns, tau2):
            return PLANT_DIVERGED, k, tau2, r.t, r.x_meas, r.v
    return OK, n, 0.0, 0.0, 0.0, 0.0


def command_diverged_message(k: int, tau2: float, t: float, x_meas: float, v: float,
                             plausible: float) -> str:
    """Why a command ended the loop (what :class:`CommandDivergedError` says)."""
    why = (f'beyond max_command_n = {plausible:g} N, where the plant node drops commands as '
           f'implausible (an unstable loop: gains, sample period; or raise max_command_n if '
           f'such forces are meant)' if math.isfinite(tau2)
           else 'not a finite number (an unstable loop: gains, sample period)')
    return (f'the loop diverged: the controller commanded tau2 = {tau2:.6g} N at '
            f't = {t:.6g} s (sample {k}) from x = {x_meas:.6g} m, v = {v:.6g} m/s, {why}')


def columns(rows: np.ndarray) -> dict[str, np.ndarray]:
    """The rows as named columns."""
    return {name: rows[:, i] for i, name in enumerate(COLUMNS)}


KERNELS = (reading, store_row, run_samples)
"""The sample's functions, for the compiled loop to compile."""
