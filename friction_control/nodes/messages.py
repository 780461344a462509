"""Message conversion: the core's types to and from the package's standard messages.

Stamps as integer nanoseconds, and for each topic of :mod:`friction_control.interface` the
function that builds its message and the one that parses it (``ValueError`` for a malformed
one), so publisher and subscriber agree on the layout in one place. The topics of the
lockstep loop also have a ``*_cdr`` builder: the same message, from the same arrays, written
as CDR bytes by :mod:`friction_control.nodes.wire` (what the nodes publish: no message
object per sample). The parsers take rclpy messages and that module's views alike.
"""
from __future__ import annotations

import math
from typing import Any, Mapping, Sequence

from builtin_interfaces.msg import Time as TimeMsg
from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus, KeyValue
from sensor_msgs.msg import JointState
from std_msgs.msg import Float64MultiArray
from trajectory_msgs.msg import JointTrajectory, JointTrajectoryPoint

from friction_control.interface import GROUND_TRUTH_NAMES, JOINT
from friction_control.nodes.wire import JointStateCdr, JointTrajectoryCdr
from friction_control.physics.encoder import Measurement
from friction_control.physics.reference import ReferenceSample
from friction_control.sim.sampled_plant import GroundTruth


# -- time --------------------------------------------------------------------------------------
def stamp_to_ns(stamp: TimeMsg) -> int:
    """``builtin_interfaces/Time`` to integer nanoseconds."""
    return int(stamp.sec) * 1_000_000_000 + int(stamp.nanosec)


def ns_to_stamp(ns: int) -> TimeMsg:
    """Integer nanoseconds (>= 0) to ``builtin_interfaces/Time``."""
    sec, nanosec = divmod(int(ns), 1_000_000_000)
    return TimeMsg(sec=sec, nanosec=nanosec)


# -- joints ------------------------------------------------------------------------------------
def joint_index(names: Sequence[str], joint: str, what: str) -> int:
    """Index of ``joint`` in ``names``; ``ValueError`` when it is absent or not unique.

    The package's own messages name one joint: that case costs one comparison, no search, as
    it runs on every lockstep sample.
    """
    if len(names) == 1 and names[0] == joint:
        return 0
    count = names.count(joint)
    if count != 1:
        detail = 'not among them' if count == 0 else f'{count} times among them'
        raise ValueError(f'{what} for joints {list(names)}: {joint!r} {detail}')
    return names.index(joint)


def checked_joint(joint: str) -> str:
    """``joint`` (a ``joint_name`` parameter); ``ValueError`` for an empty or padded name,
    which no machine's joint has and no message could match."""
    if not joint or joint != joint.strip():
        raise ValueError(f'joint_name must be a non-empty name without surrounding spaces, '
                         f'got {joint!r}')
    return joint


def command_layout(joint: str, command_joints: Sequence[str]) -> tuple[int, int]:
    """``(index, size)`` of ``joint``'s force in a ``Float64MultiArray`` command for a
    ros2_control JointGroupEffortController whose ``joints`` are ``command_joints`` (empty: a
    one-entry array); ``ValueError`` for a list that cannot hold it."""
    checked_joint(joint)
    if not command_joints:
        return 0, 1
    if any(not name for name in command_joints) or len(set(command_joints)) != len(
            command_joints):
        raise ValueError(f'command_joints must be distinct non-empty names, got '
                         f'{list(command_joints)}')
    if joint not in command_joints:
        raise ValueError(f'command_joints {list(command_joints)} must contain joint_name '
                         f'{joint!r}')
    return list(command_joints).index(joint), len(command_joints)


# -- messages ----------------------------------------------------------------------------------
def encoder_arrays(meas: Measurement, extra_joints: int = 0
                   ) -> tuple[list[float], list[float], list[float]]:
    """``/encoder``'s position, velocity (empty without a velocity sensor) and effort (the
    mean force applied over the interval ending at the stamp; empty while unknown, on the
    first sample); ``extra_joints`` zeros follow the stage's entry in each non-empty one."""
    zeros = [0.0] * extra_joints
    position = [float(meas.x), *zeros]
    velocity = [] if meas.v is None else [float(meas.v), *zeros]
    effort = [float(meas.applied_force), *zeros] if math.isfinite(meas.applied_force) else []
    return position, velocity, effort


