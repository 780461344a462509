"""Bare rclpy ping-pong: the DDS ceiling the lockstep pipeline is measured against.

Two (or more) OS processes pass one ``sensor_msgs/JointState`` around a ring of topics with the
nodes' QoS (publishers reliable, keep_last 1000, transient local; subscriptions the same but
volatile, :mod:`friction_control.nodes.qos`): member 0 publishes on ``/ring_0``, member
``i`` echoes ``/ring_{i-1}`` to ``/ring_i`` and member 0 answers ``/ring_{n-1}`` by sending the
next message. With ``hops=2`` that is a ping-pong, the least a lockstep sample can cost (the
plant's sample out, the command back: the pipeline's critical path).

No numerics and no node logic: only ``rclpy`` callbacks, so the ratio
``pipeline samples/s / round trips/s`` says how much of the ceiling the package keeps. Every
member also reports the CPU time it used during the measured round trips, so the CPU cost of
one round trip (a take and a publish per member) can be set against the pipeline's CPU per
sample.

Run ``python -m friction_control.commands.rigs.pingpong --hops 2 --count 2000`` for the figure as
JSON.
"""
from __future__ import annotations

import argparse
import json
import os
import statistics
import subprocess
import sys
import time
from dataclasses import dataclass
from typing import Any, Callable, Sequence

EXECUTORS = ('single', 'events')


def ros_env(domain_id: int, *, discovery_range: str = 'LOCALHOST',
            static_peers: str | None = None, base: dict[str, str] | None = None
            ) -> dict[str, str]:
    """Environment for a ROS process kept on one domain (and this host, by default)."""
    env = dict(os.environ if base is None else base)
    env['ROS_DOMAIN_ID'] = str(domain_id)
    env['ROS_AUTOMATIC_DISCOVERY_RANGE'] = discovery_range
    if static_peers:
        env['ROS_STATIC_PEERS'] = static_peers
    else:
        env.pop('ROS_STATIC_PEERS', None)
    env.setdefault('RMW_IMPLEMENTATION', 'rmw_fastrtps_cpp')
    env['PYTHONUNBUFFERED'] = '1'
    return env


def _make_executor(kind: str, context):  # noqa: ANN001, ANN202
    if kind == 'events':
        from rclpy.experimental import EventsExecutor
        return EventsExecutor(context=context)
    from rclpy.executors import SingleThreadedExecutor
    return SingleThreadedExecutor(context=context)


def measuring_node(name: str, executor_kind: str, cpus: Sequence[int] = ()
                   ) -> tuple[Any, Any]:
    """The node and executor of a measuring process (a ring member, a bare-loop role), in a
    context of its own, the process pinned to ``cpus`` first (empty: not pinned)."""
    from friction_control.nodes.timing import pin_process
    pin_process(cpus)
    import rclpy
    from rclpy.node import Node
    context = rclpy.Context()
    rclpy.init(context=context)
    node = Node(name, context=context)
    executor = _make_executor(executor_kind, context)
    executor.add_node(node)
    return node, executor


def probe(executor: Any, send: Callable[[], None], answered: Callable[[], bool],
          deadline: float) -> None:
    """Send the first message every 0.2 s, spinning in between, until it is answered (the
    loop is closed: discovery done) or ``deadline`` (monotonic s) passes."""
    while not answered() and time.monotonic() < deadline:
        send()
        end = time.monotonic() + 0.2
        while not answered() and time.monotonic() < end:
            executor.spin_once(timeout_sec=0.05)


def run_member(node: Any, executor: Any, measure: Callable[[], int]) -> int:
    """Run a measuring process's ``measure``, then tear its node down; the exit code (130 on
    Ctrl-C). After ``measure`` the process waits a moment so its stop marker leaves before
    the participant goes."""
    import rclpy
    context = node.context
    try:
        code = measure()
        time.sleep(0.2)
    except KeyboardInterrupt:
        code = 130
    finally:
        executor.shutdown()
        node.destroy_node()
        rclpy.try_shutdown(context=context)
    return code


