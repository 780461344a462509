"""Helpers for the fault tests: two hosts as network namespaces, UDP loss, message mangling.

* :func:`two_hosts` builds two network namespaces joined by a veth pair (private addresses
  10.200.x.1/.2 that exist only inside them), optionally with an nftables rule that drops a
  random share of the UDP packets entering one of them, and always removes both in ``finally``.
  :func:`namespaces_unavailable` says why that cannot be done here (not root, no ``ip`` or
  ``nft``, namespaces refused), so a test can skip with the reason instead of passing silently.
* :class:`Mangler` drops, duplicates and reorders a stream deterministically from a seed;
  ``python -m friction_control.faults relay`` runs it as a ROS node between two topics (the
  plant's ``/encoder`` remapped to a raw topic, the controller reading the relay's output).
* :func:`bad_commands`, :func:`bad_encoder_samples`: malformed messages a node must survive.
* :class:`Rig`: the nodes as OS processes, like ``run`` (the runner's command lines and
  environment), but each one started, killed, paused, restarted or given extra ``--ros-args``
  on its own, with an optional in-process collector; what fault tests and ``bench`` need.

DDS between the namespaces must really cross the veth: Fast DDS would otherwise use shared
memory (``/dev/shm`` is common to both namespaces), bypassing the drop rule, so
:meth:`Host.ros_env` restricts Fast DDS to UDPv4 and the tests check the rule's counters.
"""
from __future__ import annotations

import argparse
import json
import math
import os
import random
import re
import shutil
import signal
import subprocess
import sys
import time
from contextlib import contextmanager
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Callable, Iterator, Sequence

NFT_TABLE = 'friction_control_faults'


# -- network namespaces ------------------------------------------------------------------------
def _run(cmd: Sequence[str], *, check: bool = True, input_text: str | None = None
         ) -> subprocess.CompletedProcess:
    return subprocess.run(list(cmd), check=check, capture_output=True, text=True,
                          input=input_text, timeout=30)


SBIN_DIRS = ('/usr/sbin', '/sbin')
"""Where iproute2 and nftables install ``ip`` and ``nft``."""


def namespaces_unavailable() -> str | None:
    """Why two-host tests cannot run here, or None when they can.

    Tries to create (and removes) a throwaway namespace, since being root is not enough in
    every container.
    """
    if os.geteuid() != 0:
        return 'network namespaces need root (not running as root)'
    # ip and nft live in /usr/sbin, which a minimal PATH (cron, env -i, some CI) leaves out;
    # root may run them from there, and the namespaces' commands inherit this PATH.
    path = os.environ.get('PATH', '').split(os.pathsep)
    os.environ['PATH'] = os.pathsep.join(path + [d for d in SBIN_DIRS if d not in path])
    for tool, package in (('ip', 'iproute2'), ('nft', 'nftables')):
        if shutil.which(tool) is None:
            return f'{tool!r} not found (install {package})'
    probe = f'fcprobe{os.getpid()}'
    try:
        result = _run(['ip', 'netns', 'add', probe], check=False)
        if result.returncode != 0:
            return f'cannot create a network namespace: {result.stderr.strip()}'
        result = _run(['ip', 'netns', 'exec', probe, 'nft', 'list', 'ruleset'], check=False)
        if result.returncode != 0:
            return f'nftables unusable in a namespace: {result.stderr.strip()}'
    finally:
        _run(['ip', 'netns', 'del', probe], check=False)
    return None


