"""The compiled engine (``simulate(engine='compiled')``): the sample's one sequence and the same
step functions as the Python engine, compiled, so the same numbers bit for bit on the same plant
path, for every scenario, suite row (the LuGre suite's too), study point, estimator, law,
reference, encoder, load and force."""
from dataclasses import replace
import itertools
import json
import math
from pathlib import Path
import subprocess
import sys

from hypothesis import given, settings, strategies as st
import numpy as np
import pytest

from friction_control.commands.compare import RUNS, build_run
from friction_control.control.estimators import (DisturbanceObserver, ExtendedStateObserver,
                                                 KalmanEstimator, ModelResidualEstimator,
                                                 PredictiveEstimator)
from friction_control.control.laws import ForceBalanceController, PDController, TrackingGains
from friction_control.physics.forces import (BandLimitedNoise, ExternalForce,
                                             PiecewiseLinearForce, SineForce, StepForce,
                                             ZeroForce)
from friction_control.physics.friction import (ConstantLoad, CoulombFriction, FrictionModel,
                                               LinearLoad, PiecewiseLinearLoad,
                                               StribeckFriction, ViscousFriction)
from friction_control.physics.plant import (PlantDivergedError, PlantParameters,
                                            _object_model, standard_model)
from friction_control.physics.reference import PointToPointReference, SineReference
from friction_control.sim import compiled
from friction_control.sim.scenario import Scenario
from friction_control.sim.simulation import CommandDivergedError, simulate
from friction_control.sim.metrics import compute_metrics
from friction_control.sim.study import Study, code_version, run_point

from conftest import CONFIG, REPO

pytestmark = pytest.mark.processes

SCENARIOS = sorted([*CONFIG.glob('*.yaml'), *CONFIG.glob('suite/*.yaml'),
                    *CONFIG.glob('suite_lugre/*.yaml')])
STUDIES = sorted((CONFIG / 'studies').glob('*.yaml'))


def assert_bit_for_bit(got: dict[str, np.ndarray], want: dict[str, np.ndarray]) -> None:
    """Every column of every sample, with NaN where the other has NaN."""
    assert got.keys() == want.keys()
    for name in want:
        assert np.array_equal(got[name], want[name], equal_nan=True), name


@pytest.mark.parametrize('path', SCENARIOS, ids=lambda p: p.name)
def test_every_shipped_scenario_compiled_equals_the_general_path_bit_for_bit(path: Path) -> None:
    """Every scenario file and suite row, its whole duration: the plant's stick-slip or LuGre
    friction (its bristle deflection ``z`` a column of both), the estimator, the law, the
    reference, the load and the encoder (noise and counts included) run the same arithmetic
    compiled."""
    scenario = Scenario.from_file(path)
    assert_bit_for_bit(simulate(scenario, engine='compiled'),
                       simulate(scenario, method='general'))


@pytest.mark.parametrize('name', ['paper_fig3_full_state.yaml', 'paper_fig3_position_only.yaml',
                                  'suite/03_alpha_3.yaml',
                                  'suite/12_noise_100um_position_only.yaml'])
def test_the_literal_balance_compiled_equals_the_general_path_bit_for_bit(name: str) -> None:
    """balance: literal (eq. 10 as printed, #29) on both variants, a stiffer spring and a noisy
    encoder, the whole duration: the same arithmetic compiled."""
    scenario = Scenario.from_file(CONFIG / name)
    scenario.set('controller', 'balance', 'literal')
    assert_bit_for_bit(simulate(scenario, engine='compiled'),
                       simulate(scenario, method='general'))


RUN_SCENARIOS = ('paper_fig3_full_state.yaml', 'paper_fig3_position_only.yaml',
                 'noisy_quantized_encoder.yaml', 'stribeck_viscous.yaml', 'random_load.yaml',
                 'suite/12_noise_100um_position_only.yaml')


