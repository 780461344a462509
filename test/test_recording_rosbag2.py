"""The real rosbag2 on the package's recordings: ``ros2 bag info``, ``reindex``, ``play`` and
rosbag2_py's ``SequentialReader``, as a user runs them (issue #28, item 1).

Every kind of recording the package makes is read by rosbag2 itself: a bare ``.mcap`` file and
a bag directory, uncompressed and zstd-compressed, a bag left by a crash (unfinished file,
``metadata.yaml`` of the last flush) before and after ``salvage()``, and after ``ros2 bag
reindex``; and a lockstep run's recording played with ``ros2 bag play`` reaches a subscriber
whole: every message, its bytes, its stamps and the order the bag holds. Without rosbag2 the
module skips and says why; under ``CI=true`` it fails (``.ci/run`` installs
``requirements-rosbag2.txt``). Every wait is bounded; nothing asserts wall time.
"""
from __future__ import annotations

import functools
import os
import shutil
import signal
import subprocess
import sys
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Iterator

import pytest
import yaml

os.environ.setdefault('AMENT_PREFIX_PATH', sys.prefix)
os.environ.setdefault('ROS_AUTOMATIC_DISCOVERY_RANGE', 'LOCALHOST')

from rclpy.serialization import serialize_message  # noqa: E402
from sensor_msgs.msg import JointState  # noqa: E402
from trajectory_msgs.msg import JointTrajectory, JointTrajectoryPoint  # noqa: E402

from conftest import REPO, scenario_path  # noqa: E402
from rosbag2_tools import (bag_env, bag_info, decode, read_with_rosbag2,  # noqa: E402
                           require_rosbag2, ros2_bag, rosbag2_metadata, rosbag2_missing,
                           rosbag2_types)
from friction_control.recording.reader import read_messages  # noqa: E402
from friction_control.recording.salvage import salvage  # noqa: E402
from friction_control.recording.writer import BagWriter, METADATA_YAML_KEY  # noqa: E402

pytestmark = pytest.mark.processes

JOINT_STATE = 'sensor_msgs/msg/JointState'
JOINT_TRAJECTORY = 'trajectory_msgs/msg/JointTrajectory'
RUN_TIMEOUT_S = 600.0
"""Bound on a hung run or playback, never a timing assertion."""
WAIT_S = 60.0
"""Bound on discovery and delivery."""
LOCKSTEP_S = 5.0
"""Duration of the lockstep run the module records (501 samples)."""


@pytest.fixture(scope='module', autouse=True)
def ros2() -> str:
    """``ros2`` with its ``bag`` verb: the whole module needs it (skip, or fail under CI)."""
    return require_rosbag2()


def encoder_msg(index: int) -> JointState:
    msg = JointState(name=['stage'], position=[0.5 * index], velocity=[-1.0 * index],
                     effort=[index + 0.25])
    msg.header.stamp.sec, msg.header.stamp.nanosec = 1000 + index, 7 * index
    return msg


def reference_msg(index: int) -> JointTrajectory:
    msg = JointTrajectory(joint_names=['stage'], points=[JointTrajectoryPoint(
        positions=[1.0 * index], velocities=[2.0 * index], accelerations=[3.0 * index])])
    msg.header.stamp.sec = 2000 + index
    return msg