@dataclass
class Host:
    """One namespace of :func:`two_hosts`: its name, veth and address."""

    netns: str
    interface: str
    address: str
    peer_address: str

    @property
    def prefix(self) -> list[str]:
        """Command prefix that runs a program in this namespace."""
        return ['ip', 'netns', 'exec', self.netns]

    def run(self, *cmd: str, check: bool = True) -> subprocess.CompletedProcess:
        return _run(self.prefix + list(cmd), check=check)

    def ros_env(self, domain_id: int, base: dict[str, str] | None = None,
                profile: str | Path | None = None) -> dict[str, str]:
        """Environment for a ROS process here that talks to the other namespace over UDP.

        ``SUBNET`` discovery (multicast on the veth) plus the peer as a static peer (unicast
        discovery in case multicast is lost), and Fast DDS limited to UDPv4 so no sample
        takes the shared-memory shortcut around the veth. ``profile``: a Fast DDS XML file
        (see :func:`write_fastdds_profile`).
        """
        env = dict(os.environ if base is None else base)
        if profile is not None:
            env['FASTRTPS_DEFAULT_PROFILES_FILE'] = str(profile)
        env['ROS_DOMAIN_ID'] = str(domain_id)
        env['ROS_AUTOMATIC_DISCOVERY_RANGE'] = 'SUBNET'
        env['ROS_STATIC_PEERS'] = self.peer_address
        env['FASTDDS_BUILTIN_TRANSPORTS'] = 'UDPv4'
        env['RMW_IMPLEMENTATION'] = 'rmw_fastrtps_cpp'
        env['PYTHONUNBUFFERED'] = '1'
        return env


FASTDDS_PROFILE = """<?xml version="1.0" encoding="UTF-8" ?>
<profiles xmlns="http://www.eprosima.com/XMLSchemas/fastRTPS_Profiles">
  <publisher profile_name="friction_control_lossy_link" is_default_profile="true">
    <times>
      <heartbeatPeriod><sec>0</sec><nanosec>{heartbeat_ns}</nanosec></heartbeatPeriod>
    </times>
  </publisher>
</profiles>
"""


def write_fastdds_profile(path: str | Path, heartbeat_ms: float = 20.0) -> Path:
    """A Fast DDS profile with a short writer heartbeat period, for reliable topics on a lossy
    link.

    A reliable reader asks for a lost sample only when a heartbeat tells it one exists; Fast
    DDS's default period (3 s) turns every lost UDP packet into seconds of stall, and since
    delivery is in order, every later sample waits too (measured: 5 % loss cut a ping-pong
    across the veth from 775 to under 10 round trips/s; with 20 ms, 260).
    """
    path = Path(path)
    path.write_text(FASTDDS_PROFILE.format(heartbeat_ns=int(heartbeat_ms * 1e6)))
    return path


@dataclass
class TwoHosts:
    """Two namespaces ``a`` and ``b`` joined by one veth pair."""

    a: Host
    b: Host
    drop_rules: list[tuple[Host, str]] = field(default_factory=list)

    def add_udp_drop(self, host: Host, percent: float, hook: str = 'input') -> None:
        """Drop ``percent`` % of the UDP packets in ``host``'s ``hook`` (input or output) at
        random (nftables ``numgen random mod 100 < percent``), counting what passes and what
        is dropped."""
        if hook not in ('input', 'output'):
            raise ValueError(f'hook must be input or output, got {hook!r}')
        if not 0 <= percent <= 100 or percent != int(percent):
            raise ValueError(f'percent must be an integer in [0, 100], got {percent}')
        ruleset = (f'table inet {NFT_TABLE} {{\n'
                   f'  chain {hook} {{\n'
                   f'    type filter hook {hook} priority 0; policy accept;\n'
                   f'    meta l4proto udp numgen random mod 100 < {int(percent)} counter drop\n'
                   f'    meta l4proto udp counter accept\n'
                   f'  }}\n'
                   f'}}\n')
        result = _run(host.prefix + ['nft', '-f', '-'], check=False, input_text=ruleset)
        if result.returncode != 0:
            raise RuntimeError(f'nft failed in {host.netns}: {result.stderr.strip()}')
        self.drop_rules.append((host, hook))

    def udp_counters(self, host: Host) -> dict[str, int]:
        """Packets the drop rule dropped and accepted in ``host`` so far."""
        result = _run(host.prefix + ['nft', '-j', 'list', 'table', 'inet', NFT_TABLE])
        data = json.loads(result.stdout)
        counts: list[int] = []
        for item in data.get('nftables', []):
            rule = item.get('rule')
            if not rule:
                continue
            for expr in rule.get('expr', []):
                if 'counter' in expr:
                    counts.append(int(expr['counter']['packets']))
        dropped, accepted = (counts + [0, 0])[:2]
        return {'dropped': dropped, 'accepted': accepted}


