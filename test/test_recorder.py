"""Tests of the MCAP bag writer and the recorder node, read back by three independent readers.

Recordings are decoded with ``mcap`` + ``mcap_ros2`` (the schema text), with ``rosbags``
(which also checks the schema text against the recorded RIHS01 type hash) and with rosbag2
itself (rosbag2_py's ``SequentialReader`` and ``ros2 bag info``: libmcap behind rosbag2's
storage plugin; last in each test, which skips there when rosbag2 is not installed and fails
under CI=true, see ``rosbag2_tools``), and a recording is compared, field by field, with the
bag ``rosbags``' own rosbag2 writer makes of the same topics.
Each ROS test uses its own Context and domain id; the recorder also runs as a separate process
to be killed or stopped.
"""

from __future__ import annotations

import contextlib
import functools
import os
import re
import shutil
import signal
import struct
import subprocess
import sys
import time
from pathlib import Path
from typing import Any, Callable, Iterator

import numpy as np
import pytest
import yaml

_VENV_SHARE = Path(sys.prefix, 'share', 'ament_index')
if 'AMENT_PREFIX_PATH' not in os.environ and _VENV_SHARE.is_dir():
    os.environ['AMENT_PREFIX_PATH'] = sys.prefix  # pip wheels leave it unset
os.environ.setdefault('ROS_AUTOMATIC_DISCOVERY_RANGE', 'LOCALHOST')

import rclpy  # noqa: E402
from builtin_interfaces.msg import Duration, Time  # noqa: E402
from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus, KeyValue  # noqa: E402
from mcap.exceptions import EndOfFile, McapError  # noqa: E402
from mcap.reader import make_reader, NonSeekingReader  # noqa: E402
from mcap.stream_reader import CRCValidationError  # noqa: E402
from mcap_ros2.decoder import DecoderFactory  # noqa: E402
from rclpy.context import Context  # noqa: E402
from rclpy.executors import SingleThreadedExecutor  # noqa: E402
from rclpy.parameter import Parameter  # noqa: E402
from rclpy.qos import QoSProfile  # noqa: E402
from rclpy.time import Time as RclpyTime  # noqa: E402
from rosbags.highlevel import AnyReader, AnyReaderError  # noqa: E402
from rosbags.interfaces import (  # noqa: E402
    Qos,
    QosDurability,
    QosHistory,
    QosLiveliness,
    QosReliability,
    QosTime,
)
from rosbags.rosbag2 import StoragePlugin, Writer as RosbagsWriter  # noqa: E402
from rosbags.typesys import get_typestore, Stores  # noqa: E402
from rosgraph_msgs.msg import Clock  # noqa: E402
from sensor_msgs.msg import JointState  # noqa: E402
from std_msgs.msg import String  # noqa: E402
from trajectory_msgs.msg import JointTrajectory, JointTrajectoryPoint  # noqa: E402

from rosbag2_tools import bag_info, read_with_rosbag2, rosbag2_metadata  # noqa: E402
from friction_control.recording.offered_qos import OfferedQos, qos_profiles_to_yaml  # noqa: E402
from friction_control.recording.salvage import salvage  # noqa: E402
from friction_control.recording.schemas import (  # noqa: E402
    MessageDefinitionSource,
    parse_msg_dependencies,
)
from friction_control.recording.writer import (  # noqa: E402
    BagWriter,
    METADATA_YAML_KEY,
    NO_START_NS,
    SequenceTracker,
)
from friction_control.nodes.recorder_node import (  # noqa: E402
    DEFAULT_TOPICS,
    reception_time_ns,
    RecorderNode,
)

pytestmark = pytest.mark.processes

REPO = Path(__file__).resolve().parents[1]
DELIMITER = '\n' + '=' * 80 + '\n'
MCAP_MAGIC = b'\x89MCAP0\r\n'
WAIT_S = 30.0  # upper bound for discovery and delivery, never an assertion on timing

JOINT_STATE = 'sensor_msgs/msg/JointState'
JOINT_TRAJECTORY = 'trajectory_msgs/msg/JointTrajectory'
JAZZY_TYPES = get_typestore(Stores.ROS2_JAZZY)


# ---------------------------------------------------------------------------------------------
# Helpers

def share_text(package: str, name: str) -> str:
    """Return an installed .msg file."""
    share = Path(os.environ['AMENT_PREFIX_PATH'].split(os.pathsep)[0], 'share')
    return (share / package / 'msg' / f'{name}.msg').read_text(encoding='utf-8')


def joint_state(index: int) -> JointState:
    """Return the encoder-like message number ``index`` (odd ones without velocity)."""
    msg = JointState()
    msg.header.stamp = Time(sec=1000 + index, nanosec=7 * index)
    msg.header.frame_id = 'stage_frame'
    msg.name = ['stage']
    msg.position = [0.5 * index]
    msg.velocity = [] if index % 2 else [-1.0 * index]
    msg.effort = [index + 0.25]
    return msg


def trajectory(index: int) -> JointTrajectory:
    """Return the reference-like message number ``index``."""
    msg = JointTrajectory()
    msg.header.stamp = Time(sec=2000 + index, nanosec=index)
    msg.joint_names = ['stage']
    msg.points = [JointTrajectoryPoint(
        positions=[1.0 * index], velocities=[2.0 * index], accelerations=[3.0 * index],
        time_from_start=Duration(sec=0, nanosec=1000 * index))]
    return msg


def to_cdr(message: Any) -> bytes:
    """Serialize an rclpy message to CDR with rosbags' own Jazzy types.

    ``rclpy.serialization.serialize_message`` from the pip wheels appends stray bytes after the
    CDR data (DDS delivers exact bytes), which rosbags rightly rejects, so it is not used here.
    """
    def convert(value: Any, type_name: str) -> Any:
        package, name = type_name.split('/')
        fields = {}
        for field, field_type in value.get_fields_and_field_types().items():
            item = getattr(value, field)
            if field_type == 'sequence<double>':
                fields[field] = np.array(item, dtype=np.float64)
            elif field_type.startswith('sequence<') and '/' in field_type:
                fields[field] = [convert(x, field_type[9:-1]) for x in item]
            elif '/' in field_type:
                fields[field] = convert(item, field_type)
            else:
                fields[field] = list(item) if field_type.startswith('sequence<') else item
        return JAZZY_TYPES.types[f'{package}/msg/{name}'](**fields)

    type_name = type(message).__module__.split('.')[0] + '/' + type(message).__name__
    return JAZZY_TYPES.serialize_cdr(
        convert(message, type_name), type_name.replace('/', '/msg/'))


def check_joint_state(decoded: Any, index: int) -> None:
    """Assert a decoded JointState (any library) is message ``index``."""
    expected = joint_state(index)
    assert decoded.header.stamp.sec == expected.header.stamp.sec
    assert decoded.header.stamp.nanosec == expected.header.stamp.nanosec
    assert decoded.header.frame_id == 'stage_frame'
    assert list(decoded.name) == ['stage']
    assert list(decoded.position) == list(expected.position)
    assert list(decoded.velocity) == list(expected.velocity)
    assert list(decoded.effort) == list(expected.effort)


def check_trajectory(decoded: Any, index: int) -> None:
    """Assert a decoded JointTrajectory (any library) is message ``index``."""
    assert decoded.header.stamp.sec == 2000 + index
    assert list(decoded.joint_names) == ['stage']
    assert len(decoded.points) == 1
    point = decoded.points[0]
    assert list(point.positions) == [1.0 * index]
    assert list(point.velocities) == [2.0 * index]
    assert list(point.accelerations) == [3.0 * index]
    assert point.time_from_start.nanosec == 1000 * index


def joint_state_index(decoded: Any) -> int:
    """Recover the message number from a decoded JointState."""
    return decoded.header.stamp.sec - 1000


def read_with_mcap(path: Path) -> dict[str, list[tuple[Any, Any, Any, Any]]]:
    """Decode a finished file with the seeking reader: topic -> [(schema, channel, msg, ros)]."""
    by_topic: dict[str, list[tuple[Any, Any, Any, Any]]] = {}
    with open(path, 'rb') as stream:
        reader = make_reader(stream, decoder_factories=[DecoderFactory()])
        for schema, channel, message, decoded in reader.iter_decoded_messages():
            by_topic.setdefault(channel.topic, []).append((schema, channel, message, decoded))
    return by_topic


