"""How fast the offline loop runs: the plant's general and fast slip methods and the compiled
loop timed side by side, in interleaved rounds, with whether they agree.

``bench`` (its offline part) and ``benchmarks/bench_offline.py`` print these figures; nothing
here imports ROS.
"""
from __future__ import annotations

import time
from typing import Any

import numpy as np

OFFLINE_METHOD_SCENARIOS = ('config/paper_fig3_full_state.yaml', 'config/stribeck_viscous.yaml')
"""Where the plant's two slip methods are timed side by side: the paper's scenario (closed
form) and the full friction law (Stribeck: Dormand-Prince with the plant's own right-hand
side)."""
OFFLINE_LEVELS = ('plant', 'sampled_plant', 'simulate')
"""``plant``: StickSlipPlant.advance over one sample interval, replaying the scenario's own
commands; ``sampled_plant``: SampledPlant.advance_to and sample (what the plant node runs per
sample); ``simulate``: the whole offline loop with encoder, reference and controller."""


def offline_methods(scenario_path: str, *, duration: float | None = None,
                    rounds: int = 3) -> dict[str, Any]:
    """The general and the fast plant method timed side by side on one scenario: steps/s of
    each level of :data:`OFFLINE_LEVELS`, best of ``rounds`` interleaved rounds, and the
    ratio fast / general. Also checks that both gave the same trajectory (max |dx|)."""
    from friction_control.physics.plant import StickSlipPlant
    from friction_control.sim.scenario import Scenario
    from friction_control.sim.sampled_plant import SampledPlant
    from friction_control.sim.simulation import simulate
    scenario = Scenario.from_file(scenario_path)
    duration = scenario.duration if duration is None else duration
    columns = simulate(scenario, duration)
    commands = columns['tau2'][:-1].tolist()
    clock = scenario.clock(duration)
    times_ns = [clock.time_ns(k + 1) for k in range(len(commands))]
    times = [t / 1e9 for t in times_ns]
    pl = scenario.values['plant']

    def plant(method: str) -> float:
        core = StickSlipPlant(scenario.plant_parameters(), scenario.external_force(),
                              x0=pl['initial_position_m'], v0=pl['initial_velocity_m_s'],
                              method=method)
        started = time.perf_counter()
        for t_end, tau2 in zip(times, commands):
            core.advance(t_end, tau2)
        return time.perf_counter() - started

    def sampled_plant(method: str) -> float:
        sampled = SampledPlant.from_scenario(scenario, method)
        started = time.perf_counter()
        for t_ns, tau2 in zip(times_ns, commands):
            sampled.sample()
            sampled.advance_to(t_ns, tau2)
        sampled.sample()
        return time.perf_counter() - started

    def whole(method: str) -> float:
        started = time.perf_counter()
        simulate(scenario, duration, method=method)
        return time.perf_counter() - started

    def compiled() -> float:
        started = time.perf_counter()
        simulate(scenario, duration, engine='compiled')
        return time.perf_counter() - started

    started = time.perf_counter()
    compiled_columns = simulate(scenario, duration, engine='compiled')  # compiles, first time
    compile_s = time.perf_counter() - started
    runs = {'plant': plant, 'sampled_plant': sampled_plant, 'simulate': whole}
    best = {(level, m): float('inf') for level in OFFLINE_LEVELS for m in ('general', 'auto')}
    best_compiled = float('inf')
    for _ in range(rounds):
        for level, run in runs.items():
            for method in ('general', 'auto'):
                best[level, method] = min(best[level, method], run(method))
        best_compiled = min(best_compiled, compiled())
    steps = len(commands)
    general_columns = simulate(scenario, duration, method='general')
    out: dict[str, Any] = {
        'scenario': scenario_path, 'duration_s': duration, 'steps': steps, 'rounds': rounds,
        'integrator': SampledPlant.from_scenario(scenario).plant.integrator,
        'max_abs_dx_m': float(max(abs(a - b) for a, b in zip(
            general_columns['x'], columns['x'])))}
    for level in OFFLINE_LEVELS:
        general, fast = best[level, 'general'], best[level, 'auto']
        out[level] = {'general_steps_per_s': steps / general, 'fast_steps_per_s': steps / fast,
                      'general_us_per_step': 1e6 * general / steps,
                      'fast_us_per_step': 1e6 * fast / steps, 'speedup': general / fast}
    out['compiled'] = {
        'steps_per_s': steps / best_compiled, 'us_per_step': 1e6 * best_compiled / steps,
        'speedup_over_general': best['simulate', 'general'] / best_compiled,
        'speedup_over_fast': best['simulate', 'auto'] / best_compiled, 'compile_s': compile_s,
        'equal_to_general': all(np.array_equal(compiled_columns[k], general_columns[k],
                                               equal_nan=True) for k in general_columns)}
    return out