@contextmanager
def two_hosts(subnet: int = 7, tag: str | None = None) -> Iterator[TwoHosts]:
    """Two network namespaces joined by a veth pair, 10.200.<subnet>.1/24 and .2/24.

    Both namespaces (and with them the veth pair and any nftables rules in them) are deleted
    in ``finally``, whatever happens inside the block.
    """
    if not 0 <= subnet <= 255:
        raise ValueError(f'subnet must be in [0, 255], got {subnet}')
    tag = tag or f'{os.getpid() % 100000}'
    names = (f'fca{tag}', f'fcb{tag}')
    veths = (f'fcva{tag}'[:15], f'fcvb{tag}'[:15])
    addrs = (f'10.200.{subnet}.1', f'10.200.{subnet}.2')
    created: list[str] = []
    try:
        for ns in names:
            _run(['ip', 'netns', 'add', ns])
            created.append(ns)
        _run(['ip', 'link', 'add', veths[0], 'netns', names[0], 'type', 'veth', 'peer', 'name',
              veths[1], 'netns', names[1]])
        for ns, veth, addr in zip(names, veths, addrs):
            _run(['ip', '-n', ns, 'link', 'set', 'lo', 'up'])
            _run(['ip', '-n', ns, 'addr', 'add', f'{addr}/24', 'dev', veth])
            _run(['ip', '-n', ns, 'link', 'set', veth, 'up', 'multicast', 'on'])
            # DDS discovery is multicast (239.255.0.1): route it onto the veth.
            _run(['ip', '-n', ns, 'route', 'add', '224.0.0.0/4', 'dev', veth])
        yield TwoHosts(a=Host(names[0], veths[0], addrs[0], addrs[1]),
                       b=Host(names[1], veths[1], addrs[1], addrs[0]))
    finally:
        for ns in created:
            _run(['ip', 'netns', 'del', ns], check=False)


# -- deterministic message faults --------------------------------------------------------------
class Mangler:
    """Drop, duplicate and hold back items of a stream, deterministically from a seed.

    For each input item: with probability ``drop`` it is lost; otherwise with probability
    ``reorder`` it is held back and emitted after the next item that passes (so the two swap);
    otherwise it is emitted, and with probability ``duplicate`` emitted twice. The decisions
    depend only on the seed and the item's position, so a test run is reproducible.
    """

    def __init__(self, *, drop: float = 0.0, duplicate: float = 0.0, reorder: float = 0.0,
                 seed: int = 0) -> None:
        for name, p in (('drop', drop), ('duplicate', duplicate), ('reorder', reorder)):
            if not 0.0 <= p <= 1.0:
                raise ValueError(f'{name} probability must be in [0, 1], got {p}')
        self.drop, self.duplicate, self.reorder = drop, duplicate, reorder
        self._rng = random.Random(seed)
        self._held: Any = None
        self.counts = {'in': 0, 'dropped': 0, 'duplicated': 0, 'reordered': 0, 'out': 0}

    def feed(self, item: Any) -> list[Any]:
        """The items to emit, in order, after receiving ``item``."""
        self.counts['in'] += 1
        u_drop, u_reorder, u_dup = (self._rng.random() for _ in range(3))
        if u_drop < self.drop:
            self.counts['dropped'] += 1
            return []
        if self._held is None and u_reorder < self.reorder:
            self._held = item
            self.counts['reordered'] += 1
            return []
        out = [item]
        if u_dup < self.duplicate:
            out.append(item)
            self.counts['duplicated'] += 1
        if self._held is not None:
            out.append(self._held)
            self._held = None
        self.counts['out'] += len(out)
        return out


