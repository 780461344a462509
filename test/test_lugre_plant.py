"""LuGre as the plant of a scenario (``friction_dynamics: lugre``): what ``simulate`` (and so
the plant node, which runs the same ``SampledPlant``) does with it.

The physical check is a limit: as the bristles stiffen (sigma0 -> inf, damping ratio held),
LuGre's motion tends to that of the exact stick-slip plant on the same static law, which is
integrated by a different method altogether (event-located Dormand-Prince or closed form).
"""
from __future__ import annotations

import math

import numpy as np
import pytest

from friction_control.physics.lugre import LuGreFriction, LuGreStage
from friction_control.sim.scenario import Scenario, ScenarioError
from friction_control.sim.sampled_plant import SampledPlant
from friction_control.sim.simulation import simulate

from conftest import scenario_path

pytestmark = pytest.mark.core


def lugre(name: str, sigma0: float | None = None, damping_ratio: float = 0.5) -> Scenario:
    """Scenario ``name`` with its plant's friction made LuGre; with ``sigma0``, bristles of
    that stiffness and ``sigma1`` for ``damping_ratio`` on the stage's mass."""
    scenario = Scenario.from_file(scenario_path(name))
    plant = scenario.values['plant']
    plant['friction_dynamics'] = 'lugre'
    if sigma0 is not None:
        plant['lugre.sigma0_n_per_m'] = sigma0
        plant['lugre.sigma1_n_s_per_m'] = 2.0 * damping_ratio * math.sqrt(
            sigma0 * scenario.values['shared']['mass_kg'])
    scenario.validate()
    return scenario


def test_lugre_tends_to_the_exact_stick_slip_plant_as_the_bristles_stiffen() -> None:
    """Fig. 2's open loop (stick-slip on the paper's load phi = 1 + 1.5 x), 20 s: the largest
    distance to the static plant's path falls by more than 3 per decade of sigma0 (measured:
    0.051, 0.0103, 0.0022 m at 1e4, 1e5, 1e6 N/m), while the deflection stays the junctions'
    size Fs/sigma0."""
    want = simulate(Scenario.from_file(scenario_path('paper_fig2_open_loop')), duration=20.0)
    distances = []
    for sigma0 in (1e4, 1e5, 1e6):
        got = simulate(lugre('paper_fig2_open_loop', sigma0), duration=20.0)
        distances.append(float(np.abs(got['x'] - want['x']).max()))
        assert float(np.abs(got['z']).max()) <= 1.0 / sigma0 * (1.0 + 1e-9)
    assert distances[0] > 3.0 * distances[1] > 9.0 * distances[2], distances
    assert distances[2] < 5e-3, distances


def test_the_lugre_scenario_tracks_as_its_static_law_does_and_reports_z() -> None:
    """``config/lugre_stage.yaml``: the stage of ``stribeck_viscous.yaml`` with LuGre bristles
    under the paper's force balance, which models no friction: its tracking error is that of
    the static law's run within 10 % (measured: 0.2 %), and ``simulate`` adds the column z,
    within Fs/sigma0 and nonzero."""
    from friction_control.sim.metrics import compute_metrics
    scenario = Scenario.from_file(scenario_path('lugre_stage'))
    static = Scenario.from_file(scenario_path('stribeck_viscous'))
    got, want = simulate(scenario, duration=20.0), simulate(static, duration=20.0)
    assert 'z' not in want and len(got['z']) == len(got['t'])
    friction = scenario.plant_parameters().friction
    assert isinstance(friction, LuGreFriction)
    assert 0.5 * friction.max_deflection < float(np.abs(got['z']).max()) <= (
        friction.max_deflection * (1.0 + 1e-12))
    rms, rms_static = (compute_metrics(run)['rms_tracking_error_m'] for run in (got, want))
    assert rms == pytest.approx(rms_static, rel=0.1)
    assert all(np.isfinite(got[name]).all() for name in ('x', 'v', 'friction', 'psi_hat'))


def test_the_plant_is_a_lugre_stage_whose_steady_law_is_the_files() -> None:
    """The file's static law is LuGre's steady sliding: ``Fc = beta1``, ``Fs = beta1 +
    beta2``, ``vs = 1/mu``, ``sigma2 = beta3``, the same load, the file's sigma0 and sigma1."""
    scenario = Scenario.from_file(scenario_path('lugre_stage'))
    plant = SampledPlant.from_scenario(scenario).plant
    assert isinstance(plant, LuGreStage) and plant.integrator == 'radau_iia'
    static = scenario.friction()
    friction = plant.friction
    assert (friction.coulomb_n, friction.static_n, friction.stribeck_velocity_m_s,
            friction.sigma2_n_s_per_m, friction.sigma0_n_per_m, friction.sigma1_n_s_per_m,
            friction.stribeck_exponent) == (0.5, 1.2, 1.0 / 3.0, 0.4, 1e5, 450.0, 1.0)
    for v in (0.05, -0.3, 2.0):
        assert friction.steady_force(0.0, v) == pytest.approx(
            static.sliding_force(0.0, v, math.copysign(1.0, v)), rel=1e-12)


