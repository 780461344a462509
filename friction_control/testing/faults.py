"""Helpers for the fault tests: two hosts as network namespaces, UDP loss, message mangling.

* :func:`two_hosts` builds two network namespaces joined by a veth pair (private addresses
  10.200.x.1/.2 that exist only inside them), optionally with an nftables rule that drops a
  random share of the UDP packets entering one of them, and always removes both in ``finally``.
  :func:`namespaces_unavailable` says why that cannot be done here (not root, no ``ip`` or
  ``nft``, namespaces refused), so a test can skip with the reason instead of passing silently.
* :class:`Mangler` drops, duplicates and reorders a stream deterministically from a seed;
  ``python -m friction_control.testing.faults relay`` runs it as a ROS node between two topics (the
  plant's ``/encoder`` remapped to a raw topic, the controller reading the relay's output).
* :func:`bad_commands`, :func:`bad_encoder_samples`: malformed messages a node must survive.
* The process rig the fault tests drive is :class:`friction_control.commands.rigs.pipeline.Rig`
  (``bench`` uses it too).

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
import shutil
import subprocess
import sys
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
    parser = argparse.ArgumentParser(prog='python -m friction_control.testing.faults relay')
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

    from friction_control.nodes.qos import QOS, SUBSCRIPTION_QOS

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


def main(argv: list[str] | None = None) -> int:
    argv = list(sys.argv[1:] if argv is None else argv)
    if argv[:1] == ['relay']:
        return relay_main(argv[1:])
    print('usage: python -m friction_control.testing.faults relay [--input T] [--output T] '
          '[--drop P] [--duplicate P] [--reorder P] [--seed N] [--ros-args ...]',
          file=sys.stderr)
    return 2


if __name__ == '__main__':
    sys.exit(main())
