"""Message conversion: the core's types to and from the package's standard messages.

Stamps as integer nanoseconds, and for each topic of :mod:`friction_control.interface` the
function that builds its message and the one that parses it (``ValueError`` for a malformed
one), so publisher and subscriber agree on the layout in one place.
"""
from __future__ import annotations

import math
from typing import Any, Mapping, Sequence

from builtin_interfaces.msg import Time as TimeMsg
from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus, KeyValue
from sensor_msgs.msg import JointState
from trajectory_msgs.msg import JointTrajectory, JointTrajectoryPoint

from friction_control.interface import GROUND_TRUTH_NAMES, JOINT
from friction_control.physics.encoder import Measurement
from friction_control.physics.reference import ReferenceSample
from friction_control.sim.simulation import GroundTruth


# -- time --------------------------------------------------------------------------------------
def stamp_to_ns(stamp: TimeMsg) -> int:
    """``builtin_interfaces/Time`` to integer nanoseconds."""
    return int(stamp.sec) * 1_000_000_000 + int(stamp.nanosec)


def ns_to_stamp(ns: int) -> TimeMsg:
    """Integer nanoseconds (>= 0) to ``builtin_interfaces/Time``."""
    sec, nanosec = divmod(int(ns), 1_000_000_000)
    return TimeMsg(sec=sec, nanosec=nanosec)


# -- messages ----------------------------------------------------------------------------------
def encoder_msg(stamp_ns: int, meas: Measurement) -> JointState:
    """``/encoder``: position, velocity (empty without a velocity sensor), effort = mean force
    applied over the interval ending at the stamp (empty while unknown, on the first sample)."""
    msg = JointState()
    msg.header.stamp = ns_to_stamp(stamp_ns)
    msg.name = [JOINT]
    msg.position = [float(meas.x)]
    msg.velocity = [] if meas.v is None else [float(meas.v)]
    msg.effort = [float(meas.applied_force)] if math.isfinite(meas.applied_force) else []
    return msg


def parse_encoder(msg: JointState) -> tuple[int, float, float | None, float]:
    """``(stamp_ns, x, v or None, applied force or NaN)``; ``ValueError`` for a malformed one.

    The applied force is NaN only for an empty ``effort`` (the plant's first sample); a
    non-finite one is malformed: a NaN would pass for a plant's sample 0.
    """
    if list(msg.name) != [JOINT]:
        raise ValueError(f'encoder sample for joints {list(msg.name)}, expected [{JOINT!r}]')
    if len(msg.position) != 1 or len(msg.velocity) > 1 or len(msg.effort) > 1:
        raise ValueError('encoder sample needs one position and at most one velocity and '
                         'effort')
    x = float(msg.position[0])
    v = float(msg.velocity[0]) if len(msg.velocity) else None
    applied = float(msg.effort[0]) if len(msg.effort) else None
    if not all(math.isfinite(value) for value in (x, v, applied) if value is not None):
        raise ValueError(f'encoder sample is not finite (position {x}, velocity {v}, '
                         f'effort {applied})')
    return stamp_to_ns(msg.header.stamp), x, v, math.nan if applied is None else applied


def command_msg(stamp_ns: int, tau2: float) -> JointState:
    """``/force_command``: effort [tau2], stamped with the encoder sample it answers."""
    msg = JointState()
    msg.header.stamp = ns_to_stamp(stamp_ns)
    msg.name = [JOINT]
    msg.effort = [float(tau2)]
    return msg