def read_with_rosbags(path: Path) -> dict[str, list[tuple[str, int, Any]]]:
    """Decode a bag directory or bare .mcap with rosbags: topic -> [(type, log time, msg)]."""
    by_topic: dict[str, list[tuple[str, int, Any]]] = {}
    with AnyReader([path]) as reader:
        for connection, timestamp, raw in reader.messages():
            by_topic.setdefault(connection.topic, []).append(
                (connection.msgtype, timestamp, reader.deserialize(raw, connection.msgtype)))
    return by_topic


TORN_FILE_ERRORS = (EndOfFile, struct.error)
"""What the streaming reader raises where a file was cut (a record, or its length or opcode,
short of bytes): found by cutting a recorded file at every byte offset. Anything else (a CRC
mismatch, a record the reader cannot parse) is a broken file, and fails the test."""


def read_prefix(path: Path) -> list[tuple[str, Any]]:
    """Stream an unfinished file with NonSeekingReader up to the cut: [(topic, decoded)]."""
    decoded_messages: list[tuple[str, Any]] = []
    if not path.exists():
        return decoded_messages
    with open(path, 'rb') as stream:
        reader = NonSeekingReader(stream, validate_crcs=True,
                                  decoder_factories=[DecoderFactory()])
        try:
            for _, channel, _, decoded in reader.iter_decoded_messages(log_time_order=False):
                decoded_messages.append((channel.topic, decoded))
        except TORN_FILE_ERRORS:
            pass  # the readable prefix ends where the file was cut
    return decoded_messages


def metadata_records(path: Path) -> list[dict[str, Any]]:
    """Parse every ``rosbag2`` metadata record of a file, in file order."""
    with open(path, 'rb') as stream:
        records = [record for record in NonSeekingReader(stream).iter_metadata()
                   if record.name == 'rosbag2']
    return [yaml.safe_load(record.metadata['serialized_metadata']) for record in records]


@contextlib.contextmanager
def ros_domain(domain_id: int) -> Iterator[Context]:
    """Yield an initialized Context on the given domain."""
    context = Context()
    rclpy.init(context=context, domain_id=domain_id)
    try:
        yield context
    finally:
        rclpy.try_shutdown(context=context)


def spin_until(executor: SingleThreadedExecutor, done: Callable[[], bool],
               timeout_s: float = WAIT_S) -> bool:
    """Spin until ``done()`` or the safety bound; return ``done()``."""
    deadline = time.monotonic() + timeout_s
    while not done() and time.monotonic() < deadline:
        executor.spin_once(timeout_sec=0.02)
    return done()


@contextlib.contextmanager
def recorder_process(tmp_path: Path, domain_id: int, *parameters: str
                     ) -> Iterator[subprocess.Popen]:
    """Run ``python -m friction_control.nodes.recorder_node`` with parameters on ``domain_id``
    (the test's locked one, conftest's ``domain_id``); kill on exit."""
    env = dict(os.environ)
    env['ROS_DOMAIN_ID'] = str(domain_id)
    env['PYTHONPATH'] = os.pathsep.join(
        [str(REPO)] + ([env['PYTHONPATH']] if env.get('PYTHONPATH') else []))
    command = [sys.executable, '-m', 'friction_control.nodes.recorder_node', '--ros-args']
    for parameter in parameters:
        command += ['-p', parameter]
    with open(tmp_path / 'recorder.log', 'wb') as log:
        process = subprocess.Popen(command, cwd=tmp_path, env=env, stdout=log,
                                   stderr=subprocess.STDOUT)
    try:
        yield process
    finally:
        if process.poll() is None:
            process.kill()
        process.wait(timeout=WAIT_S)


class Talker:
    """In-process publishers of the package's message types."""

    def __init__(self, context: Context, topics: dict[str, type],
                 executor: SingleThreadedExecutor | None = None) -> None:
        """Create a node with one reliable, depth-100 publisher per topic.

        :param executor: Shared executor (e.g. with an in-process recorder); default: its own.
        """
        self.node = rclpy.create_node('talker', context=context)
        self.publishers = {topic: self.node.create_publisher(msg_type, topic, 100)
                           for topic, msg_type in topics.items()}
        self._own_executor = executor is None
        self.executor = executor or SingleThreadedExecutor(context=context)
        self.executor.add_node(self.node)

    def wait_for_subscribers(self, *topics: str, count: int = 1) -> None:
        """Spin until every given topic has ``count`` matched subscriptions."""
        assert spin_until(self.executor, lambda: all(
            self.publishers[t].get_subscription_count() >= count for t in topics)), topics

    def publish(self, topic: str, message: Any) -> None:
        """Publish and give the executor a turn."""
        self.publishers[topic].publish(message)
        self.executor.spin_once(timeout_sec=0.0)

    def close(self) -> None:
        """Destroy the node (and shut down its own executor)."""
        self.executor.remove_node(self.node)
        if self._own_executor:
            self.executor.shutdown()
        self.node.destroy_node()


class FrozenClock:
    """A node clock (no sim time) that reads one fixed time: a callback run arbitrarily late."""

    ros_time_is_active = False

    def __init__(self, nanoseconds: int) -> None:
        self._now = RclpyTime(nanoseconds=nanoseconds)

    def now(self) -> RclpyTime:
        return self._now


@contextlib.contextmanager
def recorder_and_talker(recorder: RecorderNode, topics: dict[str, type]
                        ) -> Iterator[tuple[SingleThreadedExecutor, Talker]]:
    """The in-process ``recorder`` and a :class:`Talker` of ``topics`` on one executor.

    Leaving the block normally destroys the recorder, which finishes its bag (read it after
    the block); the talker and the executor are closed in any case.
    """
    executor = SingleThreadedExecutor(context=recorder.context)
    executor.add_node(recorder)
    talker = Talker(recorder.context, topics, executor)
    try:
        yield executor, talker
        recorder.destroy_node()
    finally:
        talker.close()
        executor.shutdown()


def publish_encoder_samples(talker: Talker, executor: SingleThreadedExecutor,
                            recorder: RecorderNode, count: int) -> bool:
    """Publish samples 0 .. ``count`` - 1 on /encoder and spin (bounded) until the recorder
    has counted them all; whether it has."""
    for index in range(count):
        talker.publish('/encoder', joint_state(index))
    return spin_until(executor, lambda: '/encoder' in recorder.stats()
                      and recorder.stats()['/encoder'].message_count == count)


def rosbags_qos(info: Any) -> Qos:
    """One publisher's discovered QoS (a ``TopicEndpointInfo``) as rosbags' writer takes it."""
    profile = info.qos_profile

    def duration(value: Any) -> QosTime:
        return QosTime(*divmod(value.nanoseconds, 10 ** 9))

    return Qos(QosHistory[profile.history.name], profile.depth,
               QosReliability[profile.reliability.name], QosDurability[profile.durability.name],
               duration(profile.deadline), duration(profile.lifespan),
               QosLiveliness[profile.liveliness.name],
               duration(profile.liveliness_lease_duration),
               profile.avoid_ros_namespace_conventions)


MSG_PRIMITIVES = frozenset({
    'bool', 'byte', 'char', 'float32', 'float64', 'int8', 'uint8', 'int16', 'uint16', 'int32',
    'uint32', 'int64', 'uint64', 'string', 'wstring'})


def schema_definitions(text: str, root: str) -> dict[str, list[str]]:
    """A ``ros2msg`` schema's definitions by type, in file order: every field or constant with
    comments and spacing dropped and its type package-qualified (``Foo`` -> ``pkg/Foo``), so two
    writers' texts compare by what they define.

    :param root: The schema's type, ``pkg/msg/Type``.
    """
    definitions: dict[str, list[str]] = {}
    for index, section in enumerate(text.split('=' * 80 + '\n')):
        lines = section.split('\n')
        if index == 0:
            name = root.replace('/msg/', '/')
        else:
            assert lines[0].startswith('MSG: '), lines[0]
            name = lines.pop(0)[len('MSG: '):]
        fields = []
        for line in lines:
            words = line.split('#')[0].split()
            if not words:
                continue
            base = re.match(r'[A-Za-z0-9_/]+', words[0]).group(0)
            if base not in MSG_PRIMITIVES and '/' not in base:
                words[0] = name.split('/')[0] + '/' + words[0]
            fields.append(' '.join(words))
        assert name not in definitions, f'{name} defined twice'
        definitions[name] = fields
    return definitions


