"""The closed-form slip path against the general Dormand-Prince integrator, and the velocity
zeros that the sign of ``v`` at a step's end alone does not see.

The reference is the general integrator at a tolerance 100 times tighter than its default
(rtol 1e-13): at the default one its own error reaches about 2e-9 over a minute of the paper's
scenario, while the closed form stays within 1e-12 of the tighter runs.
"""
import math
from pathlib import Path

from hypothesis import given, settings, strategies as st
import numpy as np
import pytest
from scipy.integrate import quad
from scipy.optimize import brentq

from friction_control.physics.forces import (BandLimitedNoise, ExternalForce,
                                             PiecewiseLinearForce, SineForce, StepForce,
                                             SumForce, ZeroForce)
from friction_control.physics.friction import (ConstantLoad, CoulombFriction, FrictionModel,
                                               LinearLoad, PiecewiseLinearLoad,
                                               StribeckFriction, ViscousFriction)
from friction_control.physics.plant import METHODS, PlantParameters, StickSlipPlant
from friction_control.sim.scenario import Scenario
from friction_control.sim.sampled_plant import SampledPlant
from friction_control.sim.simulation import simulate

from conftest import external_forces

pytestmark = pytest.mark.core

CONFIG = Path(__file__).resolve().parents[1] / 'config'
SCENARIOS = sorted(p.name for p in CONFIG.glob('*.yaml')
                   if Scenario.from_file(p).values['plant']['friction_dynamics'] == 'static')
"""Every shipped scenario whose plant is the stick-slip one (LuGre has no closed form)."""
REFERENCE = {'method': 'general', 'rtol': 1e-13, 'atol': 1e-15}
"""The general integrator, 100 times tighter than its default."""


def replay(plant: StickSlipPlant, commands: list[tuple[float, float]]) -> dict[str, np.ndarray]:
    """Advance through ``(t_end, tau2)`` pairs; the state and report after each."""
    rows = []
    for t_end, tau2 in commands:
        r = plant.advance(t_end, tau2)
        rows.append((plant.state.x, plant.state.v, float(plant.state.stuck), r.stuck_time,
                     r.friction_mean, r.tau1_mean, float(plant.zero_crossings)))
    table = np.array(rows)
    return {name: table[:, i] for i, name in enumerate(
        ('x', 'v', 'stuck', 'stuck_time', 'friction_mean', 'tau1_mean', 'zero_crossings'))}


def assert_same_motion(fast: dict[str, np.ndarray], reference: dict[str, np.ndarray],
                       tol: float = 1e-9) -> None:
    """State at every sample within ``tol``, the same events in the same intervals, and the
    stuck time of each interval (so the stick and break-away instants) within ``tol``."""
    for name in ('x', 'v', 'stuck_time'):
        worst = float(np.max(np.abs(fast[name] - reference[name])))
        assert worst <= tol, f'{name} differs by {worst:.3g}'
    np.testing.assert_array_equal(fast['zero_crossings'], reference['zero_crossings'])
    np.testing.assert_array_equal(fast['stuck'], reference['stuck'])


# -- which path runs --------------------------------------------------------------------------
class _Custom(ExternalForce):
    def __call__(self, t: float) -> float:
        return 0.3 * math.tanh(t)


@pytest.mark.parametrize('friction, force, expected', [
    (FrictionModel(CoulombFriction(1.0), load=LinearLoad(1.5)), SineForce(1.9, 1.25),
     'closed_form'),
    (FrictionModel(CoulombFriction(0.5), viscous=ViscousFriction(0.4), load=ConstantLoad(1.2)),
     SumForce((BandLimitedNoise(0.5, 5.0, seed=7), StepForce(3.0, 0.8))), 'closed_form'),
    (FrictionModel(CoulombFriction(0.5), StribeckFriction(0.7, 0.0),
                   load=PiecewiseLinearLoad((-1.0, 0.0, 2.0), (0.5, 1.0, 0.2))),
     ZeroForce(), 'closed_form'),  # mu = 0: the Stribeck term is a constant
    (FrictionModel(CoulombFriction(0.5), StribeckFriction(0.7, 3.0)), SineForce(0.3, 0.5),
     'dormand_prince'),
    (FrictionModel(CoulombFriction(0.5), viscous=ViscousFriction(0.4), load=LinearLoad(1.0)),
     ZeroForce(), 'dormand_prince'),  # phi(x) beta3 v is not linear
    (FrictionModel(CoulombFriction(1.0)), _Custom(), 'dormand_prince'),
])
def test_closed_form_where_exact_and_only_there(friction, force, expected):
    """The closed form is chosen exactly where a slip phase is linear with a forcing of known
    form; everything else, and ``method='general'``, runs Dormand-Prince."""
    params = PlantParameters(mass=1.0, stiffness=1.0, friction=friction)
    assert StickSlipPlant(params, force).integrator == expected
    assert StickSlipPlant(params, force, method='general').integrator == 'dormand_prince'