@pytest.mark.parametrize('name', RUN_SCENARIOS)
@pytest.mark.parametrize('run', RUNS)
def test_every_compare_run_compiled_equals_the_general_path(name: str, run: str) -> None:
    """Every estimator (the Kalman filter with its friction jumps, the model residual with its
    model), the PD, ideal and hold-interval ideal laws, on both variants, noisy and quantised
    encoders, Stribeck friction and a random load with a step: 20 s, bit for bit."""
    scenario = Scenario.from_file(CONFIG / name)
    model = FrictionModel(CoulombFriction(0.9), StribeckFriction(0.2, 2.0),
                          load=LinearLoad(1.4))
    assert_bit_for_bit(simulate(scenario, 20.0, controller=build_run(run, scenario, model),
                                engine='compiled'),
                       simulate(scenario, 20.0, controller=build_run(run, scenario, model),
                                method='general'))


def study_points(path: Path) -> list:
    """Of a study, every entry of every axis once (the other axes at their first entry, the
    first replicate)."""
    study = Study.from_file(path)
    sizes = [len(a.entries) for a in study.axes] + [study.seeds.replicates]
    combos = list(itertools.product(*(range(n) for n in sizes)))
    points = study.points()
    chosen = [points[i] for i, combo in enumerate(combos)
              if combo[-1] == 0 and sum(1 for c in combo[:-1] if c) <= 1]
    return [pytest.param(path, p, id=f'{path.stem}-{p.index}') for p in chosen]


@pytest.mark.parametrize('path, point', [p for s in STUDIES for p in study_points(s)])
def test_study_points_compiled_equal_the_general_path(path: Path, point) -> None:
    """Every entry of every axis of the shipped studies (estimator, sample period, encoder
    noise, variant, Coulomb friction): the point's run on both engines, bit for bit."""
    scenario = Study.from_file(path).point_scenario(point)
    assert_bit_for_bit(simulate(scenario, engine='compiled'),
                       simulate(scenario, method='general'))


# -- the objects' own settings, drawn at random -------------------------------------------------
def frictions() -> st.SearchStrategy:
    loads = st.one_of(st.builds(ConstantLoad, st.floats(0.2, 2.0)),
                      st.builds(LinearLoad, st.floats(-1.0, 2.0)),
                      st.just(PiecewiseLinearLoad([-1.0, 0.0, 0.5], [0.5, 1.0, 1.8])))
    return st.builds(FrictionModel, st.builds(CoulombFriction, st.floats(0.0, 1.5)),
                     st.builds(StribeckFriction, st.floats(0.0, 0.5), st.floats(0.0, 3.0)),
                     st.builds(ViscousFriction, st.floats(0.0, 0.5)), loads)


def forces() -> st.SearchStrategy:
    sine = st.builds(SineForce, st.floats(-2.0, 2.0), st.floats(0.0, 5.0), st.floats(-3.0, 3.0))
    noise = st.builds(BandLimitedNoise, st.floats(0.0, 0.5), st.floats(0.5, 8.0),
                      st.integers(0, 9), st.integers(1, 40))
    profile = st.builds(PiecewiseLinearForce, st.just((0.5, 1.2, 2.0)),
                        st.lists(st.floats(-1.0, 1.0), min_size=3, max_size=3), st.booleans())
    step = st.builds(StepForce, st.floats(0.1, 2.5), st.floats(-1.0, 1.0))
    leaf = st.one_of(st.just(ZeroForce()), sine, noise, profile, step)
    return st.one_of(leaf, st.builds(lambda a, b: a + b, leaf, leaf),
                     st.builds(lambda a, b, c: a + (b + c), leaf, leaf, leaf))


@settings(max_examples=25, deadline=None)
@given(friction=frictions(), force=forces(),
       variant=st.sampled_from(['full_state', 'position_only']),
       estimator=st.sampled_from(['force_balance', 'paper', 'literal', 'eso1', 'eso2', 'dob',
                                  'predictive', 'reset', 'model_residual', 'kalman', 'pd']),
       hold=st.booleans(), waypoints=st.booleans())
