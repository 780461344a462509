"""Friction identification from the force balance, and the model-plus-residual compensator."""
from __future__ import annotations

import itertools
import math

import numpy as np
import pytest

from friction_control.commands.compare import build_run, hold_error, identify_from_run
from friction_control.control.identification import _nonnegative_lstsq, identify, true_parameters
from friction_control.sim.scenario import Scenario
from friction_control.sim.simulation import simulate

pytestmark = pytest.mark.core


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


# -- telling the truth ---------------------------------------------------------------------
def test_absent_stribeck_term_is_reported_unidentifiable_not_fitted() -> None:
    """The paper's friction has no Stribeck term: beta2 and mu are reported as not
    identifiable (no value, no interval), not as a negative beta2 with a narrow interval,
    and beta1 comes out right instead of absorbing a collinear beta2."""
    scenario = Scenario.from_file('config/paper_fig3_full_state.yaml')
    result = identify_from_run(scenario, simulate(scenario, 30.0))
    for name in ('beta2', 'mu'):
        par = result.parameters[name]
        assert par.status == 'unidentifiable' and not par.identified
        assert math.isnan(par.value) and 'not' in par.note
    assert result['beta1'] == pytest.approx(1.0, abs=1e-4)
    assert result['k'] == pytest.approx(1.5, abs=1e-4)
    assert all(result.parameters[n].value >= 0.0 for n in ('beta1', 'beta3'))
    assert 'not identifiable' in result.table(true_parameters(scenario.friction()))
    assert result.model().stribeck.beta2 == 0.0


def test_fit_is_constrained_to_a_friction_law() -> None:
    """beta1, beta2, beta3 >= 0 whatever the noise: a parameter the data push below 0 is
    held at its bound and reported so, with the one-sided interval [0, upper]."""
    scenario = Scenario.from_file('config/paper_fig3_position_only.yaml')
    scenario.set('plant', 'encoder.position_noise_m', 1e-4)
    scenario.set('plant', 'encoder.seed', 3)
    cols = simulate(scenario, 30.0)
    result = identify(cols, 1.0, 1.0, shape='linear', load_frequencies=[1.25],
                      min_speed=0.05)
    for name in ('beta1', 'beta3'):
        par = result.parameters[name]
        assert par.value >= 0.0
        if par.status == 'at_bound':
            assert par.interval[0] == 0.0 and par.interval[1] > 0.0
    assert result.interval_method == 'noise model'
    assert result.noise_std['position'] == pytest.approx(1e-4, rel=0.1)


def test_intervals_cover_the_truth_at_their_stated_rate() -> None:
    """A seeded Monte Carlo of 50 noisy runs (velocity noise 2 mm/s on the Stribeck +
    viscous scenario; one trajectory, 50 realisations of the encoder noise): the 95 %
    intervals of beta1, beta2, mu and beta3 cover the true values 90-99 % of the time."""
    scenario = Scenario.from_file('config/stribeck_viscous.yaml')
    cols = simulate(scenario, 40.0)
    truth = true_parameters(scenario.friction())
    rng = np.random.default_rng(20260)
    covered = {name: 0 for name in ('beta1', 'beta2', 'mu', 'beta3')}
    runs = 50
    for _ in range(runs):
        noisy = dict(cols)
        noisy['x_meas'] = cols['x'] + 1e-5 * rng.standard_normal(len(cols['x']))
        noisy['v_meas'] = cols['v'] + 2e-3 * rng.standard_normal(len(cols['v']))
        result = identify(noisy, 2.0, 0.5, shape='constant', load_frequencies=[0.5],
                          min_speed=0.02)
        for name in covered:
            covered[name] += result.parameters[name].covers(truth[name])
    rates = {name: n / runs for name, n in covered.items()}
    pooled = sum(covered.values()) / (runs * len(covered))
    assert 0.90 <= pooled <= 0.99, rates
    assert min(rates.values()) >= 0.88, rates


def _coverage_benchmark():
    import importlib.util
    from pathlib import Path
    path = Path(__file__).resolve().parents[1] / 'benchmarks' / 'identification_coverage.py'
    spec = importlib.util.spec_from_file_location('identification_coverage', path)
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)  # type: ignore[union-attr]
    return module


@pytest.mark.parametrize('noise', ['closed-loop', 'added'])
def test_the_coverage_benchmark_fits_each_scenarios_own_model(noise: str) -> None:
    """``benchmarks/identification_coverage.py --scenario``: the model comes from the file (the
    paper's linear load with its slope k and the 1.25 rad/s load, position only), so the true
    beta1 and k are fitted and covered, and the absent Stribeck term is not identifiable; in
    the closed-loop mode each realisation is a run with the noise inside the loop."""
    bench = _coverage_benchmark()
    scenario = bench.noisy_scenario('config/paper_fig3_position_only.yaml', None, None)
    assert scenario.values['plant']['encoder.position_noise_m'] == 1e-5
    result = bench.coverage(scenario, 3, 1, noise=noise, duration=25.0)
    assert result['beta1']['fitted'] == 3 and result['k']['fitted'] == 3
    assert result['beta1']['coverage'] > 0.0 and result['k']['coverage'] > 0.0
    assert result['beta2'] == {'fitted': 0} and result['mu'] == {'fitted': 0}


