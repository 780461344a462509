"""The message parsers of :mod:`friction_control.nodes.messages`, one malformed field at a time.

What a node drops is decided here, before any stamp gate: a sample or command these parsers
take is answered or applied, so each way a message can be malformed is one case. No DDS.
"""
from __future__ import annotations

import math
from typing import Any

import pytest
from sensor_msgs.msg import JointState

from friction_control.interface import JOINT
from friction_control.nodes.messages import (command_msg, encoder_msg, parse_command,
                                             parse_encoder)
from friction_control.physics.encoder import Measurement

STAMP_NS = 1_700_000_000_123_456_789
"""A realtime stamp (wall clock, ns): seconds and nanoseconds both non-zero."""


def joint_state(name: Any = (JOINT,), position: Any = (0.25,), velocity: Any = (-0.5,),
                effort: Any = (1.5,)) -> JointState:
    """An encoder-shaped JointState stamped :data:`STAMP_NS`, each field as given."""
    msg = encoder_msg(STAMP_NS, Measurement(0.0, 0.0, 0.0, 0.0))
    msg.name = list(name)
    msg.position = [float(p) for p in position]
    msg.velocity = [float(v) for v in velocity]
    msg.effort = [float(e) for e in effort]
    return msg


# -- parse_encoder -----------------------------------------------------------------------------
def test_encoder_sample_round_trips() -> None:
    """What the plant publishes comes back exactly: stamp, position, velocity, mean force."""
    msg = encoder_msg(STAMP_NS, Measurement(12.5, 0.125, -0.75, 2.25))
    assert parse_encoder(msg) == (STAMP_NS, 0.125, -0.75, 2.25)


def test_encoder_sample_without_velocity_or_effort() -> None:
    """No velocity sensor: v is None; the plant's first sample (no force applied yet) has no
    effort: NaN, which is how the controller and the reference recognise a plant's start."""
    msg = encoder_msg(STAMP_NS, Measurement(0.0, 0.125, None, math.nan))
    assert list(msg.velocity) == [] and list(msg.effort) == []
    stamp, x, v, applied = parse_encoder(msg)
    assert (stamp, x, v) == (STAMP_NS, 0.125, None) and math.isnan(applied)


@pytest.mark.parametrize('fields, words', [
    ({'name': ('other',)}, ('joints', "['other']")),
    ({'name': ()}, ('joints', '[]')),
    ({'name': (JOINT, JOINT)}, ('joints',)),
    ({'name': ('Stage',)}, ('joints',)),              # names are case-sensitive
    ({'position': ()}, ('one position',)),
    ({'position': (0.1, 0.2)}, ('one position',)),
    ({'velocity': (0.1, 0.2)}, ('at most one velocity',)),
    ({'effort': (0.1, 0.2)}, ('effort',)),
    ({'name': (), 'position': (), 'velocity': (), 'effort': ()}, ('joints',)),  # empty
    ({'position': (math.nan,)}, ('not finite',)),
    ({'position': (math.inf,)}, ('not finite',)),
    ({'position': (-math.inf,)}, ('not finite',)),
    ({'velocity': (math.nan,)}, ('not finite',)),
    ({'velocity': (math.inf,)}, ('not finite',)),
    ({'effort': (math.inf,)}, ('not finite',)),
    ({'effort': (-math.inf,)}, ('not finite',)),
    # The plant sends no effort while none is known, never NaN: a NaN one would pass for a
    # plant's sample 0 and move the controller's and the reference's idea of its start.
    ({'effort': (math.nan,)}, ('not finite',)),
], ids=['wrong joint', 'no joint', 'two joints', 'joint case', 'no position', 'two positions',
        'two velocities', 'two efforts', 'empty', 'nan position', 'inf position',
        '-inf position', 'nan velocity', 'inf velocity', 'inf effort', '-inf effort',
        'nan effort'])
def test_malformed_encoder_samples_are_refused_with_the_reason(fields: dict[str, Any],
                                                               words: tuple[str, ...]) -> None:
    with pytest.raises(ValueError) as info:
        parse_encoder(joint_state(**fields))
    assert all(w in str(info.value) for w in words), str(info.value)


# -- parse_command -----------------------------------------------------------------------------
def test_command_round_trips_and_the_limit_is_inclusive() -> None:
    """A command at the plausible limit is taken; the smallest double above it is dropped."""
    assert parse_command(command_msg(STAMP_NS, -0.5)) == (STAMP_NS, -0.5)
    limit = 20.0
    assert parse_command(command_msg(STAMP_NS, limit), limit) == (STAMP_NS, limit)
    assert parse_command(command_msg(STAMP_NS, -limit), limit) == (STAMP_NS, -limit)
    for above in (math.nextafter(limit, math.inf), -math.nextafter(limit, math.inf)):
        with pytest.raises(ValueError, match='exceeds the plausible'):
            parse_command(command_msg(STAMP_NS, above), limit)


@pytest.mark.parametrize('name, effort, words', [
    (('other',), (1.0,), ('joints',)),
    ((), (1.0,), ('joints',)),
    ((JOINT,), (), ('0 efforts',)),
    ((JOINT,), (1.0, 2.0), ('2 efforts',)),
    ((JOINT,), (math.nan,), ('not finite',)),
    ((JOINT,), (math.inf,), ('not finite',)),
    ((JOINT,), (-math.inf,), ('not finite',)),
], ids=['wrong joint', 'no joint', 'no effort', 'two efforts', 'nan', 'inf', '-inf'])
def test_malformed_commands_are_refused_with_the_reason(name: tuple[str, ...],
                                                        effort: tuple[float, ...],
                                                        words: tuple[str, ...]) -> None:
    msg = command_msg(STAMP_NS, 0.0)
    msg.name, msg.effort = list(name), list(effort)
    with pytest.raises(ValueError) as info:
        parse_command(msg)
    assert all(w in str(info.value) for w in words), str(info.value)