def yaml_shape(value: Any) -> Any:
    """The structure of parsed YAML: mappings by key, lists item by item, scalars by kind."""
    if isinstance(value, dict):
        return {key: yaml_shape(item) for key, item in value.items()}
    if isinstance(value, list):
        return [yaml_shape(item) for item in value]
    return type(value).__name__


def topics_by_name(bag_metadata: dict[str, Any]) -> dict[str, Any]:
    """A bag metadata map with ``topics_with_message_count`` keyed by topic name (the two
    writers list the topics in different orders; rosbag2 reads them into a list either way)."""
    keyed = dict(bag_metadata)
    keyed['topics_with_message_count'] = {
        entry['topic_metadata']['name']: entry
        for entry in bag_metadata['topics_with_message_count']}
    return keyed


# ---------------------------------------------------------------------------------------------
# Schemas, QoS strings and gap detection (no ROS graph)

def test_schema_text_is_rosbag2s_for_joint_state():
    definition = MessageDefinitionSource().definition(JOINT_STATE)
    expected = (share_text('sensor_msgs', 'JointState')
                + DELIMITER + 'MSG: std_msgs/Header\n' + share_text('std_msgs', 'Header')
                + DELIMITER + 'MSG: builtin_interfaces/Time\n'
                + share_text('builtin_interfaces', 'Time'))
    assert definition.encoding == 'ros2msg'
    assert definition.text == expected


def test_schema_text_is_rosbag2s_for_joint_trajectory():
    # Dependencies in std::set order: std_msgs/Header < trajectory_msgs/JointTrajectoryPoint,
    # each followed depth-first by its own (Time, Duration).
    definition = MessageDefinitionSource().definition(JOINT_TRAJECTORY)
    expected = (share_text('trajectory_msgs', 'JointTrajectory')
                + DELIMITER + 'MSG: std_msgs/Header\n' + share_text('std_msgs', 'Header')
                + DELIMITER + 'MSG: builtin_interfaces/Time\n'
                + share_text('builtin_interfaces', 'Time')
                + DELIMITER + 'MSG: trajectory_msgs/JointTrajectoryPoint\n'
                + share_text('trajectory_msgs', 'JointTrajectoryPoint')
                + DELIMITER + 'MSG: builtin_interfaces/Duration\n'
                + share_text('builtin_interfaces', 'Duration'))
    assert definition.text == expected


def test_schema_text_dedups_sorts_and_keeps_delimiter_newline(tmp_path):
    files = {
        'demo_msgs/Outer': '# Inner is not a field here\nother_msgs/Zeta z\nInner[3] inners\n'
                           'other_msgs/Alpha alpha\nstring<=8 name\nuint8 K=1',  # no final \n
        'demo_msgs/Inner': 'other_msgs/Alpha a\nint32 k\n',
        'other_msgs/Alpha': 'float64 v',
        'other_msgs/Zeta': 'string s\n',
    }
    for name, text in files.items():
        package, message = name.split('/')
        (tmp_path / 'share' / package / 'msg').mkdir(parents=True, exist_ok=True)
        (tmp_path / 'share' / package / 'msg' / f'{message}.msg').write_text(text)
    source = MessageDefinitionSource([tmp_path])
    assert parse_msg_dependencies(files['demo_msgs/Outer'], 'demo_msgs') == [
        'demo_msgs/Inner', 'other_msgs/Alpha', 'other_msgs/Zeta']
    definition = source.definition('demo_msgs/msg/Outer')
    assert definition.text == (
        files['demo_msgs/Outer']
        + DELIMITER + 'MSG: demo_msgs/Inner\n' + files['demo_msgs/Inner']
        + DELIMITER + 'MSG: other_msgs/Alpha\n' + files['other_msgs/Alpha']
        + DELIMITER + 'MSG: other_msgs/Zeta\n' + files['other_msgs/Zeta'])
    assert source.type_hash('demo_msgs/msg/Outer') == ''  # no .json installed
    assert source.definition('demo_msgs/msg/Missing').encoding == ''


def test_type_hash_comes_from_the_installed_json():
    type_hash = MessageDefinitionSource().type_hash(JOINT_STATE)
    assert type_hash.startswith('RIHS01_') and len(type_hash) == 7 + 64


def test_qos_yaml_is_rosbag2s_block_list():
    text = qos_profiles_to_yaml([OfferedQos(history='keep_last', depth=100)])
    assert text.splitlines() == [
        '- history: keep_last', '  depth: 100', '  reliability: reliable',
        '  durability: volatile', '  deadline:', '    sec: 9223372036', '    nsec: 854775807',
        '  lifespan:', '    sec: 9223372036', '    nsec: 854775807', '  liveliness: automatic',
        '  liveliness_lease_duration:', '    sec: 9223372036', '    nsec: 854775807',
        '  avoid_ros_namespace_conventions: false']
    assert qos_profiles_to_yaml([]) == '[]'


def test_sequence_tracker_counts_gaps_per_publisher():
    single = SequenceTracker()
    assert [single.observe(n) for n in (3, 4, 7, 8, 10)] == [0, 0, 2, 0, 1]
    assert (single.missing, single.gap_events, single.publishers) == (3, 2, 1)
    two = SequenceTracker()  # two publishers interleaved, the second started later
    for number in (5, 1, 6, 2, 7, 3, 8, 4):
        assert two.observe(number) == 0
    assert (two.missing, two.publishers) == (0, 2)
    assert two.observe(11) == 2  # continues the stream at 8
    assert two.observe(None) == 0 and two.observe(2 ** 64 - 1) == 0
    assert two.missing == 2


def test_reception_time_is_the_message_infos_received_timestamp():
    info = {'source_timestamp': 5, 'received_timestamp': 7, 'publication_sequence_number': 1}
    assert reception_time_ns(info) == 7
    assert reception_time_ns({'source_timestamp': 5, 'received_timestamp': 0}) is None
    assert reception_time_ns({}) is None  # a middleware without reception times


# ---------------------------------------------------------------------------------------------
# BagWriter read back by both libraries