def relay_main(argv: list[str] | None = None) -> int:
    """``relay``: a ROS node copying one JointState topic to another through a Mangler."""
    parser = argparse.ArgumentParser(prog='python -m friction_control.faults relay')
    parser.add_argument('--input', default='/encoder_raw')
    parser.add_argument('--output', default='/encoder')
    parser.add_argument('--drop', type=float, default=0.1)
    parser.add_argument('--duplicate', type=float, default=0.03)
    parser.add_argument('--reorder', type=float, default=0.03)
    parser.add_argument('--seed', type=int, default=1)
    args, ros_args = parser.parse_known_args(argv)
    import rclpy
    from rclpy.executors import ExternalShutdownException
    from rclpy.node import Node
    from sensor_msgs.msg import JointState

    from .nodes.common import QOS, SUBSCRIPTION_QOS

    rclpy.init(args=ros_args)
    node = Node('encoder_relay')
    mangler = Mangler(drop=args.drop, duplicate=args.duplicate, reorder=args.reorder,
                      seed=args.seed)
    pub = node.create_publisher(JointState, args.output, QOS)

    def on_msg(msg: JointState) -> None:
        for out in mangler.feed(msg):
            pub.publish(out)

    node.create_subscription(JointState, args.input, on_msg, SUBSCRIPTION_QOS)
    try:
        rclpy.spin(node)
    except (KeyboardInterrupt, ExternalShutdownException):
        pass
    finally:
        print(json.dumps({'relay': mangler.counts}), flush=True)
        node.destroy_node()
        rclpy.try_shutdown()
    return 0


# -- malformed messages ------------------------------------------------------------------------
def bad_commands(joint: str = 'stage') -> list[tuple[str, Callable[[], Any]]]:
    """``(what, make_message)`` for force commands a plant must drop (or clamp) safely."""
    from sensor_msgs.msg import JointState

    def cmd(effort: Sequence[float], name: Sequence[str] = (joint,)) -> Callable[[], Any]:
        def make() -> JointState:
            msg = JointState()
            msg.name = list(name)
            msg.effort = [float(e) for e in effort]
            return msg
        return make

    return [('nan', cmd([math.nan])), ('inf', cmd([math.inf])), ('-inf', cmd([-math.inf])),
            ('huge', cmd([1e300])), ('empty', cmd([])), ('two efforts', cmd([1.0, 2.0])),
            ('wrong joint', cmd([1.0], ['other']))]


def bad_encoder_samples(joint: str = 'stage') -> list[tuple[str, Callable[[], Any]]]:
    """``(what, make_message)`` for encoder samples a controller must reject safely."""
    from sensor_msgs.msg import JointState

    def enc(position: Sequence[float], velocity: Sequence[float],
            name: Sequence[str] = (joint,)) -> Callable[[], Any]:
        def make() -> JointState:
            msg = JointState()
            msg.name = list(name)
            msg.position = [float(p) for p in position]
            msg.velocity = [float(v) for v in velocity]
            return msg
        return make

    return [('wrong joint', enc([0.5], [0.0], ['other'])), ('empty', enc([], [])),
            ('no joint name', enc([0.5], [0.0], [])), ('nan position', enc([math.nan], [0.0])),
            ('inf velocity', enc([0.0], [math.inf]))]


# -- node processes ----------------------------------------------------------------------------
CLOCK_TICKS = os.sysconf('SC_CLK_TCK')


def proc_stats(pid: int) -> dict[str, float]:
    """CPU time (s, user + system) and resident set (MB) of a live process, from /proc."""
    with open(f'/proc/{pid}/stat') as f:
        fields = f.read().rsplit(')', 1)[1].split()
    cpu = (int(fields[11]) + int(fields[12])) / CLOCK_TICKS  # utime, stime (fields 14, 15)
    rss_kb = 0
    with open(f'/proc/{pid}/status') as f:
        for line in f:
            if line.startswith('VmRSS:'):
                rss_kb = int(line.split()[1])
                break
    return {'cpu_s': cpu, 'rss_mb': rss_kb / 1024.0}


@dataclass
class NodeSpec:
    """How to start one process of a :class:`Rig`.

    :param module: Python module run with ``-m`` (a node, or the relay).
    :param overrides: ``-p name:=value`` after the scenario's ``--params-file``.
    :param ros_args: more ``--ros-args`` (e.g. ``['-r', '/encoder:=/encoder_raw']``).
    :param args: arguments before ``--ros-args`` (the relay's options).
    :param prefix: command prefix (``ip netns exec NS``); empty for none.
    :param env: environment; default the runner's for the rig's domain.
    :param profile: write a cProfile of the process to this file.
    :param params_file: give the scenario as ``--params-file`` (False for the relay).
    """

    module: str
    overrides: dict[str, Any] = field(default_factory=dict)
    ros_args: list[str] = field(default_factory=list)
    args: list[str] = field(default_factory=list)
    prefix: list[str] = field(default_factory=list)
    env: dict[str, str] | None = None
    profile: str | None = None
    params_file: bool = True