def test_random_plants_forces_and_controllers_compiled_equal_the_python_engine(
        friction, force, variant, estimator, hold, waypoints) -> None:
    """Random loads (constant, linear, table), forces (sums of sines, noise, profiles, steps,
    nested either way), estimators with their settings, hold prediction and references: the
    objects' records compiled, against the objects themselves, 3 s bit for bit."""
    scenario = Scenario.from_file(CONFIG / 'paper_fig3_full_state.yaml')
    if variant == 'position_only':
        scenario.set('shared', 'measure_velocity', False)
        scenario.set('controller', 'variant', variant)
    scenario.set('plant', 'encoder.position_noise_m', 1e-6)
    scenario.set('plant', 'encoder.counts_per_m', 1e6)
    params = PlantParameters(1.0, 1.0, friction)
    scenario.plant_parameters = lambda: params  # type: ignore[method-assign]
    scenario.external_force = lambda: force  # type: ignore[method-assign]
    reference = (PointToPointReference([0.0, 1.0, 2.0], [0.0, 0.6, -0.3]) if waypoints
                 else SineReference(0.8, 1.3))

    def controller():
        gains = TrackingGains(3.0, 2.0)
        if estimator == 'pd':
            return PDController(1.0, 1.0, gains, variant=variant)
        made = {'force_balance': None,
                'paper': None,
                'literal': None,
                'eso1': ExtendedStateObserver(1.0, 1.0, 80.0, disturbance_order=1),
                'eso2': ExtendedStateObserver(1.0, 1.0, 80.0, disturbance_order=2),
                'dob': DisturbanceObserver(1.0, 1.0, variant=variant, pole=0.6, order=3),
                'predictive': PredictiveEstimator(1.0, 1.0, variant=variant, pole=0.3,
                                                  guard_speed=0.01),
                'reset': PredictiveEstimator(1.0, 1.0, variant=variant, pole=0.3,
                                             guard='reset'),
                'model_residual': ModelResidualEstimator(1.0, 1.0, friction, variant=variant,
                                                         pole=0.2, rest_speed=0.01),
                'kalman': KalmanEstimator(1.0, 1.0, process_noise=1e3, position_noise=1e-6,
                                          counts_per_metre=1e6, friction=friction)}[estimator]
        return ForceBalanceController(1.0, 1.0, gains, variant=variant,
                                      balance=estimator if estimator in ('paper', 'literal')
                                      else 'applied',
                                      estimator=made, hold_prediction=hold)
    try:
        want = simulate(scenario, 3.0, controller=controller(), reference=reference,
                        method='general')
    except CommandDivergedError as exc:
        with pytest.raises(CommandDivergedError) as caught:
            simulate(scenario, 3.0, controller=controller(), reference=reference,
                     engine='compiled')
        assert str(caught.value) == str(exc)
        return
    assert_bit_for_bit(simulate(scenario, 3.0, controller=controller(), reference=reference,
                                engine='compiled'), want)


def test_a_controller_run_compiled_ends_in_the_state_the_python_engine_leaves() -> None:
    """The compiled run works on copies of the objects' memories and writes them back: the
    controller continues from the same state on either engine."""
    scenario = Scenario.from_file(CONFIG / 'paper_fig3_full_state.yaml')
    ran = [build_run('kalman', scenario, scenario.friction()) for _ in range(2)]
    simulate(scenario, 2.0, controller=ran[0], engine='compiled')
    simulate(scenario, 2.0, controller=ran[1], method='general')
    for a, b in ((ran[0].memory, ran[1].memory),
                 (ran[0].estimator.memory, ran[1].estimator.memory)):
        assert np.array_equal(a, b, equal_nan=True)


