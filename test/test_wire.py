"""The loop's CDR writer and reader (friction_control.nodes.wire) against rclpy's serializer.

Both directions, on random messages: what the nodes publish as bytes must deserialize with
rclpy to exactly the message the object builders of friction_control.nodes.messages make,
and what rclpy serializes must read back field for field; malformed data must raise
ValueError (the bounded subscriptions count it as rejected), never anything else.
"""
from __future__ import annotations

import math
import struct
from typing import Any, Sequence

from hypothesis import given, settings, strategies as st
import pytest
from rclpy.serialization import deserialize_message, serialize_message
from rosgraph_msgs.msg import Clock as ClockMsg
from sensor_msgs.msg import JointState
from trajectory_msgs.msg import JointTrajectory, JointTrajectoryPoint

from friction_control.interface import CONTROLLER_STATE_NAMES, GROUND_TRUTH_NAMES
from friction_control.nodes import wire
from friction_control.nodes.messages import (command_cdr, command_msg, encoder_cdr, encoder_msg,
                                             ground_truth_cdr, ground_truth_msg,
                                             named_values_cdr, named_values_msg,
                                             ns_to_stamp, parse_command, parse_encoder,
                                             parse_reference, reference_cdr, reference_msg)
from friction_control.physics.encoder import Measurement
from friction_control.physics.reference import ReferenceSample
from friction_control.sim.sampled_plant import GroundTruth

pytestmark = pytest.mark.nodes

texts = st.text(st.characters(blacklist_characters='\x00', blacklist_categories=('Cs',)),
                max_size=12)
"""A ROS string: any Unicode but NUL, which a CDR string cannot hold (it ends it)."""
names = st.lists(texts, max_size=5)
doubles = st.floats(allow_nan=True, allow_infinity=True)
finite = st.floats(allow_nan=False, allow_infinity=False)
stamps = st.integers(min_value=0, max_value=(2 ** 31 - 1) * 10 ** 9 + 999_999_999)


def same_doubles(a: Sequence[float], b: Sequence[float]) -> bool:
    """Equal bit for bit (NaN included)."""
    return len(a) == len(b) and all(struct.pack('<d', x) == struct.pack('<d', y)
                                    for x, y in zip(a, b))


def same_joint_state(view: Any, msg: JointState) -> bool:
    return ((view.header.stamp.sec, view.header.stamp.nanosec, view.header.frame_id)
            == (msg.header.stamp.sec, msg.header.stamp.nanosec, msg.header.frame_id)
            and list(view.name) == list(msg.name)
            and all(same_doubles(getattr(view, f), getattr(msg, f))
                    for f in ('position', 'velocity', 'effort')))


@st.composite
def joint_states(draw: Any) -> JointState:
    """Any JointState: arrays of any length (a stranger's need not match the names)."""
    msg = JointState()
    msg.header.stamp.sec = draw(st.integers(-2 ** 31, 2 ** 31 - 1))
    msg.header.stamp.nanosec = draw(st.integers(0, 2 ** 32 - 1))
    msg.header.frame_id = draw(texts)
    msg.name = draw(names)
    for field in ('position', 'velocity', 'effort'):
        setattr(msg, field, draw(st.lists(doubles, max_size=4)))
    return msg


@st.composite
def trajectories(draw: Any) -> JointTrajectory:
    msg = JointTrajectory()
    msg.header.stamp.sec = draw(st.integers(-2 ** 31, 2 ** 31 - 1))
    msg.header.frame_id = draw(texts)
    msg.joint_names = draw(names)
    msg.points = [JointTrajectoryPoint(
        positions=draw(st.lists(doubles, max_size=3)),
        velocities=draw(st.lists(doubles, max_size=3)),
        accelerations=draw(st.lists(doubles, max_size=3)),
        effort=draw(st.lists(doubles, max_size=3)))
        for _ in range(draw(st.integers(0, 3)))]
    for point in msg.points:
        point.time_from_start.sec = draw(st.integers(-2 ** 31, 2 ** 31 - 1))
        point.time_from_start.nanosec = draw(st.integers(0, 2 ** 32 - 1))
    return msg


# -- rclpy's bytes read back -------------------------------------------------------------------
@settings(max_examples=300, deadline=None)
@given(joint_states())
def test_any_joint_state_rclpy_writes_reads_back_field_for_field(msg: JointState) -> None:
    assert same_joint_state(wire.read_joint_state(serialize_message(msg)), msg)


