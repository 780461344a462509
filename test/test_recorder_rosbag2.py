"""The real ``ros2 bag record`` as a recorder of the package's topics
(:mod:`friction_control.recording.rosbag2_record`), beside what the recorder node guarantees.

Ctrl-C finishes rosbag2's bag with everything it received and a ``metadata.yaml``; SIGKILL
leaves no ``metadata.yaml`` and an unfinished file that loses what rosbag2 had not written yet
(up to a chunk), which ``salvage()`` finishes; a lockstep pipeline recorded by rosbag2 alone
loses no first message (the plant counts rosbag2's node among the recording readers it waits
for) and its ``report`` is ``simulate``'s, bit for bit. Without rosbag2 the module skips and
says why; under ``CI=true`` it fails. Each test its own domain; every wait bounded.
"""
from __future__ import annotations

import json
import os
import shutil
import signal
import subprocess
import sys
import time
from pathlib import Path
from typing import Any, Iterator

import pytest
import yaml

os.environ.setdefault('AMENT_PREFIX_PATH', sys.prefix)
os.environ.setdefault('ROS_AUTOMATIC_DISCOVERY_RANGE', 'LOCALHOST')

from rclpy.duration import Duration  # noqa: E402
from sensor_msgs.msg import JointState  # noqa: E402
from trajectory_msgs.msg import JointTrajectory  # noqa: E402

from conftest import REPO, scenario_path  # noqa: E402
from rosbag2_tools import bag_env, bag_info, read_with_rosbag2, require_rosbag2  # noqa: E402
from friction_control.recording.reader import read_messages  # noqa: E402
from friction_control.recording.rosbag2_record import (Rosbag2Record, qos_overrides,  # noqa
                                                       rosbag2_missing)
from friction_control.recording.salvage import salvage  # noqa: E402
from friction_control.recording.writer import METADATA_YAML_KEY  # noqa: E402

pytestmark = pytest.mark.processes

WAIT_S = 60.0
"""Bound on discovery, delivery and a node's run (never a timing assertion)."""


@pytest.fixture(scope='module', autouse=True)
def ros2() -> str:
    return require_rosbag2()


@pytest.fixture
def env(domain_id: int, tmp_path: Path) -> dict[str, str]:
    return bag_env({'ROS_DOMAIN_ID': str(domain_id), 'ROS_LOG_DIR': str(tmp_path / 'log'),
                    'PYTHONPATH': os.pathsep.join(
                        p for p in (str(REPO), os.environ.get('PYTHONPATH')) if p)})


@pytest.fixture
def talker(domain_id: int) -> Iterator[Any]:
    """An rclpy node with the package's publishers of /encoder and /reference (QoS of the
    nodes: reliable, volatile, 1000 deep)."""
    import rclpy
    from rclpy.signals import SignalHandlerOptions

    from friction_control.nodes.qos import QOS

    context = rclpy.Context()
    rclpy.init(context=context, domain_id=domain_id,
               signal_handler_options=SignalHandlerOptions.NO)
    node = rclpy.create_node('talker', context=context)
    node.encoder = node.create_publisher(JointState, '/encoder', QOS)
    node.reference = node.create_publisher(JointTrajectory, '/reference', QOS)
    try:
        yield node
    finally:
        node.destroy_node()
        rclpy.try_shutdown(context=context)


def sample(index: int, width: int = 1) -> JointState:
    msg = JointState(name=['stage'], position=[float(index)] * width)
    msg.header.stamp.sec = index
    return msg


def publish_when_matched(talker: Any, record: Rosbag2Record, count: int, width: int = 1
                         ) -> None:
    """Publish samples 0 .. count - 1 once rosbag2 is subscribed and matched, then wait
    (bounded) until it acknowledged them all."""
    assert record.wait_subscribed(timeout_s=WAIT_S), record.text()[-3000:]
    deadline = time.monotonic() + WAIT_S
    while (talker.encoder.get_subscription_count() < 1
           or talker.reference.get_subscription_count() < 1):
        assert time.monotonic() < deadline, 'rosbag2 never matched /encoder and /reference'
        time.sleep(0.01)
    for index in range(count):
        talker.encoder.publish(sample(index, width))
        if index % 10 == 0:
            talker.reference.publish(JointTrajectory(joint_names=['stage']))
    for publisher in (talker.encoder, talker.reference):
        assert publisher.wait_for_all_acked(Duration(seconds=WAIT_S))