def test_a_lugre_plant_compiled_equals_the_python_engine_on_a_table_load_and_a_step() -> None:
    """A LuGre stage on a table load (the load's own function, its slope by a central
    difference) under a sine and a step of the load: 10 s, ``z`` included, bit for bit."""
    scenario = Scenario.from_file(CONFIG / 'lugre_stage.yaml')
    objects = scenario.plant_parameters()
    table = PiecewiseLinearLoad([-0.5, 0.0, 0.4], [0.6, 1.0, 1.7])
    params = replace(objects, friction=replace(objects.friction, load=table))
    scenario.plant_parameters = lambda: params  # type: ignore[method-assign]
    scenario.external_force = lambda: SineForce(0.3, 0.5) + StepForce(4.0, 0.2)  # type: ignore
    got = simulate(scenario, 10.0, engine='compiled')
    assert_bit_for_bit(got, simulate(scenario, 10.0, method='general'))
    assert np.ptp(got['z']) > 0.0


def test_a_lugre_study_and_compare_run_compiled_with_the_python_engines_numbers() -> None:
    """A study over the bristles' stiffness and a compare run of a LuGre plant: on the
    compiled engine (no note, no fallback), the same metrics as on the Python engine."""
    from friction_control.commands.compare import run_one
    results = {}
    for engine in ('python', 'compiled'):
        study = Study.from_dict({
            'name': 'lugre_sigma0', 'scenario': str(CONFIG / 'lugre_stage.yaml'),
            'engine': engine, 'window_start_s': 1.0, 'set': {'shared.duration_s': 2.0},
            'axes': [{'parameter': 'plant.lugre.sigma0_n_per_m', 'values': [1e4, 1e6]}],
            'metrics': ['rms_tracking_error_m']})
        rows = [run_point(study.task(point, code_version())) for point in study.points()]
        assert [row['status'] for row in rows] == ['ok', 'ok'], rows
        results[engine] = [row['rms_tracking_error_m'] for row in rows]
    assert results['python'] == results['compiled']
    scenario = Scenario.from_file(CONFIG / 'lugre_stage.yaml')
    runs = {engine: run_one(scenario, scenario.controller(), 2.0, 1.0, engine=engine)[1]
            for engine in ('python', 'compiled')}
    assert runs['compiled']['engine'] == 'compiled' and 'engine_note' not in runs['compiled']
    assert ({k: v for k, v in runs['compiled'].items() if k != 'engine'}
            == {k: v for k, v in runs['python'].items() if k != 'engine'})


def test_a_lugre_run_compiled_leaves_the_stage_as_the_python_engine_does() -> None:
    """Neither engine keeps a plant between runs (each builds the scenario's stage afresh), so
    no bristle state is copied back: the memory a run leaves is its last ``z``, the same on
    both engines, and a longer run passes through the same samples."""
    scenario = Scenario.from_file(CONFIG / 'lugre_stage.yaml')
    got = simulate(scenario, 3.0, engine='compiled')
    want = simulate(scenario, 3.0, method='general')
    assert got['z'][-1] == want['z'][-1] and got['z'][-1] != 0.0
    longer = simulate(scenario, 4.0, engine='compiled')
    assert_bit_for_bit({k: v[:len(got['t'])] for k, v in longer.items()}, got)


def test_a_lugre_interval_that_overflows_is_refused_with_the_stages_message() -> None:
    """The compiled LuGre stage: 1 N for 10 ms, then 1e308 N leaves the float range; the
    record keeps its state and the message is the Python stage's, word for word."""
    scenario = Scenario.from_file(CONFIG / 'lugre_stage.yaml')
    plant, _, _, _ = compiled.records(scenario, 3.0)
    stages = compiled._compile()
    assert stages['advance_lugre'](plant, 10_000_000, 1.0)
    kept = plant.state.copy()
    assert not stages['advance_lugre'](plant, 1_000_000_000, 1e308)
    assert np.array_equal(plant.state, kept)
    from friction_control.physics.lugre import diverged_message
    from friction_control.sim.sampled_plant import SampledPlant
    python = SampledPlant.from_scenario(scenario).plant
    python.advance(0.01, 1.0)
    assert np.array_equal(kept[:4], [python.t, python.x, python.v, python.z])
    with np.errstate(all='ignore'), pytest.raises(PlantDivergedError) as caught:
        python.advance(1.0, 1e308)
    assert diverged_message(*plant.diverged) == str(caught.value)