def encoder_msg(stamp_ns: int, meas: Measurement, joint: str = JOINT,
                extra_joints: Sequence[str] = ()) -> JointState:
    """``/encoder`` (:func:`encoder_arrays`) for ``joint``.

    ``extra_joints`` follow ``joint`` with zero position, velocity and effort, as a
    joint_state_broadcaster publishes every joint of a machine in one message.
    """
    msg = JointState()
    msg.header.stamp = ns_to_stamp(stamp_ns)
    msg.name = [joint, *extra_joints]
    msg.position, msg.velocity, msg.effort = encoder_arrays(meas, len(extra_joints))
    return msg


def encoder_cdr(cdr: JointStateCdr, stamp_ns: int, meas: Measurement) -> bytes:
    """:func:`encoder_msg` as CDR bytes, for ``cdr`` naming the joint and its extra joints."""
    return cdr.encode(stamp_ns, *encoder_arrays(meas, len(cdr.names) - 1))


def parse_encoder(msg: JointState, joint: str = JOINT
                  ) -> tuple[int, float, float | None, float]:
    """``(stamp_ns, x, v or None, applied force or NaN)`` of ``joint``; ``ValueError`` for a
    malformed sample or one without the joint.

    Other joints are ignored, as a controller of one joint reads a joint_state_broadcaster's
    ``/joint_states``; ``position`` must have an entry per joint, ``velocity`` and ``effort``
    one per joint or none. The applied force is NaN only for an empty ``effort`` (the plant's
    first sample); a non-finite one is malformed: a NaN would pass for a plant's sample 0.
    """
    names = msg.name
    i = joint_index(names, joint, 'encoder sample')
    n = len(names)
    position, velocity, effort = msg.position, msg.velocity, msg.effort
    if len(position) != n or len(velocity) not in (0, n) or len(effort) not in (0, n):
        if n == 1:
            raise ValueError('encoder sample needs one position and at most one velocity and '
                             'effort')
        raise ValueError(f'encoder sample of {n} joints needs {n} positions and 0 or {n} '
                         f'velocities and efforts, got {len(position)}, {len(velocity)} and '
                         f'{len(effort)}')
    x = float(position[i])
    v = float(velocity[i]) if len(velocity) else None
    applied = float(effort[i]) if len(effort) else None
    if not all(math.isfinite(value) for value in (x, v, applied) if value is not None):
        raise ValueError(f'encoder sample is not finite (position {x}, velocity {v}, '
                         f'effort {applied})')
    return stamp_to_ns(msg.header.stamp), x, v, math.nan if applied is None else applied


def command_msg(stamp_ns: int, tau2: float, joint: str = JOINT) -> JointState:
    """``/force_command``: effort [tau2], stamped with the encoder sample it answers."""
    msg = JointState()
    msg.header.stamp = ns_to_stamp(stamp_ns)
    msg.name = [joint]
    msg.effort = [float(tau2)]
    return msg


def command_cdr(cdr: JointStateCdr, stamp_ns: int, tau2: float) -> bytes:
    """:func:`command_msg` as CDR bytes, for ``cdr`` naming the one joint."""
    return cdr.encode(stamp_ns, (), (), (float(tau2),))


def _checked_force(tau2: float, limit: float) -> float:
    if not math.isfinite(tau2):
        raise ValueError(f'command force is not finite ({tau2})')
    if abs(tau2) > limit:
        raise ValueError(f'command force {tau2:g} N exceeds the plausible {limit:g} N')
    return tau2


def parse_command(msg: JointState, limit: float = math.inf,
                  joint: str = JOINT) -> tuple[int, float]:
    """``(stamp_ns, tau2)`` of ``joint`` (one effort per joint named; other joints ignored);
    ``ValueError`` saying why for a command that must be dropped.

    :param limit: largest plausible magnitude (N); a larger command is dropped, not clamped,
        since it signals a broken sender rather than a saturated loop.
    """
    i = joint_index(msg.name, joint, 'command')
    if len(msg.effort) != len(msg.name):
        raise ValueError(f'command has {len(msg.effort)} efforts, expected {len(msg.name)}')
    return stamp_to_ns(msg.header.stamp), _checked_force(float(msg.effort[i]), limit)


def command_array_msg(tau2: float, index: int = 0, size: int = 1) -> Float64MultiArray:
    """``/force_command`` as ros2_control's JointGroupEffortController takes it: ``data`` of
    ``size`` forces, ``tau2`` at ``index``, zeros elsewhere (no stamp: see
    :func:`parse_command_array`)."""
    msg = Float64MultiArray()
    if size == 1:
        msg.data = [float(tau2)]
    else:
        data = [0.0] * size
        data[index] = float(tau2)
        msg.data = data
    return msg