def parse_command(msg: JointState, limit: float = math.inf) -> tuple[int, float]:
    """``(stamp_ns, tau2)``; ``ValueError`` saying why for a command that must be dropped.

    :param limit: largest plausible magnitude (N); a larger command is dropped, not clamped,
        since it signals a broken sender rather than a saturated loop.
    """
    if list(msg.name) != [JOINT]:
        raise ValueError(f'command for joints {list(msg.name)}, expected [{JOINT!r}]')
    if len(msg.effort) != 1:
        raise ValueError(f'command has {len(msg.effort)} efforts, expected 1')
    tau2 = float(msg.effort[0])
    if not math.isfinite(tau2):
        raise ValueError(f'command force is not finite ({tau2})')
    if abs(tau2) > limit:
        raise ValueError(f'command force {tau2:g} N exceeds the plausible {limit:g} N')
    return stamp_to_ns(msg.header.stamp), tau2


def named_values_msg(stamp_ns: int, names: Sequence[str],
                     values: Sequence[float]) -> JointState:
    """A JointState used as a stamped, named vector: quantity names, values in ``position``."""
    msg = JointState()
    msg.header.stamp = ns_to_stamp(stamp_ns)
    msg.name = list(names)
    msg.position = [float(v) for v in values]
    return msg


def parse_named_values(msg: JointState) -> tuple[int, dict[str, float]]:
    """Inverse of :func:`named_values_msg`."""
    if len(msg.name) != len(msg.position):
        raise ValueError('named values: as many names as positions expected')
    return stamp_to_ns(msg.header.stamp), dict(zip(msg.name, (float(v) for v in msg.position)))


def ground_truth_msg(stamp_ns: int, truth: GroundTruth) -> JointState:
    """``/plant/ground_truth`` in the order of :data:`GROUND_TRUTH_NAMES`."""
    return named_values_msg(stamp_ns, GROUND_TRUTH_NAMES,
                            (truth.x, truth.v, truth.friction, truth.tau1, truth.psi,
                             truth.applied_force, truth.psi_mean, truth.stuck_time))


def reference_msg(stamp_ns: int, ref: ReferenceSample) -> JointTrajectory:
    """``/reference``: one point with y, y', y'' at ``time_from_start`` 0."""
    msg = JointTrajectory()
    msg.header.stamp = ns_to_stamp(stamp_ns)
    msg.joint_names = [JOINT]
    msg.points = [JointTrajectoryPoint(positions=[float(ref.y)], velocities=[float(ref.yd)],
                                       accelerations=[float(ref.ydd)])]
    return msg


def parse_reference(msg: JointTrajectory) -> tuple[int, ReferenceSample]:
    """``(stamp_ns, ReferenceSample)``; ``ValueError`` for a malformed or non-finite one."""
    if list(msg.joint_names) != [JOINT] or len(msg.points) != 1:
        raise ValueError(f'reference must have joint_names [{JOINT!r}] and one point')
    p = msg.points[0]
    if len(p.positions) != 1 or len(p.velocities) != 1 or len(p.accelerations) != 1:
        raise ValueError('reference point needs one position, velocity and acceleration')
    ref = ReferenceSample(float(p.positions[0]), float(p.velocities[0]),
                          float(p.accelerations[0]))
    if not all(math.isfinite(v) for v in (ref.y, ref.yd, ref.ydd)):
        raise ValueError('reference is not finite')
    return stamp_to_ns(msg.header.stamp), ref


def diagnostics_msg(stamp_ns: int, name: str, level: bytes, message: str,
                    values: Mapping[str, Any]) -> DiagnosticArray:
    """``/diagnostics``: one status of this node (``DiagnosticStatus.OK``, ``WARN`` or
    ``ERROR``), its key figures as strings (floats with 6 significant digits)."""
    def text(value: Any) -> str:
        if isinstance(value, bool):
            return 'true' if value else 'false'
        if isinstance(value, float):
            return f'{value:.6g}'
        return str(value)

    status = DiagnosticStatus(level=level, name=name, message=message,
                              hardware_id='friction_control simulated stage',
                              values=[KeyValue(key=k, value=text(v)) for k, v in values.items()])
    msg = DiagnosticArray(status=[status])
    msg.header.stamp = ns_to_stamp(stamp_ns)
    return msg