def test_unknown_method_rejected():
    with pytest.raises(ValueError, match='method'):
        StickSlipPlant(PlantParameters(), method='rk4')
    assert METHODS == ('auto', 'general')


# -- the shipped scenarios --------------------------------------------------------------------
@pytest.mark.parametrize('name', SCENARIOS)
def test_fast_path_equals_general_on_scenarios(name):
    """Every scenario's commands (30 s of its own closed loop) replayed on the default plant
    and on the reference: the same state at every sample to 1e-9, the same events."""
    scenario = Scenario.from_file(CONFIG / name)
    duration = min(scenario.duration, 30.0)
    columns = simulate(scenario, duration)
    commands = list(zip(columns['t'][1:].tolist(), columns['tau2'][:-1].tolist()))
    pl = scenario.values['plant']

    def plant(**options):
        return StickSlipPlant(scenario.plant_parameters(), scenario.external_force(),
                              x0=pl['initial_position_m'], v0=pl['initial_velocity_m_s'],
                              **options)

    fast = plant()
    assert fast.integrator == ('dormand_prince' if 'stribeck' in name else 'closed_form')
    assert_same_motion(replay(fast, commands), replay(plant(**REFERENCE), commands))


@pytest.mark.parametrize('name', ['paper_fig3_full_state.yaml', 'random_load.yaml',
                                  'uncompensated_pd.yaml'])
def test_simulate_closed_loop_agrees_across_methods(name):
    """The closed loop itself, fast against general at its default tolerance (the bound is
    the general path's own error there, about 2e-9), through SampledPlant as the plant node
    runs it."""
    scenario = Scenario.from_file(CONFIG / name)
    fast = simulate(scenario, 20.0)
    general = simulate(scenario, 20.0, method='general')
    for column in ('x', 'v', 'stuck_time'):
        assert np.max(np.abs(fast[column] - general[column])) < 1e-8, column
    assert SampledPlant.from_scenario(scenario).plant.integrator == 'closed_form'
    assert SampledPlant.from_scenario(scenario, 'general').plant.integrator == 'dormand_prince'


# -- velocity zeros inside a step ---------------------------------------------------------------
@pytest.mark.parametrize('method', METHODS)
def test_velocity_zero_inside_one_step_stops_the_stage(method):
    """Sliding right at 2 mm/s against Coulomb friction (beta1 = 1, m = 1, no spring) as a
    ramp tau1 = 100 (t - t_r) starts: v = 0.002 - t' + 50 t'^2 reaches zero at
    t' = (1 - sqrt(0.6)) / 100 (it would be positive again by t' = 0.0177 under the same
    friction), the stage sticks there until tau1 = 1 at t' = 0.01, then slides again. All of
    it inside one 20 ms interval, one step long, where the sign of v at the end is the same."""
    t_r = 4.998  # from v0 = 5: v(t_r) = 0.002 after a long slide (the steps have grown)
    ramp = PiecewiseLinearForce((t_r, t_r + 1.0), (0.0, 100.0))
    params = PlantParameters(mass=1.0, stiffness=0.0,
                             friction=FrictionModel(CoulombFriction(1.0)))
    plant = StickSlipPlant(params, ramp, v0=5.0, method=method)
    plant.advance(t_r, 0.0)
    assert plant.state.v == pytest.approx(0.002, abs=1e-12) and plant.zero_crossings == 0
    x_r = plant.state.x
    report = plant.advance(t_r + 0.02, 0.0)
    t_stop = (1.0 - math.sqrt(0.6)) / 100.0
    assert plant.zero_crossings == 1
    assert report.stuck_time == pytest.approx(0.01 - t_stop, abs=1e-9)
    x_stop = x_r + 0.002 * t_stop - t_stop ** 2 / 2 + 100.0 * t_stop ** 3 / 6
    # From t' = 0.01: v = 50 (t'^2 - 1e-4) - (t' - 0.01); 5 mm/s and 1/60000 m by 0.02.
    assert plant.state.v == pytest.approx(0.005, abs=1e-9)
    assert plant.state.x == pytest.approx(x_stop + 1.0 / 60000.0, abs=1e-9)


@pytest.mark.parametrize('method', METHODS)
def test_short_slip_after_break_away_is_not_lost(method):
    """Stuck under tau1 = A sin(t + pi/2 - 3), A = 1 + 1e-5, just above the static limit 1 at
    its peak: it breaks away at t1 = 3 - acos(1/A) and slides until the impulse of
    tau1 - beta1 is spent (13 ms later), shorter than one integration step. That slip (its
    time and its 0.45 nm) must not be counted as sticking."""
    amplitude, peak = 1.0 + 1e-5, 3.0
    phase = math.pi / 2 - peak
    params = PlantParameters(mass=1.0, stiffness=0.0,
                             friction=FrictionModel(CoulombFriction(1.0)))
    plant = StickSlipPlant(params, SineForce(amplitude, 1.0, phase), v0=0.5, method=method)
    plant.advance(2.9, 0.0)  # slid to rest early on; stuck since
    assert plant.state.stuck and plant.zero_crossings == 1
    x_stuck = plant.state.x
    t1 = peak - math.acos(1.0 / amplitude)

    def velocity(t):
        return amplitude * (math.cos(t1 + phase) - math.cos(t + phase)) - (t - t1)

    t_stop = brentq(velocity, peak, peak + 0.1, xtol=1e-15)
    report = plant.advance(3.1, 0.0)
    assert plant.zero_crossings == 2 and plant.state.stuck
    assert report.stuck_time == pytest.approx(0.2 - (t_stop - t1), abs=1e-9)
    moved = quad(velocity, t1, t_stop, epsabs=1e-16)[0]
    assert moved > 4e-10
    assert plant.state.x - x_stuck == pytest.approx(moved, abs=1e-12)