def member(index: int, hops: int, count: int, warmup: int, executor_kind: str,
           timeout_s: float, cpus: Sequence[int] = ()) -> int:
    """Run one ring member in this process; member 0 prints the figures as one JSON line.

    :param cpus: pin the process to these CPUs first (as the nodes' ``cpu_affinity``).
    """
    node, executor = measuring_node(f'ring_{index}', executor_kind, cpus)
    from sensor_msgs.msg import JointState

    from friction_control.nodes.qos import QOS, SUBSCRIPTION_QOS

    pub = node.create_publisher(JointState, f'/ring_{index}', QOS)
    state = {'done': False, 'rtt': [], 'sent_at': 0.0, 'next': 0, 'started': 0.0,
             'elapsed': 0.0, 'cpu_start': None, 'cpu_s': None}

    def cpu_window(seq: int) -> None:
        """CPU time (user + system) of this process from round trip ``warmup`` to the last."""
        if seq == warmup and state['cpu_start'] is None:
            state['cpu_start'] = process_cpu_s()
        elif seq == warmup + count and state['cpu_start'] is not None:
            state['cpu_s'] = process_cpu_s() - state['cpu_start']

    def stamp(msg: JointState, seq: int) -> None:
        msg.header.stamp.sec = seq // 1_000_000
        msg.header.stamp.nanosec = seq % 1_000_000

    def seq_of(msg: JointState) -> int:
        return msg.header.stamp.sec * 1_000_000 + msg.header.stamp.nanosec

    def send(seq: int) -> None:
        msg = JointState()
        msg.name = ['stage']
        msg.position = [float(seq)]
        msg.velocity = [0.0]
        msg.effort = [0.0]
        stamp(msg, seq)
        state['sent_at'] = time.perf_counter()
        pub.publish(msg)

    if index == 0:
        def on_return(msg: JointState) -> None:
            seq = seq_of(msg)
            if msg.header.frame_id == 'stop' or seq != state['next']:
                return  # a stale warm-up probe, or the stop marker coming round
            now = time.perf_counter()
            cpu_window(seq)
            if seq == warmup:
                state['started'] = now
            elif seq > warmup:
                state['rtt'].append(now - state['sent_at'])
            if seq == warmup + count:
                state['elapsed'] = now - state['started']
                state['done'] = True
                return
            state['next'] = seq + 1
            send(seq + 1)
    else:
        def on_return(msg: JointState) -> None:
            cpu_window(seq_of(msg))
            pub.publish(msg)
            if msg.header.frame_id == 'stop':
                state['done'] = True

    node.create_subscription(JointState, f'/ring_{(index - 1) % hops}', on_return,
                             SUBSCRIPTION_QOS)

    def measure() -> int:
        code = 0
        deadline = time.monotonic() + timeout_s
        if index == 0:
            # Probe until the ring is closed (discovery), then run the measured round trips.
            probe(executor, lambda: send(0), lambda: state['next'] > 0, deadline)
        while not state['done'] and time.monotonic() < deadline:
            executor.spin_once(timeout_sec=0.1)
        if index == 0:
            stop = JointState()
            stop.header.frame_id = 'stop'
            pub.publish(stop)
            if not state['done']:
                print(json.dumps({'error': f'ring of {hops} did not complete {count} round '
                                           f'trips in {timeout_s} s',
                                  'completed': max(0, state['next'] - warmup)}), flush=True)
                code = 1
            else:
                rtt = sorted(state['rtt'])
                print(json.dumps({
                    'hops': hops, 'round_trips': count, 'executor': executor_kind,
                    'elapsed_s': state['elapsed'],
                    'round_trips_per_s': count / state['elapsed'],
                    'rtt_p50_us': 1e6 * rtt[len(rtt) // 2],
                    'rtt_p99_us': 1e6 * rtt[min(len(rtt) - 1, int(0.99 * len(rtt)))],
                    'rtt_mean_us': 1e6 * statistics.fmean(rtt),
                    'cpu_s': state['cpu_s']}), flush=True)
        elif not state['done']:
            code = 1
        else:
            print(json.dumps({'member': index, 'cpu_s': state['cpu_s']}), flush=True)
        return code

    return run_member(node, executor, measure)


def process_cpu_s() -> float:
    """CPU seconds of this process, all threads (CLOCK_PROCESS_CPUTIME_ID: nanoseconds, where
    ``os.times`` counts 10 ms ticks, too coarse for a short window: a role read 0)."""
    return time.process_time()


@dataclass
class RingResult:
    """Figures of one ring run (member 0's JSON plus the exit codes)."""

    figures: dict
    exit_codes: list[int]

    @property
    def ok(self) -> bool:
        return 'error' not in self.figures and all(c == 0 for c in self.exit_codes)


def run_ring(*, hops: int = 2, count: int = 2000, warmup: int = 200, domain_id: int = 77,
             executor: str = 'single', timeout_s: float = 120.0,
             prefixes: Sequence[Sequence[str]] | None = None,
             envs: Sequence[dict[str, str]] | None = None,
             cpus: Sequence[int] = ()) -> RingResult:
    """Start ``hops`` member processes and return member 0's figures.

    A ring that does not finish within ``timeout_s`` (plus a margin) is killed and reported
    as an error result, not raised.

    :param prefixes: per member, a command prefix (e.g. ``['ip', 'netns', 'exec', 'a']``) so
        members can run in different network namespaces; default none.
    :param envs: per member, the environment; default :func:`ros_env` on ``domain_id``.
    :param cpus: pin every member to these CPUs (empty: no pinning).
    """
    commands = []
    for i in range(hops):
        prefix = list(prefixes[i]) if prefixes else []
        cmd = prefix + [sys.executable, '-m', 'friction_control.commands.rigs.pingpong',
                        '--member', str(i),
                        '--hops', str(hops), '--count', str(count), '--warmup', str(warmup),
                        '--executor', executor, '--timeout', str(timeout_s)]
        if cpus:
            cmd += ['--cpus', ','.join(str(c) for c in cpus)]
        commands.append((cmd, envs[i] if envs else ros_env(domain_id)))
    figures, others, codes = run_processes(commands, timeout_s)
    if 'error' not in figures:
        cpu = [figures.get('cpu_s')] + [o.get('cpu_s') if o else None for o in others]
        figures['cpu_s_per_member'] = cpu
        if all(c is not None for c in cpu):
            figures['cpu_us_per_round_trip'] = 1e6 * sum(cpu) / count
    return RingResult(figures, codes)


def run_processes(commands: Sequence[tuple[list[str], dict[str, str]]], timeout_s: float,
                  *, margin_s: float = 30.0) -> tuple[dict, list[dict | None], list[int]]:
    """Run measuring processes: the first one measures and prints its figures as its last
    JSON line, the others serve it and print theirs (e.g. CPU time) when it ends.

    The others start first, so the first finds them listening. Returns the first's figures
    (an ``error`` entry when it printed none, or did not end within ``timeout_s`` plus
    ``margin_s`` and was killed), the others' last JSON lines (None where there is none) and the
    exit codes, the first's first. Nothing is left running.

    :param commands: (argv, environment) per process.
    """
    procs: list[subprocess.Popen] = []
    try:
        for cmd, env in reversed(commands):
            procs.append(subprocess.Popen(cmd, env=env, stdout=subprocess.PIPE,
                                          stderr=subprocess.PIPE, text=True))
        procs.reverse()
        try:
            out, err = procs[0].communicate(timeout=timeout_s + margin_s)
        except subprocess.TimeoutExpired:
            procs[0].kill()
            procs[0].communicate()
            return ({'error': f'{_name(commands[0][0])} still running {timeout_s + margin_s:g} '
                              f's after the start: killed'}, [], [procs[0].returncode])
        codes = [procs[0].returncode]
        others: list[dict | None] = []
        for p in procs[1:]:
            try:
                p_out, _ = p.communicate(timeout=10)
            except subprocess.TimeoutExpired:
                p.terminate()
                p_out, _ = p.communicate(timeout=10)
            codes.append(p.returncode)
            found = _json_lines(p_out)
            others.append(found[-1] if found else None)
        lines = _json_lines(out)
        figures = lines[-1] if lines else {'error': f'no figures; stderr: {err}'}
        return figures, others, codes
    finally:
        for p in procs:
            if p.poll() is None:
                p.kill()
                p.wait()


def _json_lines(text: str) -> list[dict]:
    return [json.loads(line) for line in text.splitlines() if line.startswith('{')]


def _name(argv: Sequence[str]) -> str:
    """A measuring process's name for messages: its module and role (``--member 0``)."""
    return ' '.join(argv[argv.index('-m') + 1:][:3]) if '-m' in argv else argv[0]


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split('\n\n')[0])
    parser.add_argument('--member', type=int, default=None,
                        help='internal: run ring member N in this process')
    parser.add_argument('--hops', type=int, default=2, help='processes in the ring (2: ping-pong)')
    parser.add_argument('--count', type=int, default=2000, help='measured round trips')
    parser.add_argument('--warmup', type=int, default=200, help='unmeasured round trips first')
    parser.add_argument('--executor', choices=EXECUTORS, default='single')
    parser.add_argument('--domain', type=int, default=77, help='ROS_DOMAIN_ID')
    parser.add_argument('--timeout', type=float, default=120.0, help='give up after (s)')
    parser.add_argument('--cpus', default='',
                        help='pin every member to these CPUs, comma-separated (e.g. 0)')
    args = parser.parse_args(argv)
    if args.hops < 2:
        parser.error('--hops must be >= 2')
    try:
        cpus = [int(c) for c in args.cpus.split(',') if c.strip()]
    except ValueError:
        parser.error(f'--cpus: expected comma-separated CPU numbers, got {args.cpus!r}')
    if args.member is not None:
        return member(args.member, args.hops, args.count, args.warmup, args.executor,
                      args.timeout, cpus)
    result = run_ring(hops=args.hops, count=args.count, warmup=args.warmup,
                      domain_id=args.domain, executor=args.executor, timeout_s=args.timeout,
                      cpus=cpus)
    print(json.dumps({**result.figures, 'exit_codes': result.exit_codes}, indent=2))
    return 0 if result.ok else 1


if __name__ == '__main__':
    sys.exit(main())