def written_messages(count: int = 40) -> list[tuple[str, int, bytes]]:
    """(topic, log time ns, CDR) of a small recording: ``count`` encoder samples 10 ms apart,
    a reference every fourth."""
    out = []
    for index in range(count):
        out.append(('/encoder', 5_000_000_000 + 10_000_000 * index,
                    serialize_message(encoder_msg(index))))
        if index % 4 == 0:
            out.append(('/reference', 5_000_000_000 + 10_000_000 * index + 5,
                        serialize_message(reference_msg(index // 4))))
    return out


def write(path: Path, messages: list[tuple[str, int, bytes]], **options: Any) -> BagWriter:
    """The messages into a :class:`BagWriter` of ``path`` (left open: close it)."""
    writer = BagWriter(path, **options)
    writer.add_topic('/encoder', JOINT_STATE)
    writer.add_topic('/reference', JOINT_TRAJECTORY)
    for topic, log_ns, data in messages:
        writer.write(topic, data, log_time_ns=log_ns, publish_time_ns=log_ns - 1000)
    return writer


def by_topic(messages: list[tuple[str, int, bytes]]) -> dict[str, list[tuple[int, bytes]]]:
    out: dict[str, list[tuple[int, bytes]]] = {}
    for topic, log_ns, data in messages:
        out.setdefault(topic, []).append((log_ns, data))
    return out


def check_rosbag2_sees(path: Path, messages: list[tuple[str, int, bytes]]) -> None:
    """``ros2 bag info``, rosbag2_py's ``Info`` and its ``SequentialReader`` on ``path`` all
    give exactly ``messages``: counts per topic and in all, types, start and duration, and,
    read back, every message's log time and bytes in order."""
    expected = by_topic(messages)
    counts = {topic: len(items) for topic, items in expected.items()}
    log_times = [log_ns for _, log_ns, _ in messages]
    start, duration = min(log_times), max(log_times) - min(log_times)
    types = {'/encoder': JOINT_STATE, '/reference': JOINT_TRAJECTORY}

    info = bag_info(path)
    assert info.storage_id == 'mcap', info.text
    assert info.messages == len(messages), info.text
    assert info.topics == {t: (types[t], n) for t, n in counts.items()}, info.text
    assert (info.start_ns, info.duration_ns) == (start, duration), info.text

    metadata = rosbag2_metadata(path)  # a bare file: its rosbag2 record decoded, as v9
    assert (metadata.version, metadata.ros_distro, metadata.custom_data) == (9, 'jazzy', {})
    assert metadata.message_count == len(messages)
    assert metadata.storage_identifier == 'mcap'
    assert metadata.starting_time.nanoseconds == start
    assert metadata.duration.nanoseconds == duration
    assert {t.topic_metadata.name: (t.topic_metadata.type, t.message_count)
            for t in metadata.topics_with_message_count} == info.topics

    assert rosbag2_types(path) == {t: types[t] for t in counts}
    assert read_with_rosbag2(path) == expected


# -- every kind of recording: file and directory, plain and compressed ------------------------
@pytest.mark.parametrize('kind', ['file', 'directory'])
@pytest.mark.parametrize('compression', ['none', 'zstd'])
def test_ros2_bag_info_and_rosbag2_py_read_each_kind_of_bag(
        tmp_path: Path, kind: str, compression: str) -> None:
    """A bare ``.mcap`` (where rosbag2 has no ``metadata.yaml`` and decodes the file's own
    ``rosbag2`` record and summary) and a bag directory, with chunks plain or zstd."""
    path = tmp_path / ('bag.mcap' if kind == 'file' else 'bag')
    messages = written_messages()
    write(path, messages, compression=compression, chunk_size=2000).close()
    check_rosbag2_sees(path, messages)
    if kind == 'directory':  # and its file alone, without the metadata.yaml beside it
        check_rosbag2_sees(path / 'bag_0.mcap', messages)


def test_a_crashed_bag_is_read_by_rosbag2_and_salvage_and_reindex_keep_it(
        tmp_path: Path) -> None:
    """A bag directory as a SIGKILL leaves it: the file cut in the middle of a chunk after its
    last flush, no summary, and the ``metadata.yaml`` of that flush. rosbag2 takes it for what
    the flush held: ``ros2 bag info`` (from metadata.yaml, and from the file alone: rosbag2's
    MCAP plugin scans an unfinished file) and rosbag2_py read exactly the flushed messages.
    ``ros2 bag reindex`` rebuilds the same metadata.yaml from the file; after ``salvage()``
    (the file finished) rosbag2 reads the same again, reindexed or not."""
    messages = written_messages(60)
    flushed = messages[:40]
    live = tmp_path / 'live'
    writer = write(live, flushed, flush_period_s=None)
    writer.flush()
    crashed = tmp_path / 'crashed'
    crashed.mkdir()
    shutil.copy(live / 'metadata.yaml', crashed / 'metadata.yaml')  # as the flush left it
    cut_at = writer.mcap_path.stat().st_size
    for topic, log_ns, data in messages[40:]:
        writer.write(topic, data, log_time_ns=log_ns, publish_time_ns=log_ns - 1000)
    writer.close()
    data = (live / 'live_0.mcap').read_bytes()
    (crashed / 'live_0.mcap').write_bytes(data[:cut_at + 300])  # a torn chunk after the flush
    flushed_yaml = yaml.safe_load((crashed / 'metadata.yaml').read_text())[METADATA_YAML_KEY]
    assert flushed_yaml['message_count'] == len(flushed)

    check_rosbag2_sees(crashed, flushed)
    check_rosbag2_sees(crashed / 'live_0.mcap', flushed)

    reindexed = tmp_path / 'reindexed'
    shutil.copytree(crashed, reindexed)
    (reindexed / 'metadata.yaml').unlink()
    ros2_bag('reindex', str(reindexed))
    check_rosbag2_sees(reindexed, flushed)
    rebuilt = yaml.safe_load((reindexed / 'metadata.yaml').read_text())[METADATA_YAML_KEY]
    for key in ('version', 'storage_identifier', 'duration', 'starting_time', 'message_count',
                'relative_file_paths'):
        assert rebuilt[key] == flushed_yaml[key], key
    assert ({t['topic_metadata']['name']: t['message_count']
             for t in rebuilt['topics_with_message_count']}
            == {t['topic_metadata']['name']: t['message_count']
                for t in flushed_yaml['topics_with_message_count']})

    report = salvage(crashed)
    assert report.message_count == len(flushed) and not report.was_finished
    check_rosbag2_sees(crashed, flushed)
    check_rosbag2_sees(crashed / 'live_0.mcap', flushed)
    (crashed / 'metadata.yaml').unlink()
    ros2_bag('reindex', str(crashed))
    check_rosbag2_sees(crashed, flushed)


def test_missing_rosbag2_fails_under_ci_and_skips_elsewhere(
        monkeypatch: pytest.MonkeyPatch) -> None:
    """Without rosbag2 (here: the modules hidden) a test that needs it skips and says why,
    but fails under CI=true, where .ci/run installs it."""
    import importlib.util

    real = importlib.util.find_spec
    monkeypatch.setattr(importlib.util, 'find_spec',
                        lambda name, *a: None if name == 'rosbag2_py' else real(name, *a))
    assert 'rosbag2_py' in (rosbag2_missing() or '')
    for ci, expected in (('true', pytest.fail.Exception), (None, pytest.skip.Exception)):
        if ci is None:
            monkeypatch.delenv('CI', raising=False)
        else:
            monkeypatch.setenv('CI', ci)
        with pytest.raises((pytest.fail.Exception, pytest.skip.Exception)) as caught:
            require_rosbag2()
        assert caught.type is expected, (ci, caught.type)
        assert 'requirements-rosbag2.txt' in str(caught.value)


# -- a lockstep run's recording ---------------------------------------------------------------
@pytest.fixture(scope='module')
def run_env(module_domain_id: int, tmp_path_factory: pytest.TempPathFactory
            ) -> dict[str, str]:
    """The nodes' and ``ros2 bag``'s environment: this module's domain, localhost, the venv
    in the ament index, this repository importable."""
    logs = tmp_path_factory.mktemp('ros_log')
    return bag_env({'ROS_DOMAIN_ID': str(module_domain_id), 'ROS_LOG_DIR': str(logs),
                    'PYTHONPATH': os.pathsep.join(
                        p for p in (str(REPO), os.environ.get('PYTHONPATH')) if p)})


MEASURED_TOPICS = {'/encoder': JointState, '/force_command': JointState,
                   '/reference': JointTrajectory}
"""What a user records first: the samples, the commands, the reference (no ground truth)."""


IN_CHARGE = {'estimator': 'kalman', 'hold_prediction': True}
"""The recorded run's controller: the package's Kalman estimator, commanding for the centre of
the hold interval (the most state an estimate depends on)."""
SHADOW_ESTIMATOR = 'eso'
"""The estimator the shadow controllers run beside it and under ``ros2 bag play``."""
SHADOW_ARGS = ('-p', 'shadow:=true', '-p', f'estimator:={SHADOW_ESTIMATOR}', '-r',
               '__node:=shadow', '-r', '/controller/state:=/shadow/state')
"""A shadow controller as a user starts one: ``ros2 run friction_control controller
--ros-args --params-file <scenario> -p shadow:=true ...`` under its own name and state
topic."""


@dataclass
class LockstepRun:
    """A lockstep run recorded twice, by its own recorder (``run --out``) and by ``ros2 bag
    record`` of :data:`MEASURED_TOPICS` beside it, with a shadow controller beside the one in
    charge."""

    scenario: Path
    bag: Path
    measured: Path
    shadow: dict[int, float]
    """The live shadow's psi_hat by sample stamp, from /shadow/state."""


def wait_for_text(process: subprocess.Popen, log: Path, text: str) -> None:
    deadline = time.monotonic() + WAIT_S
    while text not in log.read_text(errors='replace'):
        assert process.poll() is None, log.read_text(errors='replace')[-3000:]
        assert time.monotonic() < deadline, f'no {text!r} within {WAIT_S:g} s:\n' + \
            log.read_text(errors='replace')[-3000:]
        time.sleep(0.1)


def shadow_process(scenario: Path, env: dict[str, str], log: Path,
                   *args: str) -> subprocess.Popen:
    """The controller node in shadow mode, as ``ros2 run`` starts it, on the run's timing."""
    from friction_control.supervisor.processes import parameter_args, run_overrides

    overrides = run_overrides('controller', 'lockstep', LOCKSTEP_S)
    overrides.pop('use_sim_time')
    with open(log, 'wb') as stream:
        return subprocess.Popen(
            [sys.executable, '-m', 'friction_control.nodes.controller_node', '--ros-args',
             '--params-file', str(scenario), *parameter_args(overrides), *SHADOW_ARGS, *args],
            env=env, cwd=REPO, stdin=subprocess.DEVNULL, stdout=stream,
            stderr=subprocess.STDOUT, start_new_session=True)


def state_listener(node: Any, topic: str, into: dict[int, float]) -> Any:
    """Collect psi_hat by stamp from a controller state topic (the first of each stamp)."""
    from sensor_msgs.msg import JointState as State

    from friction_control.nodes.qos import QOS

    def on_state(msg: State) -> None:
        stamp = msg.header.stamp.sec * 10 ** 9 + msg.header.stamp.nanosec
        into.setdefault(stamp, msg.position[list(msg.name).index('psi_hat')])

    return node.create_subscription(State, topic, on_state, QOS)


RECORDER_GRACE_S = 5.0
"""The plant's ``startup_grace_s`` for the fixture's ``ros2 bag record`` started beside it."""


@pytest.fixture(scope='module')
def lockstep_run(run_env: dict[str, str], tmp_path_factory: pytest.TempPathFactory
                 ) -> Iterator[LockstepRun]:
    """``run <Fig. 3 scenario, IN_CHARGE> --duration 5 --out lockstep.mcap`` with ``ros2 bag
    record -s mcap --topics /encoder /force_command /reference`` and a shadow controller
    (:data:`SHADOW_ARGS`) beside it.

    rosbag2 subscribes to a topic once the graph shows its type; so that it is subscribed
    before the plant's sample 0 (the plant waits for every reader the graph shows, but knows
    nothing of one that subscribes later), a subscriber of the three topics (as a user's
    ``ros2 topic echo`` would be) is in the graph first and rosbag2 records with
    ``--include-unpublished-topics``; the run starts once rosbag2 says it is subscribed to
    all, and the shadow that it is up (its subscriptions are then in the graph, so the plant
    waits for them too). rosbag2's QoS: reliable, volatile (the nodes' publishers), 1000
    deep, so a busy moment costs nothing (``--qos-profile-overrides-path``)."""
    import threading

    import rclpy
    from rclpy.executors import SingleThreadedExecutor
    from rclpy.signals import SignalHandlerOptions

    where = tmp_path_factory.mktemp('lockstep')
    values = yaml.safe_load(scenario_path('paper_fig3_full_state').read_text())
    values['controller']['ros__parameters'].update(IN_CHARGE)
    # rosbag2 subscribed beside the pipeline: the plant sees its own side of the match only,
    # and rosbag2's side came more than the default second later under load (the first 0.2
    # to 2.2 s of /encoder missing from its bag in two of fourteen clean-clone suite runs).
    values['plant']['ros__parameters']['startup_grace_s'] = RECORDER_GRACE_S
    scenario = where / 'fig3_kalman.yaml'
    scenario.write_text(yaml.safe_dump(values))
    overrides = where / 'qos.yaml'
    overrides.write_text(yaml.safe_dump({topic: {
        'history': 'keep_last', 'depth': 1000, 'reliability': 'reliable',
        'durability': 'volatile'} for topic in MEASURED_TOPICS}))
    out, measured, log = where / 'lockstep.mcap', where / 'measured', where / 'record.log'
    context = rclpy.Context()
    rclpy.init(context=context, domain_id=int(run_env['ROS_DOMAIN_ID']),
               signal_handler_options=SignalHandlerOptions.NO)
    echo = rclpy.create_node('echo', context=context)
    for topic, msg_type in MEASURED_TOPICS.items():
        echo.create_subscription(msg_type, topic, lambda _: None, 10)
    live: dict[int, float] = {}
    state_listener(echo, '/shadow/state', live)
    executor = SingleThreadedExecutor(context=context)
    executor.add_node(echo)
    spinner = threading.Thread(target=executor.spin, daemon=True)
    spinner.start()
    with open(log, 'wb') as stream:
        record = subprocess.Popen(
            [require_rosbag2(), 'bag', 'record', '-s', 'mcap', '-o', str(measured),
             '--include-unpublished-topics', '--qos-profile-overrides-path', str(overrides),
             '--topics', *MEASURED_TOPICS], env=run_env, cwd=where, stdin=subprocess.DEVNULL,
            stdout=stream, stderr=subprocess.STDOUT, start_new_session=True)
    shadow = shadow_process(scenario, run_env, where / 'shadow.log')
    try:
        wait_for_text(record, log, 'All requested topics are subscribed')
        wait_for_text(shadow, where / 'shadow.log', 'shadow: estimating')
        # The shadow reports its health on /diagnostics beside the pipeline: the run's
        # supervisor names it (a degrading event) and is told to accept just that.
        proc = subprocess.run(
            [sys.executable, '-m', 'friction_control', 'run', str(scenario), '--duration',
             str(LOCKSTEP_S), '--out', str(out), '--allow', 'foreign_diagnostics'],
            env=run_env, cwd=REPO, capture_output=True, text=True, timeout=RUN_TIMEOUT_S)
        assert proc.returncode == 0, proc.stderr[-4000:]
        assert any('foreign_diagnostics' in line and 'shadow' in line
                   for line in proc.stderr.splitlines()), proc.stderr[-4000:]
        os.killpg(record.pid, signal.SIGINT)  # Ctrl-C: rosbag2 writes metadata.yaml
        assert record.wait(timeout=WAIT_S) == 0, log.read_text(errors='replace')[-3000:]
        # The shadow ends by itself once it answered the last sample (exit_at_end).
        assert shadow.wait(timeout=WAIT_S) == 0, (where / 'shadow.log').read_text()[-3000:]
        yield LockstepRun(scenario, out, measured, dict(live))
    finally:
        stop(record)
        stop(shadow)
        executor.shutdown()
        spinner.join(timeout=WAIT_S)
        echo.destroy_node()
        rclpy.try_shutdown(context=context)


@pytest.fixture(scope='module')
def lockstep_bag(lockstep_run: LockstepRun) -> Path:
    """The run's own recording."""
    return lockstep_run.bag


LOOP_TOPICS = ('/clock', '/encoder', '/force_command', '/reference', '/plant/ground_truth',
               '/controller/state')


def test_ros2_bag_info_and_rosbag2_py_read_a_lockstep_run_as_the_mcap_reader_does(
        lockstep_bag: Path) -> None:
    """The run's own bag: one message per sample on every loop topic, sim-time log times
    from 0 to the duration (the recorder runs on the run's /clock), and rosbag2_py reads the
    very bytes, in the same order per topic, that the mcap reader reads."""
    samples = int(round(LOCKSTEP_S * 100)) + 1
    info = bag_info(lockstep_bag)
    for topic in LOOP_TOPICS:
        assert info.topics[topic][1] == samples, info.text
    assert info.topics['/diagnostics'][1] > 0, info.text
    assert info.messages == sum(count for _, count in info.topics.values())
    assert info.start_ns == 0 and info.duration_ns == int(LOCKSTEP_S * 1e9), info.text
    ours = read_messages(lockstep_bag, list(info.topics))
    theirs = read_with_rosbag2(lockstep_bag)
    assert set(theirs) == set(info.topics)
    for topic, items in theirs.items():
        assert [log_ns for log_ns, _ in items] == [m.log_ns for m in ours[topic]], topic


def differences(got: dict[int, float], want: dict[int, float]) -> str:
    """What two psi_hat-by-stamp maps disagree on, briefly (for an assertion message)."""
    missing = sorted(set(want) - set(got))
    extra = sorted(set(got) - set(want))
    unequal = sorted(s for s in set(got) & set(want) if got[s] != want[s])
    return (f'{len(missing)} stamps missing (first {missing[:3]}), {len(extra)} extra, '
            f'{len(unequal)} unequal (first {[(s, got[s], want[s]) for s in unequal[:3]]})')


def wait_until(executor: Any, done: Any, what: str, bound_s: float = WAIT_S) -> None:
    deadline = time.monotonic() + bound_s
    while not done():
        assert time.monotonic() < deadline, f'{what} not within {bound_s:g} s'
        executor.spin_once(timeout_sec=0.05)


@pytest.fixture
def listener(run_env: dict[str, str]) -> Iterator[Any]:
    """An rclpy node on the module's domain, with its executor."""
    import rclpy
    from rclpy.executors import SingleThreadedExecutor
    from rclpy.signals import SignalHandlerOptions

    context = rclpy.Context()
    rclpy.init(context=context, domain_id=int(run_env['ROS_DOMAIN_ID']),
               signal_handler_options=SignalHandlerOptions.NO)
    node = rclpy.create_node('bag_listener', context=context)
    executor = SingleThreadedExecutor(context=context)
    executor.add_node(node)
    try:
        yield node, executor
    finally:
        executor.shutdown()
        node.destroy_node()
        rclpy.try_shutdown(context=context)


def play_paused(bag: Path, env: dict[str, str], log: Path, *args: str) -> subprocess.Popen:
    """``ros2 bag play BAG --start-paused --qos-profile-overrides-path Q ...``.

    Paused, it publishes nothing until resumed, so the readers can be matched first (a
    playback that starts at once loses its first messages to readers still being
    discovered). Its publishers are made 1000 deep, as the nodes' are: from the recorded QoS
    rosbag2 offers its default history, 10 deep, and a reliable writer that deep drops what a
    reader stalled for 10 periods has not acknowledged (seen here under load: a playback of
    the 5 s run short of messages once in ten)."""
    from friction_control.recording.rosbag2_record import qos_overrides

    overrides = log.with_name(log.stem + '_qos.yaml')
    overrides.write_text(qos_overrides(list(rosbag2_types(bag))))
    with open(log, 'wb') as out:
        return subprocess.Popen(
            [require_rosbag2(), 'bag', 'play', str(bag), '--start-paused',
             '--disable-keyboard-controls', '--qos-profile-overrides-path', str(overrides),
             *args], env=env, stdin=subprocess.DEVNULL, stdout=out,
            stderr=subprocess.STDOUT, start_new_session=True)


def wait_for_playback(executor: Any, player: subprocess.Popen, done: Any, what: str) -> None:
    """Spin until ``done()`` or, once the player has ended, until nothing more can come
    (bounded): a message lost fails the comparison after, not a timeout."""
    wait_until(executor, lambda: done() or player.poll() is not None, what, RUN_TIMEOUT_S)
    deadline = time.monotonic() + 5.0
    while not done() and time.monotonic() < deadline:
        executor.spin_once(timeout_sec=0.05)


def resume_player(node: Any, executor: Any) -> None:
    """Call the paused player's ``/rosbag2_player/resume`` service."""
    from rosbag2_interfaces.srv import Resume

    client = node.create_client(Resume, '/rosbag2_player/resume')
    wait_until(executor, client.service_is_ready, "the player's resume service")
    future = client.call_async(Resume.Request())
    wait_until(executor, future.done, 'the player resuming')


def stop(process: subprocess.Popen) -> None:
    """Ctrl-C to a process still running, then kill what is left; reap it."""
    if process.poll() is None:
        os.killpg(process.pid, signal.SIGINT)
        try:
            process.wait(timeout=20)
        except subprocess.TimeoutExpired:
            os.killpg(process.pid, signal.SIGKILL)
            process.wait(timeout=20)


def test_ros2_bag_play_reproduces_the_recorded_stream(
        lockstep_bag: Path, run_env: dict[str, str], listener: Any, tmp_path: Path) -> None:
    """``ros2 bag play`` of the lockstep recording, every topic to a subscriber matched
    before playback starts (the player's QoS: the recorded reliable and volatile, 1000 deep,
    see :func:`play_paused`): every message arrives, once, with the recorded bytes (so its
    stamps), in the recorded order per topic; and across topics in the bag's order (sorted by
    when the player sent them, their log times in the bag never go back)."""
    from rclpy.qos import DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy

    from friction_control.nodes.process import WithMessageInfo
    from friction_control.nodes.recorder_node import message_class

    node, executor = listener
    types = rosbag2_types(lockstep_bag)
    recorded = read_with_rosbag2(lockstep_bag)
    received: dict[str, list[tuple[int, bytes]]] = {topic: [] for topic in types}

    def on_message(topic: str, data: bytes, info: dict[str, Any]) -> None:
        received[topic].append((int(info['source_timestamp']), bytes(data)))

    qos = QoSProfile(history=HistoryPolicy.KEEP_ALL, reliability=ReliabilityPolicy.RELIABLE,
                     durability=DurabilityPolicy.VOLATILE)
    subscriptions = [node.create_subscription(
        message_class(type_name), topic, WithMessageInfo(functools.partial(on_message, topic)),
        qos, raw=True) for topic, type_name in types.items()]
    player = play_paused(lockstep_bag, run_env, tmp_path / 'play.log')
    try:
        wait_until(executor, lambda: all(s.get_publisher_count() for s in subscriptions),
                   "the player's publishers matching every topic")
        resume_player(node, executor)
        total = sum(len(items) for items in recorded.values())
        wait_for_playback(executor, player, lambda: sum(map(len, received.values())) >= total,
                          f'{total} messages played')
        assert player.wait(timeout=WAIT_S) == 0, (tmp_path / 'play.log').read_text()
        for _ in range(20):  # anything more (a repeat) would come now
            executor.spin_once(timeout_sec=0.01)
    finally:
        stop(player)
    assert {t: len(m) for t, m in received.items()} == {t: len(m) for t, m in recorded.items()}
    for topic, items in recorded.items():
        assert [data for _, data in received[topic]] == [data for _, data in items], topic
    # The stamps are in the bytes; decoded, the loop topics hold sample k's stamp k Delta.
    for topic in ('/encoder', '/force_command', '/controller/state'):
        stamps = [decode(data, types[topic]).header.stamp for _, data in received[topic]]
        assert [s.sec * 10 ** 9 + s.nanosec for s in stamps] == [
            k * 10_000_000 for k in range(len(stamps))], topic
    log_time = {(topic, data): log_ns for topic, items in recorded.items()
                for log_ns, data in items}
    sent = sorted((sent_ns, log_time[(topic, data)]) for topic, items in received.items()
                  for sent_ns, data in items)
    played = [log_ns for _, log_ns in sent]
    assert played == sorted(played), "the player sent messages out of the bag's order"


# -- report on what a user records first -----------------------------------------------------
def test_report_of_a_ros2_bag_record_of_the_measured_topics(
        lockstep_run: LockstepRun, tmp_path: Path) -> None:
    """``ros2 bag record /encoder /force_command /reference`` of a lockstep run, no ground
    truth and no controller state: ``report`` gives what these topics allow, the same bit
    for bit as from the run's full recording and from ``simulate``: the tracking error of
    the measured position, the force statistics, the timing (lockstep: the stamps are sim
    time, though no /clock was recorded); and says which metrics need ground truth (None)."""
    from friction_control.commands.report import report
    from friction_control.recording.reader import GROUND_TRUTH_METRICS
    from friction_control.sim.metrics import compute_metrics
    from friction_control.sim.scenario import Scenario
    from friction_control.sim.simulation import simulate

    samples = int(round(LOCKSTEP_S * 100)) + 1
    info = bag_info(lockstep_run.measured)
    assert info.topics == {'/encoder': (JOINT_STATE, samples),
                           '/force_command': (JOINT_STATE, samples),
                           '/reference': (JOINT_TRAJECTORY, samples)}, info.text
    measured = report(lockstep_run.measured, tmp_path / 'measured')
    full = report(lockstep_run.bag, tmp_path / 'full')
    sim = simulate(Scenario.from_file(lockstep_run.scenario), duration=LOCKSTEP_S)
    want = compute_metrics({**sim, 'x': sim['x_meas']})
    assert measured['rms_measured_tracking_error_m'] == full[
        'rms_measured_tracking_error_m'] == want['rms_tracking_error_m']
    assert measured['max_measured_tracking_error_m'] == full[
        'max_measured_tracking_error_m'] == want['max_tracking_error_m']
    for key in ('window_start_s', 'window_end_s', 'samples', 'rms_control_force_n',
                'control_total_variation_n'):
        assert measured[key] == full[key] == want[key], key
    assert measured['needs_ground_truth'] == list(GROUND_TRUTH_METRICS)
    assert all(measured[key] is None for key in GROUND_TRUTH_METRICS)
    assert all(full[key] is not None for key in GROUND_TRUTH_METRICS)
    assert 'needs_ground_truth' not in full
    assert any('/plant/ground_truth' in note and 'x_meas - y' in note
               for note in measured['notes']), measured['notes']
    assert measured['timing']['mode'] == 'lockstep' and measured['timing']['sim_time_stamps']
    assert not measured['timing']['clock_recorded']
    assert set(measured['figures']) == {'tracking'}  # no estimate recorded: no Fig. 4


# -- recordings that evaluate estimators: replay, shadow live and under ros2 bag play ---------
def test_replay_of_the_estimator_in_charge_gives_its_recorded_psi_hat_bit_for_bit(
        lockstep_run: LockstepRun) -> None:
    """``replay`` of the run's own controller (the Kalman estimator with hold prediction) on
    its recording: every psi_hat the controller published, exactly, from the recorded
    samples, efforts and references (the same float64 inputs through the same code)."""
    from friction_control.recording.replay import replay_recording
    from friction_control.sim.scenario import Scenario

    samples = int(round(LOCKSTEP_S * 100)) + 1
    recording, result, metrics = replay_recording(lockstep_run.bag,
                                                  Scenario.from_file(lockstep_run.scenario))
    assert metrics['samples_replayed'] == samples and metrics['estimator_resets'] == 0
    assert metrics['psi_hat_identical_samples'] == metrics['psi_hat_compared_samples'] == samples
    assert metrics['rms_estimation_error_n'] == metrics['recorded_rms_estimation_error_n']
    assert recording.recorded['psi_hat'].all()


def test_a_shadow_controller_live_and_under_ros2_bag_play_equals_the_offline_replay(
        lockstep_run: LockstepRun, run_env: dict[str, str], listener: Any,
        tmp_path: Path) -> None:
    """The ESO in shadow mode beside the controller in charge during the run, and again
    under ``ros2 bag play --clock`` of the run's recording (``use_sim_time``), published on
    /shadow/state what ``replay --estimator eso`` computes from the file: every sample's
    psi_hat, bit for bit. The shadow commands nothing: during playback the player alone
    publishes /force_command."""
    from friction_control.recording.replay import estimator_scenario, replay_recording

    samples = int(round(LOCKSTEP_S * 100)) + 1
    _, offline, metrics = replay_recording(
        lockstep_run.bag, estimator_scenario(lockstep_run.scenario, SHADOW_ESTIMATOR))
    assert metrics['samples_replayed'] == samples
    expected = dict(zip(offline.stamps_ns.tolist(), offline.psi_hat.tolist()))
    assert metrics['psi_hat_identical_samples'] < samples  # not the estimator in charge's
    assert lockstep_run.shadow == expected, differences(lockstep_run.shadow, expected)

    node, executor = listener
    played: dict[int, float] = {}
    state_listener(node, '/shadow/state', played)
    shadow = shadow_process(lockstep_run.scenario, run_env, tmp_path / 'shadow.log',
                            '-p', 'use_sim_time:=true')
    player = play_paused(lockstep_run.bag, run_env, tmp_path / 'play.log', '--clock', '100')
    try:
        wait_for_text(shadow, tmp_path / 'shadow.log', 'shadow: estimating')
        wait_until(executor, lambda: node.count_publishers('/encoder') == 1
                   and node.count_publishers('/force_command') >= 1
                   and node.count_subscribers('/encoder') >= 1
                   and node.count_publishers('/shadow/state') == 1,
                   'the player and the shadow in the graph')
        grace = time.monotonic() + 2.0  # their endpoints match within this (as the plant's)
        while time.monotonic() < grace:
            executor.spin_once(timeout_sec=0.05)
        # Asked while the player is paused and so surely still in the graph: once the last
        # message is out it leaves, and its publisher with it (seen in CI).
        commanders = [info.node_name for info in
                      node.get_publishers_info_by_topic('/force_command')]
        assert commanders == ['rosbag2_player'], commanders  # none from the shadow
        resume_player(node, executor)
        wait_for_playback(executor, player, lambda: len(played) >= samples,
                          f'{samples} shadow states')
        assert player.wait(timeout=WAIT_S) == 0, (tmp_path / 'play.log').read_text()
        assert shadow.wait(timeout=WAIT_S) == 0, (tmp_path / 'shadow.log').read_text()[-3000:]
    finally:
        stop(player)
        stop(shadow)
    assert played == expected, differences(played, expected)
    log = (tmp_path / 'shadow.log').read_text()
    assert 'commanding nothing' in log and 'Traceback' not in log