def test_the_commissioning_run_is_compares_paper_estimator_run() -> None:
    """The commissioning run (sim/commissioning.py, what the coverage benchmark repeats) is
    the run ``compare`` makes of the paper's estimator: the same run, the same fit."""
    from friction_control.sim.commissioning import commissioning_run
    from friction_control.sim.simulation import run_offline
    bench = _coverage_benchmark()
    scenario = bench.noisy_scenario('config/paper_fig3_position_only.yaml', None, None)
    mine = commissioning_run(scenario, 12.0, engine='python')
    theirs = run_offline(scenario, 12.0, controller=build_run('force_balance', scenario),
                         engine='python')
    np.testing.assert_array_equal(mine['applied'], theirs['applied'])
    a, b = identify_from_run(scenario, mine), identify_from_run(scenario, theirs)
    assert {n: p.value for n, p in a.parameters.items()} == pytest.approx(
        {n: p.value for n, p in b.parameters.items()}, nan_ok=True)


def test_velocity_noise_that_swamps_the_friction_gives_a_fit_that_says_so() -> None:
    """200 mm/s of velocity noise on the paper's stage (the speeds themselves are about
    that), 60 s: the fit neither stops on a covariance too ill-conditioned to give a variance
    (it used to end in 'math domain error') nor reports what the noise made up (it used to
    give beta2 = 7e14 N with an interval of zero width, and a load shape k pinned at its
    search bound): the Stribeck pair is dropped as implausible, every friction term held at
    0 has an interval that holds the truth, k is not identifiable, the notes say why, and
    the model handed to the controller is finite."""
    scenario = Scenario.from_file('config/noisy_quantized_encoder.yaml')
    scenario.set('plant', 'encoder.velocity_noise_m_s', 0.2)
    with np.errstate(all='ignore'):
        result = identify_from_run(scenario, simulate(scenario, 60.0))
    truth = true_parameters(scenario.friction())
    assert not result.parameters['beta2'].identified
    assert 'times the largest force' in result.parameters['beta2'].note
    assert result.parameters['beta1'].covers(truth['beta1'])
    assert not result.parameters['k'].identified
    assert any('k is not identifiable' in note for note in result.notes), result.notes
    model = result.model()
    assert model.coulomb.beta1 == 0.0 and math.isfinite(model.load.k)


def _one_set_at_a_time(a: np.ndarray, b: np.ndarray, nonneg: tuple[int, ...], rcond: float
                       ) -> tuple[np.ndarray, float]:
    """The nonnegative least squares by its definition: numpy's lstsq on each active set's
    free columns, the unconstrained solution if feasible, else the best feasible set."""
    best_x, best_rss = np.zeros(a.shape[1]), math.inf
    for k in range(len(nonneg) + 1):
        for held in itertools.combinations(nonneg, k):
            free = [i for i in range(a.shape[1]) if i not in held]
            sol = np.linalg.lstsq(a[:, free], b, rcond=rcond)[0]
            if any(sol[free.index(i)] < 0.0 for i in nonneg if i in free):
                continue
            x = np.zeros(a.shape[1])
            x[free] = sol
            rss = float((b - a @ x) @ (b - a @ x))
            if rss < best_rss:
                best_x, best_rss = x, rss
        if k == 0 and math.isfinite(best_rss):
            break
    return best_x, best_rss


def test_the_batched_nonnegative_least_squares_is_each_problems_own() -> None:
    """Every active set of a stack of problems in one SVD: the same solutions as numpy's
    lstsq set by set, held parameters exactly 0 (the fit's at-bound test), on problems whose
    unconstrained optimum is feasible, infeasible, or rank deficient (a zero column)."""
    rng = np.random.default_rng(7)
    nonneg = (0, 1, 2)
    a = np.triu(rng.normal(size=(300, 6, 6))) + 3.0 * np.eye(6)
    b = rng.normal(size=(300, 6))
    a[:40, :, 1] = 0.0  # a Stribeck column that is 0 everywhere
    rcond = np.finfo(float).eps * 5000
    x, rss = _nonnegative_lstsq(a, b, nonneg, rcond=rcond)
    held = 0
    for i in range(len(a)):
        want_x, want_rss = _one_set_at_a_time(a[i], b[i], nonneg, rcond)
        np.testing.assert_allclose(x[i], want_x, rtol=1e-9, atol=1e-12)
        assert rss[i] == pytest.approx(want_rss, rel=1e-9, abs=1e-15)
        zero = [j for j in nonneg if want_x[j] == 0.0]
        assert all(x[i, j] == 0.0 for j in zero)
        held += bool(zero)
    assert 30 < held < 270  # both kinds of problem were there