# -- property: random linear plants ----------------------------------------------------------
@st.composite
def linear_frictions(draw):
    """A friction law that is linear on each piece of its load (the closed form's domain)."""
    beta1 = draw(st.floats(0.0, 2.0))
    stribeck = StribeckFriction(draw(st.floats(0.0, 1.0)), 0.0)  # mu = 0: a constant
    kind = draw(st.sampled_from(['constant', 'linear', 'table']))
    if kind == 'constant':
        return FrictionModel(CoulombFriction(beta1), stribeck,
                             ViscousFriction(draw(st.floats(0.0, 3.0))),
                             ConstantLoad(draw(st.floats(0.0, 3.0))))
    if kind == 'linear':
        return FrictionModel(CoulombFriction(beta1), stribeck,
                             load=LinearLoad(draw(st.floats(-3.0, 3.0))))
    n = draw(st.integers(1, 4))
    xs = np.cumsum(draw(st.lists(st.floats(0.05, 1.0), min_size=n, max_size=n))) - 1.0
    ys = draw(st.lists(st.floats(0.0, 3.0), min_size=n, max_size=n))
    return FrictionModel(CoulombFriction(beta1), stribeck, load=PiecewiseLinearLoad(xs, ys))


@settings(max_examples=80, deadline=None)
@given(m=st.floats(0.2, 5.0), alpha=st.floats(0.0, 5.0), friction=linear_frictions(),
       force=external_forces(max_gap=0.5), x0=st.floats(-1.0, 1.0),
       v0=st.one_of(st.just(0.0), st.floats(-1.0, 1.0)),
       commands=st.lists(st.tuples(st.floats(1e-3, 0.05), st.floats(-3.0, 3.0)),
                         min_size=1, max_size=30))
def test_fast_path_equals_general_on_random_plants(m, alpha, friction, force, x0, v0,
                                                   commands):
    """Random linear-friction plants, loads, forces and commands: the closed form and the
    reference agree to 1e-9 in state and stuck time at every command, with the same events."""
    params = PlantParameters(mass=m, stiffness=alpha, friction=friction)
    fast = StickSlipPlant(params, force, x0=x0, v0=v0)
    assert fast.integrator == 'closed_form'
    reference = StickSlipPlant(params, force, x0=x0, v0=v0, **REFERENCE)
    t, timeline = 0.0, []
    for dt, tau2 in commands:
        t += dt
        timeline.append((t, tau2))
    assert_same_motion(replay(fast, timeline), replay(reference, timeline))


# -- degenerate inputs --------------------------------------------------------------------------
@pytest.mark.timeout(60)
@pytest.mark.parametrize('method', METHODS)
@pytest.mark.parametrize('mass', [1.0, 2.0])
def test_force_above_the_limit_that_moves_nothing_ends(method, mass):
    """A subnormal command on a frictionless stage exceeds the static limit (0) but rounds
    to no acceleration: every break-away is a grazing touch. The interval still ends (the
    hold doubles with each graze; it was 1e-12 s, so 3e10 re-breaks for these 31 ms) and
    the stage stays put; the general path's regula falsi meets equal ends without dividing
    by zero."""
    params = PlantParameters(mass=mass, stiffness=0.0,
                             friction=FrictionModel(CoulombFriction(0.0), load=ConstantLoad(0.0)))
    plant = StickSlipPlant(params, ZeroForce(), method=method)
    report = plant.advance(0.03125, 5e-324)
    assert plant.state.t == 0.03125 and plant.state.x == 0.0
    assert plant.zero_crossings < 100
    assert 0.0 <= report.stuck_time <= 0.03125


def test_closed_form_declines_rates_its_series_cannot_hold():
    """A rate beyond 1e10 rad/s (here sqrt(alpha / m) = 1e12) would overflow the series'
    coefficients: such a plant is integrated numerically, as every other case it cannot take."""
    params = PlantParameters(mass=1e-24, stiffness=1.0,
                             friction=FrictionModel(CoulombFriction(1e-24)))
    assert StickSlipPlant(params, SineForce(1e-24, 1.0)).integrator == 'dormand_prince'
    assert StickSlipPlant(PlantParameters(), SineForce(1.0, 2e10)).integrator == 'dormand_prince'