def test_a_diverging_loop_raises_what_simulate_raises() -> None:
    """The paper's loop with max_command_n 3 N: the same error, word for word."""
    scenario = Scenario.from_file(CONFIG / 'paper_fig3_full_state.yaml')
    scenario.set('plant', 'max_command_n', 3.0)
    with pytest.raises(CommandDivergedError) as python:
        simulate(scenario, duration=20.0, method='general')
    with pytest.raises(CommandDivergedError) as compiled_error:
        simulate(scenario, duration=20.0, engine='compiled')
    assert str(compiled_error.value) == str(python.value)
    assert 'beyond max_command_n = 3 N' in str(compiled_error.value)


def test_a_plant_interval_that_overflows_is_refused_with_the_plants_message() -> None:
    """The compiled plant stage on a stage without spring or friction: 1e300 N for 1 s, then
    1e308 N overflows; the stage keeps its state and the message is the Python plant's."""
    scenario = Scenario.from_dict({'/**': {'ros__parameters': {
        'alpha_n_per_m': 0.0, 'friction': {'beta1_n': 0.0}}}})
    plant, _, _, _ = compiled.records(scenario, 3.0)
    stages = compiled._compile()
    assert stages['advance'](plant, 1_000_000_000, 1e300)
    kept = plant.state.copy()
    assert not stages['advance'](plant, 3_000_000_000, 1e308)
    assert np.array_equal(plant.state, kept)
    objects = scenario.plant_parameters()
    from friction_control.physics.plant import StickSlipPlant
    python = StickSlipPlant(objects, scenario.external_force(), method='general')
    python.advance(1.0, 1e300)
    with np.errstate(over='ignore'), pytest.raises(PlantDivergedError) as caught:
        python.advance(3.0, 1e308)
    from friction_control.physics.stickslip import diverged_message
    assert diverged_message(*plant.diverged) == str(caught.value)


class _Custom(ExternalForce):
    def __call__(self, t: float) -> float:
        return 0.1 * t


class _OwnUpdate(PDController):
    def update(self, meas, ref, oracle=None):
        return super().update(meas, ref, oracle)


def test_a_part_of_a_kind_of_its_own_is_refused_with_the_reason() -> None:
    """A force class of a user's, or a controller subclass with its own ``update``, has no
    record: the compiled engine names it and the Python engine runs it."""
    scenario = Scenario.from_file(CONFIG / 'paper_fig3_full_state.yaml')
    scenario.external_force = lambda: _Custom()  # type: ignore[method-assign]
    with pytest.raises(ValueError, match=r'no record of its external force \(a _Custom\)'):
        simulate(scenario, 1.0, engine='compiled')
    assert np.all(np.isfinite(simulate(scenario, 1.0)['tau1']))
    paper = Scenario.from_file(CONFIG / 'paper_fig3_full_state.yaml')
    own = _OwnUpdate(1.0, 1.0, TrackingGains())
    with pytest.raises(ValueError, match=r'no record of its controller \(a _OwnUpdate\)'):
        simulate(paper, 1.0, controller=own, engine='compiled')
    with pytest.raises(ValueError, match='engine must be one of'):
        simulate(paper, engine='cython')
    with pytest.raises(ValueError, match="Dormand-Prince path: method='general'"):
        simulate(paper, engine='compiled', method='auto')


def test_compiled_agrees_with_the_default_path() -> None:
    """Against simulate's default (the closed form where exact): the stage's trajectory to
    1e-9 m and 1e-8 m/s (the two plant paths agree to 7e-12 m)."""
    scenario = Scenario.from_file(CONFIG / 'paper_fig3_full_state.yaml')
    compiled_run, default = simulate(scenario, engine='compiled'), simulate(scenario)
    assert np.max(np.abs(compiled_run['x'] - default['x'])) <= 1e-9
    assert np.max(np.abs(compiled_run['v'] - default['v'])) <= 1e-8