@settings(max_examples=200, deadline=None)
@given(trajectories())
def test_any_trajectory_rclpy_writes_reads_back_field_for_field(msg: JointTrajectory) -> None:
    view = wire.read_joint_trajectory(serialize_message(msg))
    assert (view.header.stamp.sec, view.header.frame_id) == (msg.header.stamp.sec,
                                                             msg.header.frame_id)
    assert list(view.joint_names) == list(msg.joint_names)
    assert len(view.points) == len(msg.points)
    for got, want in zip(view.points, msg.points):
        for field in ('positions', 'velocities', 'accelerations', 'effort'):
            assert same_doubles(getattr(got, field), getattr(want, field)), field
        assert got.time_from_start == (want.time_from_start.sec,
                                       want.time_from_start.nanosec)


# -- the bytes the nodes publish, read by rclpy ------------------------------------------------
@settings(max_examples=300, deadline=None)
@given(st.lists(texts, min_size=1, max_size=4), texts, stamps,
       st.data())
def test_written_joint_states_are_what_rclpy_reads(joint_names: list[str], frame: str,
                                                   stamp: int, data: Any) -> None:
    cdr = wire.JointStateCdr(joint_names, frame_id=frame)
    n = len(joint_names)
    arrays = [data.draw(st.one_of(st.just([]), st.lists(doubles, min_size=n, max_size=n)))
              for _ in range(3)]
    msg = deserialize_message(cdr.encode(stamp, *arrays), JointState)
    assert (msg.header.stamp.sec, msg.header.stamp.nanosec) == divmod(stamp, 10 ** 9)
    assert msg.header.frame_id == frame and list(msg.name) == joint_names
    for field, values in zip(('position', 'velocity', 'effort'), arrays):
        assert same_doubles(getattr(msg, field), values), field


@settings(max_examples=200, deadline=None)
@given(stamps, finite, st.one_of(st.none(), finite), st.one_of(st.just(math.nan), finite),
       st.lists(st.sampled_from(['x', 'y', 'gripper']), max_size=2, unique=True))
def test_the_encoder_sample_as_bytes_is_encoder_msg(stamp: int, x: float, v: float | None,
                                                    applied: float, extra: list[str]) -> None:
    meas = Measurement(t=0.0, x=x, v=v, applied_force=applied)
    cdr = wire.JointStateCdr(['stage', *extra])
    data = encoder_cdr(cdr, stamp, meas)
    assert same_joint_state(wire.read_joint_state(data), encoder_msg(stamp, meas, 'stage',
                                                                     extra))
    assert same_joint_state(deserialize_message(data, JointState),
                            encoder_msg(stamp, meas, 'stage', extra))
    if not extra:  # the controller's parse gives the same either way
        assert (parse_encoder(wire.read_joint_state(data), 'stage')
                == parse_encoder(deserialize_message(data, JointState), 'stage')
                or math.isnan(applied))


@settings(max_examples=200, deadline=None)
@given(stamps, finite, st.lists(finite, min_size=8, max_size=8))
def test_commands_states_and_ground_truth_as_bytes_are_their_messages(
        stamp: int, tau2: float, values: list[float]) -> None:
    data = command_cdr(wire.JointStateCdr(['stage']), stamp, tau2)
    assert same_joint_state(deserialize_message(data, JointState), command_msg(stamp, tau2))
    assert parse_command(wire.read_joint_state(data)) == parse_command(command_msg(stamp, tau2))
    state = named_values_cdr(wire.JointStateCdr(CONTROLLER_STATE_NAMES), stamp, values[:6])
    assert same_joint_state(deserialize_message(state, JointState),
                            named_values_msg(stamp, CONTROLLER_STATE_NAMES, values[:6]))
    truth = GroundTruth(*values)
    data = ground_truth_cdr(wire.JointStateCdr(GROUND_TRUTH_NAMES), stamp, truth)
    assert same_joint_state(deserialize_message(data, JointState),
                            ground_truth_msg(stamp, truth))


@settings(max_examples=200, deadline=None)
@given(stamps, finite, finite, finite)
def test_the_reference_as_bytes_is_reference_msg(stamp: int, y: float, yd: float,
                                                 ydd: float) -> None:
    ref = ReferenceSample(y, yd, ydd)
    data = reference_cdr(wire.JointTrajectoryCdr(['stage']), stamp, ref)
    assert deserialize_message(data, JointTrajectory) == reference_msg(stamp, ref)
    assert (parse_reference(wire.read_joint_trajectory(data), 'stage')
            == parse_reference(reference_msg(stamp, ref), 'stage'))


@given(stamps)
def test_the_clock_as_bytes_is_a_clock_message(stamp: int) -> None:
    assert deserialize_message(wire.clock_cdr(stamp), ClockMsg) == ClockMsg(
        clock=ns_to_stamp(stamp))