def rosbag2_record_map(path: Path) -> dict[str, Any]:
    """The last ``rosbag2`` metadata record of an MCAP file, parsed."""
    from mcap.reader import NonSeekingReader

    with open(path, 'rb') as stream:
        records = [r for r in NonSeekingReader(stream).iter_metadata() if r.name == 'rosbag2']
    return yaml.safe_load(records[-1].metadata['serialized_metadata'])


def shape(value: Any) -> Any:
    """Parsed YAML by structure: mappings by key (in order), lists item by item."""
    if isinstance(value, dict):
        return [(key, shape(item)) for key, item in value.items()]
    if isinstance(value, list):
        return [shape(item) for item in value[:1]]
    return type(value).__name__


def check_written_as_the_writer_writes(bag: Path, offered: dict[str, Any]) -> None:
    """rosbag2's own bag against what the package's writer writes in its place (what
    ROSBAG2_MCAP.md describes, here asked of rosbag2 itself): one ``ros2msg`` schema per type
    with the writer's very text, ``cdr`` channels with exactly the keys
    ``offered_qos_profiles`` and ``topic_type_hash`` and their values as the recorder node
    records them, and the ``rosbag2`` record's map, keys at its top level in the writer's
    order (metadata.yaml nesting it), with the same structure.

    :param offered: topic -> ``[OfferedQos]`` of its publishers, as the recorder records them
        (one ``OfferedQos``: each publisher offered it, however many there were).
    """
    from mcap.reader import make_reader

    from friction_control.recording.schemas import MessageDefinitionSource
    from friction_control.recording.writer import BagWriter

    source = MessageDefinitionSource()
    (file,) = bag.glob('*.mcap')
    with open(file, 'rb') as stream:
        reader = make_reader(stream)
        assert reader.get_header().profile == 'ros2'
        summary = reader.get_summary()
    for schema in summary.schemas.values():
        definition = source.definition(schema.name)
        assert (schema.encoding, schema.data.decode()) == (definition.encoding,
                                                           definition.text), schema.name
    for channel in summary.channels.values():
        type_name = summary.schemas[channel.schema_id].name
        assert channel.message_encoding == 'cdr'
        assert set(channel.metadata) == {'offered_qos_profiles', 'topic_type_hash'}
        assert channel.metadata['topic_type_hash'] == source.type_hash(type_name)
        recorded = yaml.safe_load(channel.metadata['offered_qos_profiles'])
        want = offered[channel.topic]
        if not isinstance(want, list):  # each publisher seen then offered this
            want = [want] * max(1, len(recorded))
        assert recorded == [q.to_dict() for q in want], channel.topic
    ours = tmp = bag.with_name(bag.name + '_writer')  # the same topics, by the writer
    writer = BagWriter(tmp)
    for channel in summary.channels.values():
        want = offered[channel.topic]
        writer.add_topic(channel.topic, summary.schemas[channel.schema_id].name,
                         offered_qos_profiles=want if isinstance(want, list) else [want])
    writer.close()
    theirs = rosbag2_record_map(file)
    assert shape(theirs) == shape(rosbag2_record_map(ours / f'{ours.name}_0.mcap'))
    assert shape(yaml.safe_load((bag / 'metadata.yaml').read_text())) == shape(
        yaml.safe_load((ours / 'metadata.yaml').read_text()))


def test_qos_overrides_and_a_missing_ros2_are_said(tmp_path: Path) -> None:
    assert yaml.safe_load(qos_overrides(['/a'])) == {'/a': {
        'history': 'keep_last', 'depth': 1000, 'reliability': 'reliable',
        'durability': 'volatile'}}
    assert 'bag list storage failed' in rosbag2_missing(str(tmp_path / 'no_such_ros2'))
    assert rosbag2_missing() is None  # here rosbag2 is installed (the module needs it)