@dataclass
class Proc:
    """A started process of a :class:`Rig` and its log."""

    name: str
    popen: subprocess.Popen
    log_path: Path
    log: Any

    def text(self) -> str:
        self.log.flush()
        return self.log_path.read_text(errors='replace')


class Rig:
    """Plant, controller, reference (and recorder, relay...) as OS processes, one at a time.

    Command lines and environment are the runner's (:func:`friction_control.runner.node_command`
    and :func:`~friction_control.runner.child_environment`), so a node behaves as under ``run``;
    unlike ``run``, a test may kill, pause, restart a node or add remappings. With
    ``collect=True`` the runner's collector runs in this process on the rig's domain (it cannot
    reach other network namespaces) and also notes the wall time each ground-truth sample
    arrived, for throughput.

    :param scenario_path: scenario file given to every node.
    :param mode: ``lockstep`` or ``realtime``.
    :param duration: simulated time (s).
    :param domain_id: ROS domain of this rig.
    :param log_dir: node logs go to ``<log_dir>/<name>.log`` (``<name>.<n>.log`` on restart).
    """

    def __init__(self, scenario_path: str | Path, *, mode: str, duration: float,
                 domain_id: int, log_dir: str | Path, collect: bool = True) -> None:
        from .runner import sample_count
        from .scenario import Scenario
        self.scenario_path = str(scenario_path)
        self.scenario = Scenario.from_file(scenario_path)
        self.mode = mode
        self.duration = duration
        self.samples = sample_count(self.scenario, duration)
        self.domain_id = domain_id
        self.log_dir = Path(log_dir)
        self.log_dir.mkdir(parents=True, exist_ok=True)
        self.specs: dict[str, NodeSpec] = {}
        self.procs: dict[str, Proc] = {}
        self.finished: dict[str, list[tuple[Proc, int]]] = {}
        self.arrivals: list[tuple[float, int]] = []
        self._collect = collect
        self._context: Any = None
        self._executor: Any = None
        self.collector: Any = None

    # -- set-up ------------------------------------------------------------------------------
    def node(self, name: str, *, recorders: int = 0, **kwargs: Any) -> NodeSpec:
        """Declare node ``name`` (plant, controller, reference, recorder) with the run's
        overrides (timing mode, duration, sim time, the ``recorders`` the plant waits for)
        plus ``kwargs`` for :class:`NodeSpec`."""
        from .runner import run_overrides
        overrides = run_overrides(name, self.mode, self.duration, recorders=recorders)
        overrides.update(kwargs.pop('overrides', {}))
        spec = NodeSpec(module=kwargs.pop('module', f'friction_control.nodes.{name}_node'),
                        overrides=overrides, **kwargs)
        self.specs[name] = spec
        return spec

    def standard(self, *, record: str | None = None) -> 'Rig':
        """Declare the run's usual nodes: reference, controller, plant (and the recorder)."""
        if record:
            self.node('recorder', overrides={'output': str(record)})
        self.node('reference')
        self.node('controller')
        self.node('plant', recorders=int(self._collect) + bool(record))  # as under ``run``
        return self

    def env(self) -> dict[str, str]:
        from .runner import child_environment
        return child_environment(self.domain_id, self.log_dir)

    def command(self, name: str) -> list[str]:
        spec = self.specs[name]
        if spec.profile:
            cmd = [sys.executable, '-m', 'cProfile', '-o', spec.profile, '-m', spec.module]
        else:
            cmd = [sys.executable, '-m', spec.module]
        cmd += spec.args + ['--ros-args']
        if spec.params_file:
            cmd += ['--params-file', self.scenario_path]
        from .runner import parameter_args
        return spec.prefix + cmd + parameter_args(spec.overrides) + spec.ros_args

    def __enter__(self) -> 'Rig':
        if self._collect:
            import rclpy
            from rclpy.executors import SingleThreadedExecutor
            from rclpy.signals import SignalHandlerOptions
            from sensor_msgs.msg import JointState

            from .nodes import common
            from .runner import make_collector
            self._context = rclpy.Context()
            rclpy.init(context=self._context, domain_id=self.domain_id,
                       signal_handler_options=SignalHandlerOptions.NO)
            self.collector = make_collector(self._context)

            def arrived(msg: JointState) -> None:
                self.arrivals.append((time.perf_counter(), common.stamp_to_ns(msg.header.stamp)))
            self.collector.create_subscription(JointState, common.GROUND_TRUTH_TOPIC, arrived,
                                               common.COLLECTOR_QOS)
            self._executor = SingleThreadedExecutor(context=self._context)
            self._executor.add_node(self.collector)
        return self

    def __exit__(self, *exc: Any) -> None:
        self.stop()
        if self._executor is not None:
            import rclpy
            self._executor.shutdown()
            self.collector.destroy_node()
            rclpy.try_shutdown(context=self._context)
            self._executor = None

    # -- processes ---------------------------------------------------------------------------
    def start(self, *names: str) -> None:
        """Start the named processes (all declared ones, in declaration order, by default)."""
        for name in names or tuple(self.specs):
            if name in self.procs and self.procs[name].popen.poll() is None:
                raise RuntimeError(f'{name} is already running')
            runs = len(self.finished.get(name, []))
            log_path = self.log_dir / (f'{name}.log' if runs == 0 else f'{name}.{runs}.log')
            log = open(log_path, 'wb')
            spec = self.specs[name]
            popen = subprocess.Popen(self.command(name), env=spec.env or self.env(),
                                     stdout=log, stderr=subprocess.STDOUT,
                                     stdin=subprocess.DEVNULL)
            self.procs[name] = Proc(name, popen, log_path, log)

    def pid(self, name: str) -> int:
        return self.procs[name].popen.pid

    def alive(self, name: str) -> bool:
        return name in self.procs and self.procs[name].popen.poll() is None

    def signal(self, name: str, sig: int) -> None:
        """Send ``sig`` (SIGKILL, SIGSTOP, SIGCONT...) to one process."""
        self.procs[name].popen.send_signal(sig)

    def kill(self, name: str) -> int:
        """SIGKILL one process and reap it; its exit code."""
        proc = self.procs.pop(name)
        proc.popen.kill()
        code = proc.popen.wait(timeout=30)
        proc.log.close()
        self.finished.setdefault(name, []).append((proc, code))
        return code

    def stop(self, names: Sequence[str] | None = None) -> dict[str, int]:
        """SIGINT, then SIGTERM, then SIGKILL (10 s apart); exit codes by name (recorder
        last, so it sees everything the others published)."""
        names = [n for n in (names or list(self.procs)) if n in self.procs]
        order = [n for n in names if n != 'recorder'] + [n for n in names if n == 'recorder']
        codes: dict[str, int] = {}
        groups = ([n for n in order if n != 'recorder'], [n for n in order if n == 'recorder'])
        for group in groups:
            procs = [self.procs[n] for n in group]
            for p in procs:
                if p.popen.poll() is None:
                    p.popen.send_signal(signal.SIGCONT)
                    p.popen.send_signal(signal.SIGINT)
            for sig in (signal.SIGTERM, signal.SIGKILL):
                deadline = time.monotonic() + 10.0
                while time.monotonic() < deadline and any(p.popen.poll() is None
                                                          for p in procs):
                    self.spin(0.05)
                for p in procs:
                    if p.popen.poll() is None:
                        p.popen.send_signal(sig)
            for p in procs:
                codes[p.name] = p.popen.wait()
                p.log.close()
                self.finished.setdefault(p.name, []).append((p, codes[p.name]))
                del self.procs[p.name]
        return codes

    def log(self, name: str) -> str:
        """Everything process ``name`` printed, over all its runs."""
        parts = [p.log_path.read_text(errors='replace') for p, _ in self.finished.get(name, [])]
        if name in self.procs:
            parts.append(self.procs[name].text())
        return '\n'.join(parts)

    def exit_codes(self, name: str) -> list[int]:
        return [code for _, code in self.finished.get(name, [])]

    # -- driving -----------------------------------------------------------------------------
    def spin(self, seconds: float) -> None:
        """Let ``seconds`` of wall time pass, serving the collector."""
        deadline = time.monotonic() + seconds
        while True:
            left = deadline - time.monotonic()
            if left <= 0:
                return
            if self._executor is not None:
                self._executor.spin_once(timeout_sec=min(left, 0.02))
            else:
                time.sleep(min(left, 0.05))

    def spin_until(self, predicate: Callable[[], bool], timeout: float) -> bool:
        """Serve the collector until ``predicate()`` or ``timeout`` wall seconds; whether it
        held. Raises if a process that should be running died."""
        deadline = time.monotonic() + timeout
        while not predicate():
            if time.monotonic() > deadline:
                return False
            for name, proc in self.procs.items():
                code = proc.popen.poll()
                if code is not None:
                    tail = '\n'.join(proc.text().splitlines()[-15:])
                    raise RuntimeError(f'{name} exited with {code}:\n{tail}')
            self.spin(0.02)
        return True

    @property
    def recording(self) -> Any:
        return self.collector.decode()

    def sim_time(self) -> float:
        """Plant time (s) of the newest collected sample, from the first one."""
        truth = self.recording.truth
        return (max(truth) - min(truth)) / 1e9 if truth else -1.0

    def plant_done(self) -> bool:
        """Whether the plant logged ``done``."""
        return 'plant' in self.procs and ' done: ' in self.procs['plant'].text()

    def wait_stepping(self, timeout: float) -> bool:
        """Spin until the plant logs that it started stepping (its peers matched)."""
        return self.spin_until(lambda: ' stepping' in self.log('plant'), timeout)

    def wait_done(self, timeout: float) -> bool:
        """Wait for the plant's ``done`` and (with a collector) the answer to its last
        sample."""
        def done() -> bool:
            if not self.plant_done():
                return False
            if self.collector is None:
                return True
            rec = self.recording
            return bool(rec.truth) and max(rec.truth) in rec.command
        ok = self.spin_until(done, timeout)
        if ok or self.plant_done():
            self.spin(0.3)  # the last messages in flight
        return ok or self.plant_done()


