"""The estimator at a real machine's rates and jitter, offline (no ROS).

A controller manager samples at 100 Hz to 1 kHz, each sample late or early by some of the
period, and now and then a sample is lost. The estimators use each sample's own stamp, so
the force balance stays a balance: here the paper's loop (Fig. 3) runs with every sample
time off by up to 5 % of the period and 1 % of the samples lost (the plant holds the last
command over them, as a JointGroupEffortController does), against ``simulate`` of the same
scenario at the nominal times. Bounds (metric window 10-20 s): RMS tracking error within 5 %,
RMS estimation error within 25 % of the nominal run's.
"""
from __future__ import annotations

import numpy as np
import pytest

from friction_control.sim.metrics import compute_metrics
from friction_control.sim.scenario import Scenario
from friction_control.sim.sampled_plant import SampledPlant
from friction_control.sim.simulation import simulate

from conftest import scenario_path

pytestmark = pytest.mark.core

DURATION_S = 20.0
WINDOW_S = 10.0
JITTER = 0.05
"""Largest offset of a sample time from k Delta, as a fraction of Delta (uniform)."""
LOST = 0.01
"""Fraction of the samples lost on the way to the controller."""
TRACKING_BOUND = 1.05
ESTIMATION_BOUND = 1.25


def jittered_loop(scenario: Scenario, seed: int) -> dict[str, np.ndarray]:
    """The sampled loop with sample k at k Delta + u_k (|u_k| <= JITTER Delta, u_0 = 0) and
    the samples of a random LOST fraction never delivered; the columns of the delivered."""
    clock = scenario.clock(DURATION_S)
    n, period_ns = clock.last_index, clock.period_ns
    rng = np.random.default_rng(seed)
    offsets = np.rint(rng.uniform(-JITTER, JITTER, n + 1) * period_ns).astype(np.int64)
    offsets[0] = 0
    lost = set(rng.choice(np.arange(1, n), size=int(LOST * n), replace=False).tolist())
    plant = SampledPlant.from_scenario(scenario)
    reference, controller = scenario.reference(), scenario.controller()
    tau2 = 0.0
    rows = []
    for k in range(n + 1):
        plant.advance_to(k * period_ns + int(offsets[k]), tau2)
        meas, truth = plant.sample()
        if k in lost:
            continue  # published, never delivered: no new command, the old one is held
        ref = reference.evaluate(meas.t)
        out = controller.update(meas, ref)
        tau2 = out.tau2
        rows.append((meas.t, truth.x, ref.y, truth.psi, out.psi_hat, tau2, truth.stuck_time))
    table = np.array(rows)
    return {name: table[:, i] for i, name in
            enumerate(('t', 'x', 'y', 'psi', 'psi_hat', 'tau2', 'stuck_time'))}


@pytest.mark.parametrize('variant', ['full_state', 'position_only'])
@pytest.mark.parametrize('rate_hz', [100, 500, 1000])
def test_jittered_and_lost_samples_cost_the_estimator_little(rate_hz: int,
                                                             variant: str) -> None:
    scenario = Scenario.from_file(scenario_path('paper_fig3_full_state'))
    scenario.values['shared']['sample_period_s'] = 1.0 / rate_hz
    scenario.values['controller']['variant'] = variant
    nominal = compute_metrics(simulate(scenario, duration=DURATION_S), WINDOW_S)
    got = jittered_loop(scenario, seed=rate_hz)
    n = scenario.clock(DURATION_S).last_index
    assert len(got['t']) == n + 1 - int(LOST * n)  # the lost ones are missing
    assert np.ptp(np.diff(got['t'])) > JITTER / rate_hz  # the stamps are jittered
    jittered = compute_metrics(got, WINDOW_S)
    tracking = jittered['rms_tracking_error_m'] / nominal['rms_tracking_error_m']
    estimation = jittered['rms_estimation_error_n'] / nominal['rms_estimation_error_n']
    assert tracking <= TRACKING_BOUND, (tracking, jittered, nominal)
    assert estimation <= ESTIMATION_BOUND, (estimation, jittered, nominal)