def test_ctrl_c_finishes_rosbag2s_bag_with_every_message(
        tmp_path: Path, env: dict[str, str], talker: Any) -> None:
    """SIGINT once everything is acknowledged: exit 0, a finished MCAP file and a
    metadata.yaml, every message there for the package's reader and for rosbag2's."""
    bag = tmp_path / 'bag'
    record = Rosbag2Record(bag, ['/encoder', '/reference'], tmp_path / 'record.log',
                           env=env).start()
    try:
        publish_when_matched(talker, record, 200)
        assert sorted(record.subscribed()) == ['/encoder', '/reference']
    finally:
        code = record.stop()
    assert code == 0, record.text()[-3000:]
    info = yaml.safe_load((bag / 'metadata.yaml').read_text())[METADATA_YAML_KEY]
    assert info['message_count'] == 220 and info['ros_distro'] == 'jazzy'
    read = read_messages(bag, ['/encoder', '/reference'])
    assert [m.msg.header.stamp.sec for m in read['/encoder']] == list(range(200))
    assert len(read['/reference']) == 20
    assert {t: len(m) for t, m in read_with_rosbag2(bag).items()} == {'/encoder': 200,
                                                                      '/reference': 20}
    from friction_control.nodes.recorder_node import offered_qos_from_endpoint
    check_written_as_the_writer_writes(bag, {
        topic: [offered_qos_from_endpoint(i) for i in talker.get_publishers_info_by_topic(topic)]
        for topic in ('/encoder', '/reference')})
    # Publish time: the source timestamp; log time: the reception, after it.
    assert all(0 < m.publish_ns <= m.log_ns for m in read['/encoder'])


def test_a_sigkilled_rosbag2_leaves_no_metadata_and_salvage_finishes_its_file(
        tmp_path: Path, env: dict[str, str], talker: Any) -> None:
    """SIGKILL: rosbag2 wrote metadata.yaml never (it does at close only) and the file holds
    what libmcap had written, whole chunks: a prefix of what was published, short of the
    last chunk's worth. ``ros2 bag info`` scans the file; ``salvage()`` finishes it (and
    writes metadata.yaml); ``ros2 bag reindex`` rebuilds metadata.yaml alike."""
    bag = tmp_path / 'bag'
    record = Rosbag2Record(bag, ['/encoder', '/reference'], tmp_path / 'record.log',
                           env=env).start()
    try:
        publish_when_matched(talker, record, 3000, width=128)  # 3.2 MB: several chunks
    finally:
        record.kill()
    assert not (bag / 'metadata.yaml').exists()
    (file,) = bag.glob('*.mcap')
    scanned = bag_info(file)
    kept = scanned.topics['/encoder'][1]
    assert 0 < kept < 3000, scanned.text
    reindexed = tmp_path / 'reindexed'
    shutil.copytree(bag, reindexed)
    subprocess.run([require_rosbag2(), 'bag', 'reindex', str(reindexed)], env=env,
                   check=True, capture_output=True, timeout=WAIT_S)
    assert yaml.safe_load((reindexed / 'metadata.yaml').read_text())[METADATA_YAML_KEY][
        'message_count'] == scanned.messages
    report = salvage(bag)
    assert not report.was_finished and report.topics['/encoder'] == kept
    assert bag_info(bag).messages == scanned.messages
    stamps = [m.msg.header.stamp.sec for m in read_messages(bag, ['/encoder'])['/encoder']]
    assert stamps == list(range(kept))


PIPELINE_WAIT_S = 180.0
"""Bound on each node of a 3 s lockstep pipeline ending by itself on a loaded machine (the
plant's startup_timeout_s, 30 s, plus the run, plus the end's acknowledgements), below
pytest's timeout so that the logs are shown."""


def pipeline_logs(tmp_path: Path, record: Rosbag2Record) -> str:
    """Every node's log and the end of rosbag2's, for an assertion's message."""
    parts = [f'--- {name}.log ---\n' + (tmp_path / f'{name}.log').read_text()[-4000:]
             for name in ('plant', 'controller', 'reference')
             if (tmp_path / f'{name}.log').exists()]
    return '\n'.join(parts + ['--- ros2 bag record ---\n' + record.text()[-3000:]])