def parse_command_array(msg: Float64MultiArray, limit: float = math.inf, index: int = 0,
                        size: int = 1) -> float:
    """tau2 at ``index`` of a ``Float64MultiArray`` command of ``size`` entries; ``ValueError``
    saying why for one that must be dropped. The message has no stamp: which sample it
    answers is the receiver's assumption (the plant: the newest it published)."""
    if len(msg.data) != size:
        raise ValueError(f'command has {len(msg.data)} entries, expected {size}')
    return _checked_force(float(msg.data[index]), limit)


def named_values_msg(stamp_ns: int, names: Sequence[str],
                     values: Sequence[float]) -> JointState:
    """A JointState used as a stamped, named vector: quantity names, values in ``position``."""
    msg = JointState()
    msg.header.stamp = ns_to_stamp(stamp_ns)
    msg.name = list(names)
    msg.position = [float(v) for v in values]
    return msg


def named_values_cdr(cdr: JointStateCdr, stamp_ns: int, values: Sequence[float]) -> bytes:
    """:func:`named_values_msg` as CDR bytes, for ``cdr`` holding the quantity names."""
    return cdr.encode(stamp_ns, [float(v) for v in values])


def parse_named_values(msg: JointState) -> tuple[int, dict[str, float]]:
    """Inverse of :func:`named_values_msg`."""
    if len(msg.name) != len(msg.position):
        raise ValueError('named values: as many names as positions expected')
    return stamp_to_ns(msg.header.stamp), dict(zip(msg.name, (float(v) for v in msg.position)))


def ground_truth_msg(stamp_ns: int, truth: GroundTruth) -> JointState:
    """``/plant/ground_truth`` in the order of :data:`GROUND_TRUTH_NAMES`."""
    return named_values_msg(stamp_ns, GROUND_TRUTH_NAMES, _truth_values(truth))


def _truth_values(truth: GroundTruth) -> tuple[float, ...]:
    return (truth.x, truth.v, truth.friction, truth.tau1, truth.psi, truth.applied_force,
            truth.psi_mean, truth.stuck_time)


def ground_truth_cdr(cdr: JointStateCdr, stamp_ns: int, truth: GroundTruth,
                     memory: Sequence[float] = ()) -> bytes:
    """:func:`ground_truth_msg` as CDR bytes, for ``cdr`` of :data:`GROUND_TRUTH_NAMES`, then
    the friction's own state ``memory`` (:data:`~friction_control.interface.MEMORY_NAMES`,
    for ``cdr`` of those names too)."""
    return named_values_cdr(cdr, stamp_ns, (*_truth_values(truth), *memory))


def reference_msg(stamp_ns: int, ref: ReferenceSample, joint: str = JOINT) -> JointTrajectory:
    """``/reference``: one point with y, y', y'' at ``time_from_start`` 0."""
    msg = JointTrajectory()
    msg.header.stamp = ns_to_stamp(stamp_ns)
    msg.joint_names = [joint]
    msg.points = [JointTrajectoryPoint(positions=[float(ref.y)], velocities=[float(ref.yd)],
                                       accelerations=[float(ref.ydd)])]
    return msg


def reference_cdr(cdr: JointTrajectoryCdr, stamp_ns: int, ref: ReferenceSample) -> bytes:
    """:func:`reference_msg` as CDR bytes, for ``cdr`` naming the one joint."""
    return cdr.encode(stamp_ns, (float(ref.y),), (float(ref.yd),), (float(ref.ydd),))


def parse_reference(msg: JointTrajectory, joint: str = JOINT) -> tuple[int, ReferenceSample]:
    """``(stamp_ns, ReferenceSample)`` of ``joint`` (other joints ignored); ``ValueError`` for
    a malformed or non-finite one."""
    names = msg.joint_names
    if len(msg.points) != 1 or names.count(joint) != 1:
        raise ValueError(f'reference must name {joint!r} once in joint_names (got '
                         f'{list(names)}) and have one point')
    i = 0 if len(names) == 1 else names.index(joint)
    p = msg.points[0]
    n = len(names)
    if len(p.positions) != n or len(p.velocities) != n or len(p.accelerations) != n:
        raise ValueError('reference point needs one position, velocity and acceleration per '
                         'joint')
    ref = ReferenceSample(float(p.positions[i]), float(p.velocities[i]),
                          float(p.accelerations[i]))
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