@pytest.mark.parametrize('compression', ['none', 'zstd'])
def test_writer_bag_directory_is_read_by_mcap_and_rosbags(tmp_path, compression):
    bag = tmp_path / 'run1'
    qos = [OfferedQos(history='keep_last', depth=100)]
    writer = BagWriter(bag, compression=compression, chunk_size=2000)
    writer.add_topic('/encoder', JOINT_STATE, offered_qos_profiles=qos)
    writer.add_topic('/reference', JOINT_TRAJECTORY, offered_qos_profiles=qos, type_hash='')
    writer.add_topic('/encoder', JOINT_STATE)  # repeated: no second channel
    with pytest.raises(ValueError):
        writer.add_topic('/encoder', JOINT_TRAJECTORY)
    for index in range(40):
        writer.write('/encoder', to_cdr(joint_state(index)),
                     log_time_ns=10_000 + 10 * index, publish_time_ns=9_000 + 10 * index,
                     publication_sequence_number=index + 1 + (index >= 30))
        if index % 4 == 0:
            writer.write('/reference', to_cdr(trajectory(index // 4)),
                         log_time_ns=10_000 + 10 * index + 5, publish_time_ns=1)
    writer.close()
    writer.close()  # idempotent
    mcap_file = bag / 'run1_0.mcap'
    assert writer.mcap_path == mcap_file and writer.bag_directory == bag
    stats = writer.stats()
    assert stats['/encoder'].message_count == 40 and stats['/encoder'].missing == 1
    assert stats['/reference'].message_count == 10 and stats['/reference'].missing == 0

    info = yaml.safe_load((bag / 'metadata.yaml').read_text())['rosbag2_bagfile_information']
    assert info['version'] == 9 and info['storage_identifier'] == 'mcap'
    assert info['message_count'] == 50 and info['relative_file_paths'] == ['run1_0.mcap']
    assert info['starting_time']['nanoseconds_since_epoch'] == 10_000
    assert info['duration']['nanoseconds'] == 390
    counts = {t['topic_metadata']['name']: t['message_count']
              for t in info['topics_with_message_count']}
    assert counts == {'/encoder': 40, '/reference': 10}
    encoder_meta = info['topics_with_message_count'][0]['topic_metadata']
    assert encoder_meta['offered_qos_profiles'] == [qos[0].to_dict()]
    assert encoder_meta['type_description_hash'].startswith('RIHS01_')
    assert info['files'][0]['message_count'] == 50

    with open(mcap_file, 'rb') as stream:
        reader = make_reader(stream)
        assert reader.get_header().profile == 'ros2'
        summary = reader.get_summary()
    assert summary.statistics.message_count == 50
    assert len(summary.chunk_indexes) > 1
    assert {c.compression for c in summary.chunk_indexes} == {
        '' if compression == 'none' else 'zstd'}
    assert all(c.message_index_offsets for c in summary.chunk_indexes)
    assert sorted(s.name for s in summary.schemas.values()) == [JOINT_STATE, JOINT_TRAJECTORY]
    assert {s.encoding for s in summary.schemas.values()} == {'ros2msg'}
    for channel in summary.channels.values():
        assert channel.message_encoding == 'cdr'
        assert set(channel.metadata) == {'offered_qos_profiles', 'topic_type_hash'}
        assert channel.metadata['offered_qos_profiles'] == qos_profiles_to_yaml(qos)
    hashes = {c.topic: c.metadata['topic_type_hash'] for c in summary.channels.values()}
    assert hashes == {'/encoder': MessageDefinitionSource().type_hash(JOINT_STATE),
                      '/reference': ''}

    records = metadata_records(mcap_file)
    assert len(records) == 2  # at open and at close
    assert records[0]['message_count'] == 0  # the map itself, as rosbag2's decoder reads it
    assert records[0]['starting_time']['nanoseconds_since_epoch'] == NO_START_NS
    assert records[-1] == info  # metadata.yaml nests the same map, the record does not

    by_topic = read_with_mcap(mcap_file)
    assert len(by_topic['/encoder']) == 40 and len(by_topic['/reference']) == 10
    for index, (_, _, message, decoded) in enumerate(by_topic['/encoder']):
        check_joint_state(decoded, index)
        assert (message.log_time, message.publish_time, message.sequence) == (
            10_000 + 10 * index, 9_000 + 10 * index, 0)
    for index, (_, _, _, decoded) in enumerate(by_topic['/reference']):
        check_trajectory(decoded, index)

    for path in (bag, mcap_file):  # rosbags: bag directory and bare file
        by_topic = read_with_rosbags(path)
        assert [m[0] for m in by_topic['/encoder']] == [JOINT_STATE] * 40
        assert [m[0] for m in by_topic['/reference']] == [JOINT_TRAJECTORY] * 10
        for index, (_, timestamp, decoded) in enumerate(by_topic['/encoder']):
            check_joint_state(decoded, index)
            assert timestamp == 10_000 + 10 * index
        for index, (_, _, decoded) in enumerate(by_topic['/reference']):
            check_trajectory(decoded, index)

    written = {t: [(m[2].log_time, m[2].data) for m in ms]
               for t, ms in read_with_mcap(mcap_file).items()}
    for path in (bag, mcap_file):  # rosbag2: bag directory and bare file
        assert read_with_rosbag2(path, 'the mcap and rosbags checks') == written
        # rosbag2's own decoder took the file's rosbag2 record (bare file) or metadata.yaml.
        metadata = rosbag2_metadata(path)
        assert (metadata.version, metadata.message_count) == (9, 50)
        assert {t.topic_metadata.name: (t.topic_metadata.type, t.message_count,
                                        t.topic_metadata.type_description_hash)
                for t in metadata.topics_with_message_count} == {
            '/encoder': (JOINT_STATE, 40, hashes['/encoder']),
            '/reference': (JOINT_TRAJECTORY, 10, '')}


def test_writer_refuses_to_overwrite_and_salvage_finishes_a_cut_file(tmp_path):
    path = tmp_path / 'cut.mcap'
    writer = BagWriter(path, flush_period_s=None, chunk_size=10 ** 9)
    writer.add_topic('/encoder', JOINT_STATE)
    for index in range(10):
        writer.write('/encoder', to_cdr(joint_state(index)),
                     log_time_ns=index + 1, publish_time_ns=index + 1)
    writer.flush()
    flushed_size = path.stat().st_size
    for index in range(10, 15):
        writer.write('/encoder', to_cdr(joint_state(index)),
                     log_time_ns=index + 1, publish_time_ns=index + 1)
    writer.close()
    with pytest.raises(FileExistsError):
        BagWriter(path)
    # Simulate a crash in the middle of writing the second chunk.
    data = path.read_bytes()
    cut = tmp_path / 'crashed.mcap'
    cut.write_bytes(data[:flushed_size + 40])
    assert [joint_state_index(m) for _, m in read_prefix(cut)] == list(range(10))
    report = salvage(cut)
    assert report.message_count == 10 and not report.was_finished
    assert report.bytes_dropped == 40 and report.output == cut
    assert [joint_state_index(m[3]) for m in read_with_mcap(cut)['/encoder']] == list(range(10))
    assert len(read_with_rosbags(cut)['/encoder']) == 10
    assert metadata_records(cut)[-1]['message_count'] == 10


def test_read_prefix_ends_at_any_cut_but_never_hides_a_broken_file(tmp_path):
    """The tests' reader of unfinished files: cut anywhere, it gives the messages of the
    complete chunks before the cut, in order; a file whose bytes are wrong rather than missing
    (here one byte of a message changed, so its chunk's CRC fails) raises instead of passing
    for a shorter recording."""
    path = tmp_path / 'chunks.mcap'
    writer = BagWriter(path, flush_period_s=None, chunk_size=10 ** 9)
    writer.add_topic('/encoder', JOINT_STATE)
    for index in range(12):
        writer.write('/encoder', to_cdr(joint_state(index)), log_time_ns=index + 1,
                     publish_time_ns=index + 1)
        if index % 4 == 3:
            writer.flush()  # a chunk of four messages
    writer.close()
    data = path.read_bytes()
    cut = tmp_path / 'cut.mcap'
    seen = 0
    for size in range(0, len(data), 5):
        cut.write_bytes(data[:size])
        prefix = [joint_state_index(m) for _, m in read_prefix(cut)]
        assert prefix == list(range(len(prefix))) and len(prefix) % 4 == 0, (size, prefix)
        assert len(prefix) >= seen, size  # a longer cut never reads fewer
        seen = len(prefix)
    assert seen == 12
    position = data.index(b'stage_frame')
    path.write_bytes(data[:position] + b'X' + data[position + 1:])
    with pytest.raises(CRCValidationError, match='crc validation failed in Chunk'):
        read_prefix(path)


def test_salvage_stops_at_a_chunk_whose_bytes_are_wrong(tmp_path):
    """A killed recorder's file whose second chunk is corrupt (one byte changed, so its CRC
    fails) rather than cut: salvage keeps the chunk before it and copies nothing from the
    corrupt chunk on, never a message with a wrong byte in it."""
    path = tmp_path / 'corrupt.mcap'
    writer = BagWriter(path, flush_period_s=None, chunk_size=10 ** 9)
    writer.add_topic('/encoder', JOINT_STATE)
    ends = []
    for index in range(12):
        writer.write('/encoder', to_cdr(joint_state(index)), log_time_ns=index + 1,
                     publish_time_ns=index + 1)
        if index % 4 == 3:
            writer.flush()  # a chunk of four messages
            ends.append(path.stat().st_size)
    writer.close()
    data = path.read_bytes()[:ends[-1]]  # killed before the summary: unfinished
    position = data.index(b'stage_frame', ends[0])  # inside the second chunk
    corrupt = tmp_path / 'killed.mcap'
    corrupt.write_bytes(data[:position] + b'X' + data[position + 1:])
    report = salvage(corrupt)
    assert report.message_count == 4 and not report.was_finished
    assert report.bytes_dropped == len(data) - ends[0]
    assert [joint_state_index(m[3]) for m in read_with_mcap(corrupt)['/encoder']] == [0, 1, 2, 3]


def test_salvage_rewrites_a_cut_bag_directory_in_place(tmp_path):
    bag = tmp_path / 'dirbag'
    writer = BagWriter(bag, compression='zstd', flush_period_s=None)
    writer.add_topic('/reference', JOINT_TRAJECTORY)
    writer.add_metadata('operator', {'note': 'kept'})
    for index in range(6):
        writer.write('/reference', to_cdr(trajectory(index)), log_time_ns=100 + index,
                     publish_time_ns=50 + index)
    writer.flush()
    writer.write('/reference', to_cdr(trajectory(6)), log_time_ns=106, publish_time_ns=56)
    mcap_file = writer.mcap_path
    cut_at = mcap_file.stat().st_size
    writer.close()
    mcap_file.write_bytes(mcap_file.read_bytes()[:cut_at + 3])  # a torn record after the cut
    with pytest.raises(AnyReaderError, match='File end magic is invalid'):
        read_with_rosbags(bag)
    report = salvage(bag)
    assert (report.output, report.message_count, report.topics) == (bag, 6, {'/reference': 6})
    assert sorted(p.name for p in bag.iterdir()) == ['dirbag_0.mcap', 'metadata.yaml']
    assert not (tmp_path / 'dirbag.salvage-tmp').exists()
    info = yaml.safe_load((bag / 'metadata.yaml').read_text())['rosbag2_bagfile_information']
    assert info['message_count'] == 6 and info['relative_file_paths'] == ['dirbag_0.mcap']
    for index, (msgtype, timestamp, decoded) in enumerate(read_with_rosbags(bag)['/reference']):
        assert (msgtype, timestamp) == (JOINT_TRAJECTORY, 100 + index)
        check_trajectory(decoded, index)
    with open(mcap_file, 'rb') as stream:
        reader = make_reader(stream)
        summary = reader.get_summary()
        operator = [m.metadata for m in reader.iter_metadata() if m.name == 'operator']
    assert {c.compression for c in summary.chunk_indexes} == {'zstd'}
    assert operator == [{'note': 'kept'}]


def test_metadata_yaml_of_a_crashed_bag_directory_tells_what_its_file_holds(tmp_path):
    """metadata.yaml is replaced at every flush, never ahead of the file: a recorder killed
    mid-recording leaves one that describes the flushed file. (It was written at open and at
    close only, and a crashed bag claimed 0 messages and no topics until salvage() ran.)"""
    now = [0.0]
    bag = tmp_path / 'live'
    writer = BagWriter(bag, flush_period_s=1.0, monotonic=lambda: now[0])

    def info(directory: Path) -> dict[str, Any]:
        text = (directory / 'metadata.yaml').read_text()
        return yaml.safe_load(text)[METADATA_YAML_KEY]

    assert info(bag)['message_count'] == 0 and info(bag)['topics_with_message_count'] == []
    writer.add_topic('/encoder', JOINT_STATE)
    writer.add_topic('/reference', JOINT_TRAJECTORY)
    for index in range(5):
        writer.write('/encoder', to_cdr(joint_state(index)), log_time_ns=1000 + index,
                     publish_time_ns=index)
    assert info(bag)['message_count'] == 0  # nothing flushed yet: it does not run ahead
    now[0] = 1.0  # the flush period has passed: this write flushes
    writer.write('/reference', to_cdr(trajectory(0)), log_time_ns=1005, publish_time_ns=5)
    for index in range(5, 8):  # buffered when the recorder is killed
        writer.write('/encoder', to_cdr(joint_state(index)), log_time_ns=1001 + index,
                     publish_time_ns=index)
    crashed = tmp_path / 'crashed'
    shutil.copytree(bag, crashed)  # what SIGKILL would leave now

    expected = {'/encoder': 5, '/reference': 1}
    left = info(crashed)
    assert left['message_count'] == 6 == left['files'][0]['message_count']
    assert {t['topic_metadata']['name']: t['message_count']
            for t in left['topics_with_message_count']} == expected
    assert left['starting_time']['nanoseconds_since_epoch'] == 1000
    assert left['duration']['nanoseconds'] == 5
    assert left['relative_file_paths'] == ['live_0.mcap']
    prefix = read_prefix(crashed / 'live_0.mcap')
    assert len(prefix) == 6  # exactly what metadata.yaml says the file holds
    assert not (crashed / 'metadata.yaml.tmp').exists()  # replaced by renaming

    (crashed / 'metadata.yaml.tmp').write_text('rosbag2_bagfile_info')  # killed mid-replace
    report = salvage(crashed)  # still needed: it makes the MCAP file itself finished
    assert (report.message_count, report.topics) == (6, expected)
    assert info(crashed)['message_count'] == 6
    assert sorted(p.name for p in crashed.iterdir()) == ['live_0.mcap', 'metadata.yaml']
    assert {t: len(m) for t, m in read_with_rosbags(crashed).items()} == expected

    writer.close()
    assert info(bag)['message_count'] == 9


# ---------------------------------------------------------------------------------------------
# The recorder node, in process

def test_recorder_rejects_invalid_parameters(tmp_path, domain_id):
    with ros_domain(domain_id) as context:
        with pytest.raises(ValueError, match=r"compression: must be one of \['none', 'zstd'\], "
                                             r"got 'lz4'"):
            RecorderNode(context=context, parameter_overrides=[
                Parameter('output', value=str(tmp_path / 'a.mcap')),
                Parameter('compression', value='lz4')])
        with pytest.raises(ValueError, match=r'flush_period_s: must be >= 0\.01, got 0\.0'):
            RecorderNode(context=context, parameter_overrides=[
                Parameter('output', value=str(tmp_path / 'b.mcap')),
                Parameter('flush_period_s', value=0.0)])
        recorder = RecorderNode(context=context, parameter_overrides=[
            Parameter('output', value=str(tmp_path / 'c.mcap'))])
        try:
            result = recorder.set_parameters([Parameter('compression', value='zstd')])[0]
            assert not result.successful  # read-only
            # As rosbag2: nothing is subscribed before a publisher shows (its QoS decides).
            assert recorder.subscribed_topics == []
        finally:
            recorder.destroy_node()
    assert not (tmp_path / 'a.mcap').exists() and not (tmp_path / 'b.mcap').exists()


def test_recorder_without_output_writes_a_dated_bag_directory_in_the_working_directory(
        tmp_path, domain_id, monkeypatch):
    """``output`` empty (the default): a bag directory friction_control_<date-time> in the
    working directory, named as rosbag2 names its default (local time, when it opened), with
    <name>_0.mcap and metadata.yaml, and what was published in it."""
    monkeypatch.chdir(tmp_path)
    with ros_domain(domain_id) as context:
        opened = time.time()
        recorder = RecorderNode(context=context,
                                parameter_overrides=[Parameter('topics', value=['/encoder'])])
        after = time.time()
        with recorder_and_talker(recorder, {'/encoder': JointState}) as (executor, talker):
            talker.wait_for_subscribers('/encoder')
            assert publish_encoder_samples(talker, executor, recorder, 3)
    (bag,) = tmp_path.iterdir()
    assert re.fullmatch(r'friction_control_\d{4}_\d\d_\d\d-\d\d_\d\d_\d\d', bag.name), bag.name
    named = time.mktime(time.strptime(bag.name, 'friction_control_%Y_%m_%d-%H_%M_%S'))
    assert int(opened) <= named <= after, (bag.name, opened, after)
    assert sorted(p.name for p in bag.iterdir()) == [f'{bag.name}_0.mcap', 'metadata.yaml']
    assert [joint_state_index(m[2]) for m in read_with_rosbags(bag)['/encoder']] == [0, 1, 2]


def test_recorder_records_every_message_of_late_publishers(tmp_path, domain_id):
    bag = tmp_path / 'bag'
    with ros_domain(domain_id) as context:
        recorder = RecorderNode(context=context, parameter_overrides=[
            Parameter('output', value=str(bag)),
            Parameter('topics', value=DEFAULT_TOPICS + ['/extra']),
            Parameter('flush_period_s', value=0.5),
        ])
        executor = SingleThreadedExecutor(context=context)
        executor.add_node(recorder)
        # Topics are subscribed once a publisher shows, with QoS matching it.
        assert '/encoder' not in recorder.subscribed_topics
        assert '/extra' not in recorder.subscribed_topics
        for _ in range(10):
            executor.spin_once(timeout_sec=0.01)
        talker = Talker(context, {'/encoder': JointState, '/reference': JointTrajectory,
                                  '/clock': Clock, '/extra': String}, executor)
        try:
            talker.wait_for_subscribers('/encoder', '/reference', '/clock', '/extra')
            for index in range(60):
                talker.publish('/encoder', joint_state(index))
                if index % 3 == 0:
                    talker.publish('/reference', trajectory(index // 3))
                if index % 6 == 0:
                    talker.publish('/clock', Clock(clock=Time(sec=100 + index)))
                if index % 12 == 0:
                    talker.publish('/extra', String(data=f'extra {index}'))
            expected = {'/encoder': 60, '/reference': 20, '/clock': 10, '/extra': 5}
            assert spin_until(executor, lambda: {
                t: s.message_count for t, s in recorder.stats().items()} == expected)
            stats = recorder.stats()
            assert all(s.missing == 0 and s.publishers == 1 for s in stats.values())
            recorder.destroy_node()
        finally:
            talker.close()
            executor.shutdown()

    by_topic = read_with_mcap(bag / 'bag_0.mcap')
    assert {t: len(m) for t, m in by_topic.items()} == expected
    for index, (schema, channel, message, decoded) in enumerate(by_topic['/encoder']):
        check_joint_state(decoded, index)
        assert schema.name == JOINT_STATE
        assert 0 < message.publish_time <= message.log_time
    for index, (_, _, _, decoded) in enumerate(by_topic['/reference']):
        check_trajectory(decoded, index)
    assert [m[3].clock.sec for m in by_topic['/clock']] == [100 + 6 * i for i in range(10)]
    assert [m[3].data for m in by_topic['/extra']] == [f'extra {12 * i}' for i in range(5)]
    channel = by_topic['/encoder'][0][1]
    offered = yaml.safe_load(channel.metadata['offered_qos_profiles'])
    assert len(offered) == 1
    assert (offered[0]['reliability'], offered[0]['durability']) == ('reliable', 'volatile')
    assert list(offered[0]) == list(OfferedQos().to_dict())
    assert channel.metadata['topic_type_hash'] == MessageDefinitionSource().type_hash(JOINT_STATE)

    rosbags_topics = read_with_rosbags(bag)
    assert {t: len(m) for t, m in rosbags_topics.items()} == expected
    assert rosbags_topics['/extra'][0][0] == 'std_msgs/msg/String'
    for index, (msgtype, _, decoded) in enumerate(rosbags_topics['/encoder']):
        assert msgtype == JOINT_STATE
        check_joint_state(decoded, index)


def test_recorder_holds_first_messages_until_publishers_show_or_timeout(tmp_path, domain_id):
    path = tmp_path / 'held.mcap'
    with ros_domain(domain_id) as context:
        recorder = RecorderNode(context=context, parameter_overrides=[
            Parameter('output', value=str(path)), Parameter('topics', value=['/encoder'])])
        with recorder_and_talker(recorder, {'/encoder': JointState}) as (executor, talker):
            talker.wait_for_subscribers('/encoder')
            # As if ROS discovery information lagged behind DDS matching for good.
            recorder.get_publishers_info_by_topic = lambda topic: []
            assert publish_encoder_samples(talker, executor, recorder, 8)
    messages = read_with_mcap(path)['/encoder']
    assert [joint_state_index(m[3]) for m in messages] == list(range(8))
    assert messages[0][1].metadata == {
        'offered_qos_profiles': '[]',
        'topic_type_hash': MessageDefinitionSource().type_hash(JOINT_STATE)}
    assert len(read_with_rosbags(path)['/encoder']) == 8


def test_recorder_log_time_is_sim_time_under_use_sim_time(tmp_path, domain_id):
    path = tmp_path / 'sim.mcap'
    sim_ns = 42 * 10 ** 9 + 5
    with ros_domain(domain_id) as context:
        recorder = RecorderNode(context=context, parameter_overrides=[
            Parameter('output', value=str(path)),
            Parameter('topics', value=['/clock', '/encoder']),
            Parameter('use_sim_time', value=True),
        ])
        with recorder_and_talker(recorder, {'/clock': Clock, '/encoder': JointState}) as (
                executor, talker):
            talker.wait_for_subscribers('/clock', '/encoder')
            clock = Clock(clock=Time(sec=42, nanosec=5))
            assert spin_until(executor, lambda: (
                talker.publish('/clock', clock)
                or recorder.get_clock().now().nanoseconds == sim_ns))
            assert publish_encoder_samples(talker, executor, recorder, 5)
    encoder = read_with_mcap(path)['/encoder']
    assert [m[2].log_time for m in encoder] == [sim_ns] * 5
    assert all(m[2].publish_time > sim_ns * 10 for m in encoder)  # wall-clock source stamps


def test_recorder_log_time_is_the_dds_reception_time(tmp_path, domain_id):
    """Without sim time the log time is when DDS received the message (rosbag2 takes the
    message info's received_timestamp), not the node clock read in the callback: here that
    clock is frozen at 1 s after the epoch, as if every callback had run arbitrarily late."""
    path = tmp_path / 'received.mcap'
    frozen_ns = 10 ** 9
    with ros_domain(domain_id) as context:
        recorder = RecorderNode(context=context, parameter_overrides=[
            Parameter('output', value=str(path)), Parameter('topics', value=['/encoder'])])
        with recorder_and_talker(recorder, {'/encoder': JointState}) as (executor, talker):
            talker.wait_for_subscribers('/encoder')
            recorder.get_clock = lambda: FrozenClock(frozen_ns)
            before_ns = time.time_ns()
            assert publish_encoder_samples(talker, executor, recorder, 5)
            after_ns = time.time_ns()
    encoder = read_with_mcap(path)['/encoder']
    assert [joint_state_index(m[3]) for m in encoder] == list(range(5))
    for _, _, message, _ in encoder:  # DDS stamps both on the system clock, time.time_ns()'s
        assert message.log_time != frozen_ns
        assert before_ns <= message.publish_time <= message.log_time <= after_ns


def test_recorder_bag_matches_the_bag_rosbags_writes_of_the_same_topics(tmp_path, domain_id):
    """A second rosbag2 writer as the oracle: the same topics, received by a second raw
    subscription, are written by rosbags' own MCAP storage (version 9), and what rosbag2 reads
    is compared field by field: the rosbag2 metadata record (top-level keys, nesting, values),
    schemas, channels and their QoS, metadata.yaml. The differences that remain are asserted as
    such and named in docs/recording.md."""
    topics = {'/encoder': JointState, '/reference': JointTrajectory,
              '/diagnostics': DiagnosticArray}
    type_names = {'/encoder': JOINT_STATE, '/reference': JOINT_TRAJECTORY,
                  '/diagnostics': 'diagnostic_msgs/msg/DiagnosticArray'}
    expected = {'/encoder': 12, '/reference': 4, '/diagnostics': 2}
    ours, theirs = tmp_path / 'ours', tmp_path / 'theirs'
    received: dict[str, list[tuple[bytes, dict[str, Any]]]] = {topic: [] for topic in topics}

    def on_raw(topic: str, data: bytes, info: dict[str, Any]) -> None:
        received[topic].append((data, info))

    with ros_domain(domain_id) as context:
        recorder = RecorderNode(context=context, parameter_overrides=[
            Parameter('output', value=str(ours)), Parameter('topics', value=list(topics))])
        with recorder_and_talker(recorder, topics) as (executor, talker):
            for topic, msg_type in topics.items():  # the second recorder's subscriptions
                talker.node.create_subscription(msg_type, topic,
                                                functools.partial(on_raw, topic),
                                                QoSProfile(depth=1000), raw=True)
            talker.wait_for_subscribers(*topics, count=2)
            for index in range(12):
                talker.publish('/encoder', joint_state(index))
                if index % 3 == 0:
                    talker.publish('/reference', trajectory(index // 3))
                if index % 6 == 0:
                    talker.publish('/diagnostics', DiagnosticArray(status=[DiagnosticStatus(
                        level=DiagnosticStatus.WARN, name='plant', message=f'sample {index}',
                        values=[KeyValue(key='index', value=str(index))])]))
            assert spin_until(executor, lambda: {
                t: s.message_count for t, s in recorder.stats().items()} == expected
                and {t: len(m) for t, m in received.items()} == expected)
            offered = {topic: [rosbags_qos(info)
                               for info in recorder.get_publishers_info_by_topic(topic)]
                       for topic in topics}
    with RosbagsWriter(theirs, version=9, storage_plugin=StoragePlugin.MCAP) as writer:
        for topic in topics:
            connection = writer.add_connection(topic, type_names[topic], typestore=JAZZY_TYPES,
                                               offered_qos_profiles=offered[topic])
            for data, info in received[topic]:
                writer.write(connection, info['received_timestamp'], data)
    ours_file, theirs_file = ours / 'ours_0.mcap', theirs / 'theirs.mcap'

    # The rosbag2 record: rosbag2's decoder reads node['version'] ... at the top level.
    ours_record, theirs_record = metadata_records(ours_file)[-1], metadata_records(theirs_file)[-1]
    assert 'version' in theirs_record and 'version' in ours_record, list(ours_record)
    ours_map, theirs_map = topics_by_name(ours_record), topics_by_name(theirs_record)
    assert (ours_map.pop('custom_data'), theirs_map.pop('custom_data')) == (None, None)
    assert theirs_map.pop('ros_distro') == 'rosbags' and ours_map.pop('ros_distro')
    assert ours_map.pop('relative_file_paths') == ['ours_0.mcap']  # rosbag2's file name
    assert theirs_map.pop('relative_file_paths') == ['theirs.mcap']
    assert yaml_shape(ours_map) == yaml_shape(theirs_map)
    for key in ('version', 'storage_identifier', 'message_count', 'compression_format',
                'compression_mode'):
        assert ours_map[key] == theirs_map[key], key
    # Name, type, serialization format, offered QoS, type hash and count of every topic.
    assert ours_map['topics_with_message_count'] == theirs_map['topics_with_message_count']

    # metadata.yaml: the same map, under its one top key.
    ours_yaml = yaml.safe_load((ours / 'metadata.yaml').read_text())
    theirs_yaml = yaml.safe_load((theirs / 'metadata.yaml').read_text())
    assert list(ours_yaml) == list(theirs_yaml) == [METADATA_YAML_KEY]
    assert ours_yaml[METADATA_YAML_KEY] == ours_record
    assert theirs_yaml[METADATA_YAML_KEY] == theirs_record

    summaries = {}
    for name, path in (('ours', ours_file), ('theirs', theirs_file)):
        with open(path, 'rb') as stream:
            reader = make_reader(stream)
            assert reader.get_header().profile == 'ros2'
            summaries[name] = reader.get_summary()
    # Schemas: one per type, the same name, encoding and definitions (comments aside).
    ours_schemas = {s.name: s for s in summaries['ours'].schemas.values()}
    theirs_schemas = {s.name: s for s in summaries['theirs'].schemas.values()}
    assert sorted(ours_schemas) == sorted(theirs_schemas) == sorted(type_names.values())
    for name, schema in ours_schemas.items():
        assert schema.encoding == theirs_schemas[name].encoding == 'ros2msg'
        assert schema_definitions(schema.data.decode(), name) == schema_definitions(
            theirs_schemas[name].data.decode(), name)
    # Channels: cdr, the same schema, the same offered QoS; rosbag2 adds topic_type_hash.
    ours_channels = {c.topic: c for c in summaries['ours'].channels.values()}
    theirs_channels = {c.topic: c for c in summaries['theirs'].channels.values()}
    assert sorted(ours_channels) == sorted(theirs_channels) == sorted(topics)
    for topic, channel in ours_channels.items():
        other = theirs_channels[topic]
        assert channel.message_encoding == other.message_encoding == 'cdr'
        assert (summaries['ours'].schemas[channel.schema_id].name
                == summaries['theirs'].schemas[other.schema_id].name == type_names[topic])
        assert set(other.metadata) == {'offered_qos_profiles'}
        assert set(channel.metadata) == {'offered_qos_profiles', 'topic_type_hash'}
        assert yaml.safe_load(channel.metadata['offered_qos_profiles']) == yaml.safe_load(
            other.metadata['offered_qos_profiles'])
        assert channel.metadata['topic_type_hash'] == theirs_map['topics_with_message_count'][
            topic]['topic_metadata']['type_description_hash']
    # The messages: the same CDR bytes, exactly as DDS delivered them.
    ours_data = {t: [m[2].data for m in ms] for t, ms in read_with_mcap(ours_file).items()}
    theirs_data = {t: [m[2].data for m in ms] for t, ms in read_with_mcap(theirs_file).items()}
    assert ours_data == theirs_data

    # rosbag2 itself: both bags hold the same for its reader and for ros2 bag info, and its
    # MCAP plugin decodes our file's rosbag2 record (a wrapped map would throw there).
    done = 'the mcap and rosbags comparisons'
    ours_read, theirs_read = read_with_rosbag2(ours, done), read_with_rosbag2(theirs)
    assert ({t: [data for _, data in m] for t, m in ours_read.items()}
            == {t: [data for _, data in m] for t, m in theirs_read.items()} == ours_data)
    assert ({t: [log_ns for log_ns, _ in m] for t, m in ours_read.items()}
            == {t: [m[2].log_time for m in ms] for t, ms in read_with_mcap(ours_file).items()})
    assert rosbag2_metadata(ours_file).version == rosbag2_metadata(theirs_file).version == 9
    for path in (ours, ours_file):
        info, other = bag_info(path), bag_info(theirs if path == ours else theirs_file)
        assert (info.messages, info.topics) == (other.messages, other.topics), info.text
        assert {t: n for t, (_, n) in info.topics.items()} == expected


# ---------------------------------------------------------------------------------------------
# The recorder as a separate process: SIGKILL, SIGINT, SIGTERM

KILL_FLUSH_PERIOD_S = 0.2
"""The SIGKILL test's ``flush_period_s``."""
KILL_RATE_HZ = 100.0
"""Rate at which the SIGKILL test publishes (the encoder's)."""
KILL_MESSAGES = 200
"""Messages the SIGKILL test publishes before the kill (2 s at KILL_RATE_HZ)."""
RECEIPT_SLACK_S = 0.5
"""Longest time from publishing a message to the recorder holding it, plus any delay of its
flush beyond the period: DDS delivery on this host takes milliseconds, and the machine stalls
for up to about 240 ms at times; this covers two such stalls."""


def test_sigkilled_recorder_leaves_a_readable_prefix_that_salvage_finishes(
        tmp_path, domain_id, capfd):
    """A recorder killed with SIGKILL loses at most its last ``flush_period_s`` (and what was
    still on its way): it writes every message as it arrives and flushes at least every period
    (a steady timer, and a write once a period has passed), so every message published more
    than flush_period_s + RECEIPT_SLACK_S before the kill is in the file; at 100 Hz that is a
    loss of at most 70 of the 200, all at the end. Nothing closes the file: what it holds came
    by the periodic flush alone."""
    path = tmp_path / 'killed.mcap'
    published: list[float] = []
    with ros_domain(domain_id) as context, recorder_process(
            tmp_path, domain_id, f'output:={path}', 'topics:=[/encoder]',
            f'flush_period_s:={KILL_FLUSH_PERIOD_S}'
    ) as process:
        talker = Talker(context, {'/encoder': JointState})
        try:
            talker.wait_for_subscribers('/encoder')
            for index in range(KILL_MESSAGES):  # never faster than KILL_RATE_HZ
                talker.publish('/encoder', joint_state(index))
                published.append(time.monotonic())
                time.sleep(1.0 / KILL_RATE_HZ)
            killed_at = time.monotonic()
            process.send_signal(signal.SIGKILL)
            process.wait(timeout=WAIT_S)
        finally:
            talker.close()
    assert process.returncode == -signal.SIGKILL
    prefix = [joint_state_index(m) for topic, m in read_prefix(path) if topic == '/encoder']
    assert prefix == list(range(len(prefix))), 'not a prefix of what was published'
    safe = sum(1 for at in published if at < killed_at - KILL_FLUSH_PERIOD_S - RECEIPT_SLACK_S)
    assert safe <= len(prefix) <= KILL_MESSAGES, (len(prefix), safe)
    lost = KILL_MESSAGES - len(prefix)
    assert lost <= (KILL_FLUSH_PERIOD_S + RECEIPT_SLACK_S) * KILL_RATE_HZ + 1, lost
    data = path.read_bytes()
    assert data[-len(MCAP_MAGIC):] != MCAP_MAGIC  # unfinished: no footer, no closing magic
    with pytest.raises(McapError):  # so the seeking reader, which starts at the footer, refuses
        read_with_mcap(path)

    unfinished = tmp_path / 'unfinished.mcap'
    shutil.copyfile(path, unfinished)
    report = salvage(path)
    assert report.message_count == len(prefix) and not report.was_finished
    with open(path, 'rb') as stream:
        assert make_reader(stream).get_summary().statistics.message_count == len(prefix)
    salvaged = read_with_mcap(path)['/encoder']
    for index, (_, channel, _, decoded) in enumerate(salvaged):
        check_joint_state(decoded, index)
        assert set(channel.metadata) == {'offered_qos_profiles', 'topic_type_hash'}
    assert [joint_state_index(m[2]) for m in read_with_rosbags(path)['/encoder']] == prefix
    # rosbag2, after salvage: exactly the prefix
    salvaged_data = [(m[2].log_time, m[2].data) for m in salvaged]
    assert read_with_rosbag2(path, 'the mcap and rosbags checks')['/encoder'] == salvaged_data
    # Before salvage its MCAP plugin scans the unfinished file itself. Where the kill fell in
    # a flush's write, the file ends inside a chunk, and libmcap once read past the cut (a
    # message's bytes from elsewhere in the file, 17 messages short) but said so ("record
    # type 0x39 at offset 107 has length ... but only 1954 bytes remaining"): alike, or a
    # reported misread, never a silent one. docs/recording.md: salvage first.
    capfd.readouterr()
    direct = read_with_rosbag2(unfinished)['/encoder']
    said = capfd.readouterr().err
    assert direct == salvaged_data or ('[rosbag2_storage_mcap]' in said and 'ERROR' in said), (
        len(direct), len(salvaged_data), said)
    assert bag_info(path).topics == {'/encoder': (JOINT_STATE, len(prefix))}


@pytest.mark.parametrize('signal_number, compression', [
    pytest.param(signal.SIGINT, 'zstd', id='SIGINT-zstd'),
    pytest.param(signal.SIGTERM, 'none', id='SIGTERM-none')])
def test_signal_finishes_the_bag_with_a_summary(tmp_path, signal_number, compression,
                                                domain_id):
    bag = tmp_path / 'stopped'
    with ros_domain(domain_id) as context, recorder_process(
            tmp_path, domain_id, f'output:={bag}',
            'topics:=[/encoder, /reference]', f'compression:={compression}',
            'flush_period_s:=0.2'
    ) as process:
        talker = Talker(context, {'/encoder': JointState, '/reference': JointTrajectory})
        try:
            talker.wait_for_subscribers('/encoder', '/reference')
            for index in range(20):
                talker.publish('/encoder', joint_state(index))
                if index % 4 == 0:
                    talker.publish('/reference', trajectory(index // 4))
            assert spin_until(talker.executor,
                              lambda: len(read_prefix(bag / 'stopped_0.mcap')) == 25)
            process.send_signal(signal_number)
            assert process.wait(timeout=WAIT_S) == 0
        finally:
            talker.close()
    mcap_file = bag / 'stopped_0.mcap'
    with open(mcap_file, 'rb') as stream:
        summary = make_reader(stream).get_summary()
    assert summary.statistics.message_count == 25
    assert {c.compression for c in summary.chunk_indexes} == {
        'zstd' if compression == 'zstd' else ''}
    info = yaml.safe_load((bag / 'metadata.yaml').read_text())['rosbag2_bagfile_information']
    assert info['message_count'] == 25
    assert metadata_records(mcap_file)[-1] == info
    by_topic = read_with_rosbags(bag)
    assert [joint_state_index(m[2]) for m in by_topic['/encoder']] == list(range(20))
    for index, (_, _, decoded) in enumerate(by_topic['/reference']):
        check_trajectory(decoded, index)
    assert len(read_with_mcap(mcap_file)['/reference']) == 5
    written = {t: [(m[2].log_time, m[2].data) for m in ms]
               for t, ms in read_with_mcap(mcap_file).items()}
    assert read_with_rosbag2(bag, 'the mcap and rosbags checks') == written
    assert bag_info(bag).topics == {'/encoder': (JOINT_STATE, 20),
                                    '/reference': (JOINT_TRAJECTORY, 5)}


def test_sigint_while_writing_loses_no_recorded_message(tmp_path, domain_id):
    """Ctrl-C lands while the recorder is busy writing and flushing (a flush every 10 ms, a
    stream of messages): the finished bag holds, without a gap, a prefix of what the test
    published, at least every message the file already held before the Ctrl-C, and as many as
    the recorder says it wrote; no callback was cut off. Python's SIGINT handler used to raise
    KeyboardInterrupt inside whatever callback ran, once in the middle of a chunk's flush, and
    that chunk was lost from the bag."""
    first, total = 300, 400
    for attempt in range(4):
        path = tmp_path / f'busy_{attempt}.mcap'
        published = 0
        with ros_domain(domain_id) as context, recorder_process(
                tmp_path, domain_id, f'output:={path}', 'topics:=[/encoder]',
                'flush_period_s:=0.01'
        ) as process:
            talker = Talker(context, {'/encoder': JointState})
            try:
                talker.wait_for_subscribers('/encoder')
                for index in range(first):
                    talker.publish('/encoder', joint_state(index))
                    published += 1
                # These are in the file (flushed) before the Ctrl-C: the bag must keep them.
                assert spin_until(talker.executor, lambda: len(read_prefix(path)) >= first), (
                    f'the file holds {len(read_prefix(path))} of the first {first} published')
                for index in range(first, total):
                    talker.publish('/encoder', joint_state(index))
                    published += 1
                    if index == first + 20 * attempt:
                        process.send_signal(signal.SIGINT)
                assert process.wait(timeout=WAIT_S) == 0
            finally:
                talker.close()
        log = (tmp_path / 'recorder.log').read_text()
        assert 'Exception in' not in log and 'Traceback' not in log, log[-3000:]
        wrote = re.search(r'wrote (\d+) messages', log)
        assert wrote, log[-3000:]
        encoder = [joint_state_index(m[3]) for m in read_with_mcap(path)['/encoder']]
        assert encoder == list(range(len(encoder))), 'a gap: messages lost in the middle'
        assert first <= len(encoder) <= published == total, (len(encoder), published)
        assert len(encoder) == int(wrote.group(1)), (len(encoder), wrote.group(0))


def test_a_bag_directory_is_never_written_among_other_files(tmp_path: Path) -> None:
    """As rosbag2 refuses an existing output folder: a bag directory that holds anything is
    refused (naming it) and left as it was; an empty one, or a new path, is taken."""
    users = tmp_path / 'mine'
    users.mkdir()
    (users / 'notes.txt').write_text('keep me')
    with pytest.raises(FileExistsError, match='exists and is not empty'):
        BagWriter(users)
    assert [p.name for p in users.iterdir()] == ['notes.txt']
    empty = tmp_path / 'empty'
    empty.mkdir()
    BagWriter(empty).close()
    assert sorted(p.name for p in empty.iterdir()) == ['empty_0.mcap', 'metadata.yaml']