def test_a_lockstep_pipeline_recorded_by_rosbag2_alone_reports_simulate_bit_for_bit(
        tmp_path: Path, env: dict[str, str]) -> None:
    """``ros2 bag record`` of every topic of the run, then reference, controller and plant
    with the overrides ``run`` gives them and ``wait_for_recorders: 1``: the plant waits
    until rosbag2's node reads every topic, so the bag holds sample 0 on; ``report`` of it
    gives ``simulate``'s metrics exactly (stamps are what it joins by; rosbag2's log times
    are the wall clock's)."""
    from friction_control.commands.report import report
    from friction_control.supervisor.processes import parameter_args, run_overrides
    from friction_control.nodes.plant_node import RUN_TOPICS
    from friction_control.sim.metrics import compute_metrics
    from friction_control.sim.scenario import Scenario
    from friction_control.sim.simulation import simulate

    duration = 3.0
    scenario = scenario_path('paper_fig3_full_state')
    bag = tmp_path / 'bag'
    record = Rosbag2Record(bag, list(RUN_TOPICS), tmp_path / 'record.log', env=env).start()
    nodes: dict[str, subprocess.Popen] = {}
    try:
        for name in ('reference', 'controller', 'plant'):
            overrides = run_overrides(name, 'lockstep', duration, recorders=1)
            with open(tmp_path / f'{name}.log', 'wb') as log:
                nodes[name] = subprocess.Popen(
                    [sys.executable, '-m', f'friction_control.nodes.{name}_node', '--ros-args',
                     '--params-file', str(scenario), *parameter_args(overrides, name)],
                    env=env, cwd=REPO, stdout=log, stderr=subprocess.STDOUT,
                    start_new_session=True)
        # exit_at_end: each ends by itself. The plant first: it gives up after its
        # startup_timeout_s when a peer or rosbag2's subscriptions never come, and a lockstep
        # reference that never saw a /clock tick waits for a plant as long as it runs.
        for name in ('plant', 'controller', 'reference'):
            try:
                code = nodes[name].wait(timeout=PIPELINE_WAIT_S)
            except subprocess.TimeoutExpired:
                code = None
            assert code == 0, f'{name} exit code {code}\n' + pipeline_logs(tmp_path, record)
        assert sorted(record.subscribed()) == sorted(RUN_TOPICS)
    finally:
        for process in nodes.values():
            if process.poll() is None:
                process.kill()
                process.wait(timeout=WAIT_S)
        code = record.stop()
    assert code == 0, record.text()[-3000:]
    samples = int(round(duration * 100)) + 1
    info = bag_info(bag)
    for topic in RUN_TOPICS:
        if topic != '/diagnostics':
            assert info.topics[topic][1] == samples, (topic, info.text)
    # Every type of the run: schemas, channels and records as the package's writer writes.
    from friction_control.recording.offered_qos import OfferedQos
    check_written_as_the_writer_writes(bag, {topic: OfferedQos() for topic in RUN_TOPICS})
    metrics = report(bag, tmp_path / 'report')
    want = compute_metrics(simulate(Scenario.from_file(scenario), duration=duration))
    for key, value in want.items():
        assert metrics[key] == value, key
    assert metrics['timing']['mode'] == 'lockstep' and metrics['notes'] == []


# -- run --recorder rosbag2 ------------------------------------------------------------------
RUN_S = 3.0
"""Simulated seconds of each run of the comparison (301 samples)."""
RUN_TIMEOUT_S = 600.0
"""Bound on one ``run`` on a loaded machine (its own bounds are tighter)."""
RUN_SPECIFIC = ('domain_id', 'log_dir', 'output', 'recorder', 'wall_time_s', 'health')
"""Keys of ``run --json`` that describe the run rather than its result (``health`` counts
the ``/diagnostics`` messages heard, which the wall clock paces)."""
FILE_SPECIFIC = ('recording', 'figures', 'metrics_file', 'topics')
"""Keys of ``report`` that describe the file (``topics``: the ``/diagnostics`` count is the
wall clock's; every loop topic's count is compared through ``ros2 bag info``)."""