# -- the standard form: the objects' arithmetic, in numbers -------------------------------------
finite = st.floats(-10.0, 10.0, allow_nan=False)
positive = st.floats(0.0, 5.0, allow_nan=False)


@settings(max_examples=300, deadline=None)
@given(friction=frictions(), force=forces(), t=finite, x=finite, v=finite,
       s=st.sampled_from([-1.0, 1.0]), u=finite)
def test_the_standard_form_computes_what_the_objects_compute(friction, force, t, x, v, s,
                                                             u) -> None:
    """The packed plant's functions and the force and friction objects' methods, every load
    and force: each value bit for bit (the same functions underneath)."""
    params = PlantParameters(mass=1.7, stiffness=0.6, friction=friction)
    standard = standard_model(params, force, 1e-11, 1e-13)
    objects = _object_model(params, force, 1e-11, 1e-13)
    assert standard is not None and standard.bandwidth == objects.bandwidth
    assert standard.tau1(t, standard.p) == objects.tau1(t, objects.p)
    assert standard.static_limit(x, standard.p) == objects.static_limit(x, objects.p)
    assert (standard.sliding_force(x, v, s, standard.p)
            == objects.sliding_force(x, v, s, objects.p))
    assert standard.rhs(t, x, v, s, u, standard.p) == objects.rhs(t, x, v, s, u, objects.p)
    assert (standard.tau1_integral(t, t + 0.3, 0.05, standard.p)
            == objects.tau1_integral(t, t + 0.3, 0.05, objects.p))


def test_noise_sums_its_sinusoids_as_numpy_sums_them() -> None:
    """The band-limited noise is the pairwise sum numpy's np.sum makes (its value on the
    machine the package was written on), in a function every engine runs."""
    for components in (1, 7, 8, 31, 32, 100, 128):
        noise = BandLimitedNoise(0.5, 5.0, seed=components, components=components)
        for t in np.linspace(0.0, 50.0, 101):
            angles = noise._freqs * t + noise._phases
            assert noise(t) == noise._amplitude * float(np.sum(np.array(
                [math.sin(a) for a in angles])))
    with pytest.raises(ValueError, match='1 to 128 components'):
        BandLimitedNoise(0.5, 5.0, components=129)


# -- where users meet it ------------------------------------------------------------------------
def test_the_command_line_engine_option() -> None:
    """simulate --engine compiled prints the metrics --engine python prints (both engines run
    the same plant path) and nothing else on stderr."""
    def run(*args: str) -> subprocess.CompletedProcess:
        return subprocess.run([sys.executable, '-m', 'friction_control', 'simulate', *args],
                              cwd=REPO, capture_output=True, text=True, timeout=600)
    scenario = 'config/stribeck_viscous.yaml'
    python = run(scenario, '--json', '--engine', 'python')
    compiled_run = run(scenario, '--json', '--engine', 'compiled')
    assert python.returncode == 0 and compiled_run.returncode == 0, compiled_run.stderr
    assert compiled_run.stderr == ''  # compiling says nothing (no numba warnings)
    a, b = json.loads(python.stdout), json.loads(compiled_run.stdout)
    assert a['engine'] == 'python' and b['engine'] == 'compiled'
    for key in a:
        if key not in ('wall_time_s', 'engine'):
            assert a[key] == b[key], key