def test_the_gaussian_stribeck_curve_of_the_1995_paper_by_its_exponent() -> None:
    """``lugre.stribeck_exponent: 2``: steady sliding at ``Fc + (Fs - Fc) exp(-(v mu)^2)``,
    the 1995 paper's curve with ``vs = 1/mu``, instead of eq. 2b's."""
    scenario = Scenario.from_file(scenario_path('lugre_stage'))
    scenario.set('plant', 'lugre.stribeck_exponent', 2.0)
    scenario.validate()
    friction = scenario.plant_parameters().friction
    assert isinstance(friction, LuGreFriction) and friction.stribeck_exponent == 2.0
    v = 0.2
    assert friction.steady_force(0.0, v) == pytest.approx(
        0.5 + 0.7 * math.exp(-(v * 3.0) ** 2) + 0.4 * v, rel=1e-12)


@pytest.mark.parametrize('shared, said', [
    ({'friction.beta1_n': 0.0}, 'friction_dynamics lugre needs friction.beta1_n > 0'),
    ({'friction.mu_s_per_m': 0.0}, 'friction_dynamics lugre needs friction.mu_s_per_m > 0'),
])
def test_a_lugre_plant_the_static_law_cannot_give_is_refused(shared: dict[str, float],
                                                             said: str) -> None:
    scenario = Scenario.from_file(scenario_path('lugre_stage'))
    scenario.values['shared'].update(shared)
    with pytest.raises(ScenarioError, match=said):
        scenario.validate()


def test_the_compiled_engine_records_the_stage_and_refuses_a_force_of_its_own() -> None:
    """The record of a LuGre plant holds the stage's own numbers and state (the bristles
    relaxed); a force class of a user's has no record, and the compiled engine names it."""
    from friction_control.physics.forces import ExternalForce
    from friction_control.sim.compiled import LuGreRecord, records
    scenario = Scenario.from_file(scenario_path('lugre_stage'))
    plant = records(scenario, 1.0, None, None)[0]
    stage = SampledPlant.from_scenario(scenario).plant
    assert isinstance(plant, LuGreRecord) and isinstance(stage, LuGreStage)
    assert plant.model.p == stage.model.p and plant.model.force.sine == stage.model.force
    assert plant.state.tolist() == [stage.t, stage.x, stage.v, stage.z, stage.direction,
                                    stage.h, stage.reversals, stage.steps]

    class Own(ExternalForce):
        def __call__(self, t: float) -> float:
            return 0.1 * t
    scenario.external_force = lambda: Own()  # type: ignore[method-assign]
    with pytest.raises(ValueError, match=r'no record of its external force \(a Own\)'):
        records(scenario, 1.0, None, None)


def test_the_actuator_limit_saturates_a_lugre_plant() -> None:
    """The report's applied force is the saturated one, as the static plant's is."""
    stage = LuGreStage(1.0, 0.0, LuGreFriction(), force_limit=2.0)
    report = stage.advance(0.01, 50.0)
    assert report.applied_force == 2.0 and stage.saturate(-7.0) == -2.0


def test_a_study_axis_over_the_bristles_runs_and_sweep_says_nothing_of_the_engine() -> None:
    """A study over ``plant.lugre.sigma0_n_per_m``: its points run, the bristles change the
    metric, and on the compiled engine ``sweep`` has no note (a LuGre plant is compiled like
    any other; test_compiled.py holds the engines equal on it)."""
    from friction_control.commands.sweep import plugin_note
    from friction_control.sim.study import Study, code_version
    from friction_control.sim.study.points import run_point

    def study(engine: str) -> Study:
        return Study.from_dict({
            'name': 'lugre_sigma0', 'scenario': str(scenario_path('lugre_stage')),
            'engine': engine, 'window_start_s': 1.0, 'set': {'shared.duration_s': 2.0},
            'axes': [{'parameter': 'plant.lugre.sigma0_n_per_m', 'values': [1e4, 1e6]}],
            'metrics': ['rms_tracking_error_m']})
    python = study('python')
    rows = [run_point(python.task(point, code_version())) for point in python.points()]
    assert [row['status'] for row in rows] == ['ok', 'ok'], rows
    assert rows[0]['rms_tracking_error_m'] != rows[1]['rms_tracking_error_m']
    assert plugin_note(study('compiled')) == ''


def test_a_lugre_plant_keeps_the_engine_asked_for() -> None:
    """No fallback: the compiled engine has a record of the LuGre plant, so the commands run
    it there and print no note."""
    from friction_control.sim.simulation import engine_for
    scenario = Scenario.from_file(scenario_path('lugre_stage'))
    assert engine_for(scenario.controller(), 'compiled') == ('compiled', '')
    assert engine_for(scenario.controller(), 'python') == ('python', '')


def test_a_reason_shared_by_every_run_is_said_once() -> None:
    """compare's notes: a reason every run shares is one line; a plugin's names its run."""
    from friction_control.commands.compare import note_lines
    assert note_lines({'eq10': 'shared', 'eso': 'shared'}, 2) == ['- every run: shared']
    assert note_lines({'dob1': 'plugin', 'eq10': 'shared', 'eso': 'shared'}, 4) == [
        '- dob1: plugin', '- eq10, eso: shared']