def run_json(env: dict[str, str], *args: str) -> tuple[dict[str, Any], str]:
    """``friction-control run <Fig. 3 scenario> --duration RUN_S --json ARGS``: it must exit
    0 (the supervisor's verdict: the scenario's result); its metrics and stderr."""
    proc = subprocess.run(
        [sys.executable, '-m', 'friction_control', 'run',
         str(scenario_path('paper_fig3_full_state')), '--duration', str(RUN_S), '--json',
         *args], env=env, cwd=REPO, capture_output=True, text=True, timeout=RUN_TIMEOUT_S,
        stdin=subprocess.DEVNULL)
    assert proc.returncode == 0, proc.stderr[-4000:]
    return json.loads(proc.stdout), proc.stderr


def test_run_recorder_rosbag2_gives_the_recorder_nodes_metrics_and_report_bit_for_bit(
        tmp_path: Path, env: dict[str, str]) -> None:
    """``run --recorder rosbag2 --out DIR`` and ``run --out X.mcap`` (the recorder node) on
    the same lockstep scenario: the same metrics and the same verdict, ``simulate``'s; a bag
    that rosbag2 itself wrote (libmcap's header, its ``metadata.yaml``), holding every sample
    from sample 0 on, finished by the run's Ctrl-C; ``report`` of the two bags equal key for
    key. rosbag2 leaves one log, ``recorder.log``, in the run's log directory."""
    from mcap.reader import make_reader

    from friction_control.commands.report import report
    from friction_control.sim.metrics import compute_metrics
    from friction_control.sim.scenario import Scenario
    from friction_control.sim.simulation import simulate

    own, own_err = run_json(env, '--out', str(tmp_path / 'node.mcap'))
    bag = tmp_path / 'rosbag2'
    theirs, err = run_json(env, '--recorder', 'rosbag2', '--out', str(bag))
    assert theirs['recorder'] == 'rosbag2' and own['recorder'] == 'node'
    for metrics in (own, theirs):
        assert metrics['verdict']['code'] == 0 and metrics['health']['events'] == [], metrics
        assert metrics['exit_codes']['recorder'] == 0, metrics['exit_codes']
        assert metrics['stopped_by_signal'] == [], err  # rosbag2's SIGINT is its stop
    assert {k: v for k, v in own.items() if k not in RUN_SPECIFIC} == \
        {k: v for k, v in theirs.items() if k not in RUN_SPECIFIC}
    want = compute_metrics(simulate(Scenario.from_file(scenario_path('paper_fig3_full_state')),
                                    duration=RUN_S))
    assert {k: theirs[k] for k in want} == want
    # rosbag2's own bag: libmcap wrote the file, rosbag2 the metadata.yaml at its Ctrl-C.
    with open(bag / 'rosbag2_0.mcap', 'rb') as f:
        assert make_reader(f).get_header().library.startswith('libmcap')
    assert (bag / 'metadata.yaml').exists()
    info = bag_info(bag)
    samples = int(round(RUN_S * 100)) + 1
    for topic in ('/clock', '/encoder', '/plant/ground_truth', '/reference', '/force_command',
                  '/controller/state'):
        assert info.topics[topic][1] == samples, (topic, info.text)
    logs = Path(theirs['log_dir'])
    assert 'Subscribed to topic' in (logs / 'recorder.log').read_text()
    assert sorted(p.name for p in logs.glob('*.log')) == \
        ['controller.log', 'plant.log', 'recorder.log', 'reference.log']
    a = report(tmp_path / 'node.mcap', tmp_path / 'node_report')
    b = report(bag, tmp_path / 'rosbag2_report')
    assert {k: v for k, v in a.items() if k not in FILE_SPECIFIC} == \
        {k: v for k, v in b.items() if k not in FILE_SPECIFIC}
    assert b['timing']['mode'] == 'lockstep' and b['notes'] == []


def children(pid: int) -> list[int]:
    """The child processes of ``pid`` (Linux: /proc/PID/task/*/children)."""
    found: list[int] = []
    for task in Path(f'/proc/{pid}/task').iterdir():
        try:
            found += [int(c) for c in (task / 'children').read_text().split()]
        except OSError:
            continue
    return found


def wait_stepping(proc: subprocess.Popen, logs: Path) -> None:
    """Until the plant of the ``run`` ``proc`` logs that it steps (bounded by WAIT_S)."""
    deadline = time.monotonic() + WAIT_S
    plant_log = logs / 'plant.log'
    while not (plant_log.exists() and 'stepping' in plant_log.read_text(errors='replace')):
        assert proc.poll() is None and time.monotonic() < deadline, 'run never stepped'
        time.sleep(0.1)