def test_a_stamp_a_time_cannot_hold_is_refused() -> None:
    cdr = wire.JointStateCdr(['stage'])
    for stamp in (-1, 2 ** 31 * 10 ** 9):
        with pytest.raises(ValueError, match='does not fit a builtin_interfaces/Time'):
            cdr.encode(stamp, [0.0])


# -- malformed data ----------------------------------------------------------------------------
@settings(max_examples=100, deadline=None)
@given(joint_states(), trajectories())
def test_every_truncation_is_a_value_error(state: JointState, trajectory: JointTrajectory
                                           ) -> None:
    """Cut anywhere before its last byte (rclpy's own bytes end with padding, so the exact
    length comes from the writer here), a message is malformed."""
    exact = wire.JointStateCdr(list(state.name)).encode(0, list(state.position))
    for end in range(len(exact)):
        with pytest.raises(ValueError):
            wire.read_joint_state(exact[:end])
    exact = wire.JointTrajectoryCdr(list(trajectory.joint_names)).encode(
        0, [1.0] * len(trajectory.joint_names), [2.0] * len(trajectory.joint_names),
        [3.0] * len(trajectory.joint_names))
    for end in range(len(exact)):
        with pytest.raises(ValueError):
            wire.read_joint_trajectory(exact[:end])


@settings(max_examples=500, deadline=None)
@given(st.binary(max_size=200))
def test_garbage_is_a_value_error_or_a_message_never_another_error(data: bytes) -> None:
    for read in (wire.read_joint_state, wire.read_joint_trajectory):
        try:
            read(wire.ENCAPSULATION + data)
        except ValueError:
            pass


@pytest.mark.parametrize('name, read_as', [(b'stage\x00xy', 'stage'),
                                           (b'st\xffage', 'st\ufffdage')])
def test_odd_strings_read_as_rclpy_reads_them(name: bytes, read_as: str) -> None:
    """A NUL inside a CDR string ends it and bytes that are not UTF-8 become U+FFFD, in rclpy
    and here alike: the parsers then see the same joint names."""
    data = (wire.ENCAPSULATION + struct.pack('<iII', 1, 2, 1) + bytes(4)
            + struct.pack('<II', 1, len(name) + 1) + name + b'\x00')
    data += bytes(-(len(data) - 4) % 4) + struct.pack('<III', 0, 0, 1)
    data += bytes(-(len(data) - 4) % 8) + struct.pack('<d', 1.0)
    view, msg = wire.read_joint_state(data), deserialize_message(data, JointState)
    assert list(msg.name) == [read_as] and same_joint_state(view, msg)


def test_an_empty_string_sent_without_its_nul_reads_as_empty() -> None:
    """Some CDR writers send an empty string as length 0, without the closing NUL: rclpy
    reads it as '', and so must the reader (frame_id and a joint name here); the bytes after
    it are the next field, not the end of a string."""
    data = (wire.ENCAPSULATION + struct.pack('<iII', 1, 2, 0)  # frame_id: 0 bytes, no NUL
            + struct.pack('<II', 2, 0)  # two names, the first of 0 bytes
            + struct.pack('<I', 6) + b'stage\x00')
    data += bytes(-(len(data) - 4) % 4) + struct.pack('<I', 2)
    data += bytes(-(len(data) - 4) % 8) + struct.pack('<dd', 1.0, 2.0)
    data += struct.pack('<II', 0, 0)
    view, msg = wire.read_joint_state(data), deserialize_message(data, JointState)
    assert msg.header.frame_id == '' and list(msg.name) == ['', 'stage']
    assert view.header.frame_id == '' and list(view.name) == ['', 'stage']
    assert same_joint_state(view, msg)


def test_a_trajectory_point_needs_one_value_per_joint() -> None:
    with pytest.raises(ValueError, match='a point of 1 joints needs 1 positions'):
        wire.JointTrajectoryCdr(['stage']).encode(0, [1.0, 2.0], [0.0], [0.0])


def test_a_huge_count_is_refused_before_any_work() -> None:
    data = wire.ENCAPSULATION + struct.pack('<iII', 0, 0, 1) + b'\x00\x00\x00\x00' + struct.pack(
        '<I', 2 ** 32 - 1)
    with pytest.raises(ValueError, match='4294967295 strings runs past the end'):
        wire.read_joint_state(data)


def test_big_endian_is_left_to_rclpy_and_no_header_is_malformed() -> None:
    data = bytearray(serialize_message(command_msg(10 ** 9, 1.0)))
    data[1] = 0  # CDR_BE
    assert wire.read_joint_state(bytes(data)) is None
    assert wire.read_joint_trajectory(bytes(data)) is None
    for bad in (b'', b'\x00\x01', b'\x07\x01\x00\x00' + bytes(16)):
        with pytest.raises(ValueError, match='not CDR'):
            wire.read_joint_state(bad)