def recorded(path: str | Path) -> dict[str, dict[int, Any]]:
    """Messages of an MCAP recording by topic and header stamp (ns), decoded.

    ``/clock`` is keyed by its time. A stamp seen twice keeps the first message; how many
    messages each topic really held is in ``['#count']``.
    """
    from .report import TOPICS, read_messages
    out: dict[str, dict[int, Any]] = {'#count': {}}
    for topic, items in read_messages(path, TOPICS).items():
        by_stamp: dict[int, Any] = {}
        for item in items:
            msg = item.msg
            stamp = msg.clock if topic == '/clock' else msg.header.stamp
            by_stamp.setdefault(int(stamp.sec) * 1_000_000_000 + int(stamp.nanosec), msg)
        out[topic] = by_stamp
        out['#count'][topic] = len(items)
    return out


def named(msg: Any) -> dict[str, float]:
    """A named-values JointState (ground truth, controller state) as a dict."""
    return dict(zip(msg.name, (float(v) for v in msg.position)))


def log_lines(text: str, pattern: str) -> list[str]:
    """Lines of a log matching a regular expression."""
    return [line for line in text.splitlines() if re.search(pattern, line)]


def main(argv: list[str] | None = None) -> int:
    argv = list(sys.argv[1:] if argv is None else argv)
    if argv[:1] == ['relay']:
        return relay_main(argv[1:])
    print('usage: python -m friction_control.faults relay [--input T] [--output T] '
          '[--drop P] [--duplicate P] [--reorder P] [--seed N] [--ros-args ...]',
          file=sys.stderr)
    return 2


if __name__ == '__main__':
    sys.exit(main())