@pytest.mark.parametrize('recorder', ['rosbag2', 'node'])
def test_rosbag2_killed_mid_run_fails_the_run_as_a_recorder_node_would(
        tmp_path: Path, env: dict[str, str], recorder: str) -> None:
    """The supervisor watches rosbag2 as it watches the recorder node: either SIGKILLed while
    the plant steps, the run names it (``node_exit``), stops the loop's nodes and exits 1 with
    no metrics; rosbag2 left no ``metadata.yaml`` (it writes one only at its Ctrl-C)."""
    bag, logs = tmp_path / ('bag' if recorder == 'rosbag2' else 'bag.mcap'), tmp_path / 'logs'
    mark = b'record' if recorder == 'rosbag2' else b'recorder'  # the entry's argument
    proc = subprocess.Popen(
        [sys.executable, '-m', 'friction_control', 'run',
         str(scenario_path('paper_fig3_full_state')), '--duration', '600', '--json',
         '--recorder', recorder, '--out', str(bag), '--log-dir', str(logs)],
        env=env, cwd=REPO, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
        stdin=subprocess.DEVNULL)
    try:
        wait_stepping(proc, logs)
        found = [pid for pid in children(proc.pid)
                 if mark in Path(f'/proc/{pid}/cmdline').read_bytes().split(b'\0')]
        assert len(found) == 1, children(proc.pid)
        os.kill(found[0], signal.SIGKILL)
        out, err = proc.communicate(timeout=RUN_TIMEOUT_S)
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.communicate()
    assert proc.returncode == 1, err[-4000:]
    assert 'node recorder exited with code -9' in err, err[-4000:]
    assert not out.strip(), 'metrics reported for a run whose recorder died'
    if recorder == 'rosbag2':
        assert not (bag / 'metadata.yaml').exists()


def test_a_ctrl_c_of_run_with_rosbag2_finishes_its_bag_and_says_so(
        tmp_path: Path, env: dict[str, str]) -> None:
    """Ctrl-C in a terminal (SIGINT to the run's process group: rosbag2 and the nodes get it
    too) mid-run with ``--recorder rosbag2``: exit 130, one line saying how far the run came
    and that the recording is finished, no traceback, no metrics; rosbag2's bag has its
    ``metadata.yaml`` and holds as many encoder samples as the run says it received, each
    one sample interval after the one before."""
    bag, logs = tmp_path / 'bag', tmp_path / 'logs'
    proc = subprocess.Popen(
        [sys.executable, '-m', 'friction_control', 'run',
         str(scenario_path('paper_fig3_full_state')), '--mode', 'realtime', '--duration', '60',
         '--json', '--recorder', 'rosbag2', '--out', str(bag), '--log-dir', str(logs)],
        env=env, cwd=REPO, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
        stdin=subprocess.DEVNULL, start_new_session=True)
    try:
        wait_stepping(proc, logs)
        time.sleep(2.0)
        os.killpg(proc.pid, signal.SIGINT)
        out, err = proc.communicate(timeout=RUN_TIMEOUT_S)
    finally:
        if proc.poll() is None:
            os.killpg(proc.pid, signal.SIGKILL)
            proc.communicate()
    assert proc.returncode == 130, err[-4000:]
    lines = [line for line in err.splitlines() if line.startswith('run: interrupted by SIGINT')]
    assert len(lines) == 1 and 'Traceback' not in err, err[-4000:]
    assert f'the recording {bag} is finished, up to the stop' in lines[0], err[-4000:]
    assert not out.strip()
    assert (bag / 'metadata.yaml').exists()
    received = int(lines[0].split(' samples received')[0].rsplit('(', 1)[1].split()[0])
    stamps = sorted(m.msg.header.stamp.sec * 10 ** 9 + m.msg.header.stamp.nanosec
                    for m in read_messages(bag, ['/encoder'])['/encoder'])
    assert stamps and all(b - a == 10_000_000 for a, b in zip(stamps, stamps[1:]))
    assert 0 < received <= len(stamps) + 10, (received, len(stamps))