def test_without_numba_the_commands_run_the_python_engine_with_the_same_numbers() -> None:
    """numba blocked (its import fails, as where it is not installed): simulate and compare
    run the Python engine, say so, say why on stderr, and print the very numbers the compiled
    engine prints."""
    blocked = ("import sys; sys.modules['numba'] = None; "
               'from friction_control.commands.cli import main; sys.exit(main(sys.argv[1:]))')

    def run(command: list[str], without: bool) -> subprocess.CompletedProcess:
        prefix = ['-c', blocked] if without else ['-m', 'friction_control']
        return subprocess.run([sys.executable, *prefix, *command], cwd=REPO,
                              capture_output=True, text=True, timeout=900)
    simulate_args = ['simulate', 'config/random_load.yaml', '--duration', '10', '--json']
    python, compiled_run = run(simulate_args, True), run(simulate_args, False)
    assert python.returncode == 0 and compiled_run.returncode == 0, python.stderr
    a, b = json.loads(python.stdout), json.loads(compiled_run.stdout)
    assert (a['engine'], b['engine']) == ('python', 'compiled')
    assert 'numba is not installed' in python.stderr and compiled_run.stderr == ''
    assert {k: v for k, v in a.items() if k not in ('engine', 'wall_time_s')} == {
        k: v for k, v in b.items() if k not in ('engine', 'wall_time_s')}
    compare_args = ['compare', 'config/paper_fig3_position_only.yaml', '--estimators', 'eso',
                    'kalman', 'ideal', '--duration', '8', '--window-start', '4', '--json']
    python, compiled_run = run(compare_args, True), run(compare_args, False)
    assert python.returncode == 0 and compiled_run.returncode == 0, python.stderr
    a, b = json.loads(python.stdout), json.loads(compiled_run.stdout)
    assert (a.pop('engine'), b.pop('engine')) == ('python', 'compiled')
    for out, engine in ((a, 'python'), (b, 'compiled')):  # what ran each, then the numbers
        assert {run: m.pop('engine') for run, m in out['runs'].items()} == {
            run: engine for run in out['runs']}
    assert a == b


def study(**changes) -> dict:
    data = {'name': 'engines', 'scenario': str(CONFIG / 'paper_fig3_full_state.yaml'),
            'window_start_s': 5.0, 'set': {'shared.duration_s': 10.0},
            'axes': [{'parameter': 'controller.g1', 'values': [1.5, 2.0]},
                     {'name': 'law', 'cases': {'fb': {'controller.law': 'force_balance'},
                                               'pd': {'controller.law': 'pd'}}}]}
    data.update(changes)
    return data


def test_a_study_on_the_compiled_engine() -> None:
    """``engine: compiled`` runs each point compiled (its metrics those of simulate on that
    engine, and of the Python engine on its plant path)."""
    compiled_study = Study.from_dict(study(engine='compiled'))
    assert compiled_study.engine == 'compiled'
    code = code_version()
    rows = [(p, run_point(compiled_study.task(p, code))) for p in compiled_study.points()]
    assert len(rows) == 4
    for point, row in rows:
        assert row['status'] == 'ok', row['error']
        expected = compute_metrics(simulate(compiled_study.point_scenario(point),
                                            method='general'), 5.0)
        for key, value in expected.items():
            assert row[key] == value or (isinstance(value, float) and math.isnan(value)
                                         and math.isnan(row[key])), key


def test_the_core_never_imports_numba() -> None:
    """numba is the compiled engine's alone: the core's modules import without it (the nodes'
    side of this, which needs rclpy, is test/test_node_imports.py)."""
    code = ('import sys; import friction_control.sim.simulation, friction_control.sim.study; '
            'print("numba" in sys.modules)')
    out = subprocess.run([sys.executable, '-c', code], cwd=REPO, capture_output=True,
                         text=True, timeout=120)
    assert out.returncode == 0, out.stderr
    assert out.stdout.split() == ['False']


def test_the_bench_times_the_compiled_loop_beside_the_plant_paths() -> None:
    """bench's offline figures carry the compiled loop, timed in the same rounds, with
    whether its columns equal the general path's (they do)."""
    from friction_control.sim.speed import offline_methods
    out = offline_methods(str(CONFIG / 'stribeck_viscous.yaml'), duration=2.0, rounds=1)
    compiled_figures = out['compiled']
    assert compiled_figures['equal_to_general'] is True
    assert compiled_figures['steps_per_s'] > 0.0 and compiled_figures['compile_s'] >= 0.0
    assert compiled_figures['speedup_over_general'] == pytest.approx(
        out['simulate']['general_us_per_step'] / compiled_figures['us_per_step'])
