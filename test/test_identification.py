"""Friction identification from the force balance, and the model-plus-residual compensator."""
from __future__ import annotations

import math

import numpy as np
import pytest

from friction_control.commands.compare import build_run, hold_error, identify_from_run
from friction_control.control.identification import identify, true_parameters
from friction_control.sim.scenario import Scenario
from friction_control.sim.simulation import simulate


@pytest.fixture(scope='module')
def stribeck() -> tuple[Scenario, dict[str, np.ndarray]]:
    scenario = Scenario.from_file('config/stribeck_viscous.yaml')
    return scenario, simulate(scenario, 40.0)


def test_stribeck_viscous_parameters_recovered_within_5_percent(stribeck) -> None:
    scenario, cols = stribeck
    sh = scenario.values['shared']
    result = identify(cols, sh['mass_kg'], sh['alpha_n_per_m'], shape='constant',
                      load_frequencies=[0.5])
    truth = true_parameters(scenario.friction())
    for name in ('beta1', 'beta2', 'mu', 'beta3'):
        assert result[name] == pytest.approx(truth[name], rel=0.05), name
        par = result.parameters[name]
        assert 0.0 < par.half_width < 0.05 * abs(truth[name])
    assert result.windows > 1000
    table = result.table(truth)
    assert '`mu`' in table and 'true' in table


def test_confidence_intervals_widen_with_encoder_noise(stribeck) -> None:
    scenario, clean = stribeck
    noisy = Scenario.from_file('config/stribeck_viscous.yaml')
    noisy.set('plant', 'encoder.velocity_noise_m_s', 2e-3)
    noisy.set('plant', 'encoder.seed', 5)
    cols = simulate(noisy, 40.0)
    kwargs = dict(shape='constant', load_frequencies=[0.5], min_speed=0.02)
    sh = scenario.values['shared']
    a = identify(clean, sh['mass_kg'], sh['alpha_n_per_m'], **kwargs)
    b = identify(cols, sh['mass_kg'], sh['alpha_n_per_m'], **kwargs)
    assert b.parameters['beta1'].half_width > 10.0 * a.parameters['beta1'].half_width
    truth = true_parameters(scenario.friction())
    lo, hi = b.parameters['beta1'].interval
    assert lo - 0.05 * truth['beta1'] < truth['beta1'] < hi + 0.05 * truth['beta1']


@pytest.mark.parametrize('config', ['config/paper_fig3_full_state.yaml',
                                    'config/paper_fig3_position_only.yaml'])
def test_linear_load_shape_recovered(config: str) -> None:
    scenario = Scenario.from_file(config)
    cols = simulate(scenario, 30.0)
    result = identify(cols, 1.0, 1.0, shape='linear', stribeck=False, viscous=False,
                      load_frequencies=[1.25])
    assert result['k'] == pytest.approx(1.5, rel=0.05)
    assert result['beta1'] == pytest.approx(1.0, rel=0.05)
    assert result[f'a_{1.25:g}'] == pytest.approx(1.9, rel=0.05)
    model = result.model()
    assert model.static_limit(0.4) == pytest.approx(scenario.friction().static_limit(0.4),
                                                    rel=0.05)


def test_unmodelled_load_frequency_biases_the_fit(stribeck) -> None:
    """The load model matters: leaving the 0.5 rad/s load out degrades the residual."""
    scenario, cols = stribeck
    with_load = identify(cols, 2.0, 0.5, load_frequencies=[0.5])
    without = identify(cols, 2.0, 0.5)
    assert without.residual_rms > 100.0 * with_load.residual_rms


def test_too_little_sliding_data_is_an_error() -> None:
    scenario = Scenario.from_file('config/stribeck_viscous.yaml')
    cols = simulate(scenario, 0.05)
    with pytest.raises(ValueError, match='too few'):
        identify(cols, 2.0, 0.5, t_start=0.0)


def test_model_plus_residual_estimates_only_what_the_model_misses(stribeck) -> None:
    scenario, cols = stribeck
    model = identify_from_run(scenario, cols).model()
    paper = simulate(scenario, 40.0, controller=build_run('force_balance', scenario))
    residual = simulate(scenario, 40.0, controller=build_run('model_residual', scenario, model))
    # the friction jumps at reversals are carried by the model: the estimate is far closer to
    # the disturbance over the interval it is applied in
    assert hold_error(residual, 20.0) < 0.5 * hold_error(paper, 20.0)
    assert np.all(np.isfinite(residual['tau2']))
    assert math.isfinite(float(np.max(np.abs(residual['x'] - residual['y']))))
