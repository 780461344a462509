"""Nothing lost: what ``run --out`` records is every message the nodes published.

Lockstep: every topic holds exactly one message per sample, stamps t_0 ... t_n each once.
Realtime at 100 Hz for 60 s: the encoder stream in the bag has no gap. Read back with the
``mcap`` reader and ``mcap_ros2``'s decoder, not the package's own code.
"""
from __future__ import annotations

import subprocess
import sys
from pathlib import Path

from mcap.reader import make_reader
from mcap_ros2.decoder import DecoderFactory

from friction_control.sim.scenario import Scenario
from friction_control.sim.simulation import s_to_ns

from conftest import REPO, scenario_path

RUN_TIMEOUT_S = 600  # bound on a hung run, never a timing assertion
TOPICS = ('/clock', '/encoder', '/force_command', '/reference', '/plant/ground_truth',
          '/controller/state')


def stamps_by_topic(path: Path) -> dict[str, list[int]]:
    """Header (or clock) stamps in ns of every recorded message, per topic, in log order."""
    out: dict[str, list[int]] = {}
    with open(path, 'rb') as f:
        reader = make_reader(f, decoder_factories=[DecoderFactory()])
        for _, channel, _, msg in reader.iter_decoded_messages():
            stamp = msg.clock if channel.topic == '/clock' else msg.header.stamp
            out.setdefault(channel.topic, []).append(stamp.sec * 10 ** 9 + stamp.nanosec)
    return out


def run(scenario: str, out: Path, env: dict[str, str], *extra: str) -> None:
    proc = subprocess.run([sys.executable, '-m', 'friction_control', 'run',
                           str(scenario_path(scenario)), '--out', str(out), *extra],
                          env=env, cwd=REPO, capture_output=True, text=True,
                          timeout=RUN_TIMEOUT_S)
    assert proc.returncode == 0, proc.stderr


def test_lockstep_recording_holds_every_published_message(tmp_path: Path,
                                                          node_env: dict[str, str]) -> None:
    duration = 20.0
    out = tmp_path / 'lockstep.mcap'
    run('paper_fig3_full_state', out, node_env, '--duration', str(duration))
    period = s_to_ns(Scenario.from_file(scenario_path('paper_fig3_full_state')).sample_period)
    expected = [k * period for k in range(int(round(duration * 1e9 / period)) + 1)]
    stamps = stamps_by_topic(out)
    for topic in TOPICS:
        assert sorted(stamps.get(topic, [])) == expected, f'{topic}: lost or repeated samples'


def test_realtime_encoder_stream_has_no_gap(tmp_path: Path, node_env: dict[str, str]) -> None:
    out = tmp_path / 'realtime.mcap'
    run('paper_fig3_full_state', out, node_env, '--mode', 'realtime', '--duration', '60')
    stamps = sorted(stamps_by_topic(out)['/encoder'])
    period = 10_000_000
    odd = [(i, a, b - a) for i, (a, b) in enumerate(zip(stamps, stamps[1:])) if b - a != period]
    assert not odd, (f'encoder stream has gaps or repeats: {len(odd)} of {len(stamps)} steps, '
                     f'first (index, stamp ns, step ns) {odd[:5]}')
    assert len(stamps) == 6001
