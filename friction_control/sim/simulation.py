"""The sampled loop, without ROS: plant and encoder, reference, controller, one sample at a time.

:class:`SampledPlant` is exactly what the plant node runs; the reference and controller steps
are the core objects the other two nodes run. :func:`simulate` runs the sample's one sequence
(:func:`~friction_control.sim.sample.run_samples`) on them, in the order a lockstep run through
DDS takes, so the two agree sample for sample; with ``engine='compiled'`` the same sequence
runs compiled on their records (:mod:`friction_control.sim.compiled`). Time is the sample
clock's (:class:`~friction_control.sim.clock.SampleClock`), the nodes' own.
"""
from __future__ import annotations

import numpy as np

from friction_control.control.laws import Controller
from friction_control.control.plugins import CheckedEstimator
from friction_control.physics.plant import PlantDivergedError
from friction_control.physics.reference import Reference
from friction_control.sim.metrics import COLUMNS
from friction_control.sim.sample import (OK, CommandDivergedError, columns,
                                         command_diverged_message, run_samples)
from friction_control.sim.sampled_plant import SampledPlant
from friction_control.sim.scenario import Scenario

DIVERGED = (PlantDivergedError, CommandDivergedError)
"""What :func:`simulate` raises when the closed loop runs away (a study records the point as
failed with the message; the command line prints it)."""

ENGINES = ('compiled', 'python')
"""What runs :func:`simulate`'s loop: ``compiled`` (:mod:`friction_control.sim.compiled`: the
sample's functions compiled with numba, on the plant's Dormand-Prince path or LuGre's Radau
IIA) or ``python`` (the objects the nodes run, any scenario and any controller)."""


def fast_engine() -> str:
    """The engine the commands run unless told otherwise: ``compiled`` where numba imports,
    ``python`` where it does not (the same numbers either way: :func:`run_offline`)."""
    try:
        import numba  # noqa: F401  (the compiled engine's; imported here only to know)
    except ImportError:
        return 'python'
    return 'compiled'


PLUGIN_ENGINE_NOTE = ('runs on the Python engine: the compiled engine compiles the '
                      "package's own estimators, not one another package registers")
"""Why a run of a plugin estimator is not compiled (the commands print it)."""


def engine_for(controller: Controller | None, engine: str) -> tuple[str, str]:
    """The engine that runs ``controller`` when ``engine`` is asked for, and why, when it is
    another: an estimator of another package (a plugin) runs on the Python engine (every
    plant the scenario files make, LuGre's too, has a record)."""
    estimator = getattr(controller, 'estimator', None)
    if engine == 'compiled' and isinstance(estimator, CheckedEstimator):
        return 'python', f'estimator {estimator.name} is a plugin: it {PLUGIN_ENGINE_NOTE}'
    return engine, ''


def run_offline(scenario: Scenario, duration: float | None = None,
                controller: Controller | None = None, reference: Reference | None = None,
                *, engine: str) -> dict[str, np.ndarray]:
    """What the commands (``simulate``, ``compare``, ``sweep``) run: :func:`simulate` on
    ``engine``, on the plant path the two engines share (Dormand-Prince,
    ``method='general'``; a LuGre plant its own Radau IIA integrator), so that the choice of
    engine changes no number. A plugin estimator runs on the Python engine
    (:func:`engine_for`; the commands say so)."""
    controller = controller if controller is not None else scenario.controller()
    return simulate(scenario, duration, controller, reference, method='general',
                    engine=engine_for(controller, engine)[0])


def simulate(scenario: Scenario, duration: float | None = None,
             controller: Controller | None = None,
             reference: Reference | None = None,
             method: str | None = None, engine: str = 'python') -> dict[str, np.ndarray]:
    """Run the scenario's closed (or open) loop offline; one row per sample.

    A LuGre plant (``friction_dynamics: lugre``) adds the column ``z``, the bristle
    deflection (m) at each sample.

    The scenario's ``timing_mode`` is irrelevant here: this is the lockstep sequence. With
    ``controller=None`` the scenario's own controller is used; ``law: none`` is open loop
    (``tau2 = 0``). ``method`` selects the plant's slip integration (see
    :class:`~friction_control.physics.plant.StickSlipPlant`; default ``'auto'``).
    ``engine='compiled'`` runs the loop compiled, on the Dormand-Prince path (``method`` must
    be ``'general'`` or left out; a LuGre plant on its Radau IIA integrator, ``z`` included):
    equal to ``engine='python', method='general'`` bit for bit;
    it raises ValueError for a part it has no record of
    (:func:`friction_control.sim.compiled.records`).

    :raises PlantDivergedError: the stage's state overflowed under a finite command.
    :raises CommandDivergedError: the controller's command is beyond ``max_command_n``
        (what the plant node drops as implausible), inf or NaN.
    """
    if engine not in ENGINES:
        raise ValueError(f'engine must be one of {ENGINES}, got {engine!r}')
    if engine == 'compiled':
        if method not in (None, 'general'):
            raise ValueError("the compiled engine runs the plant's Dormand-Prince path: "
                             f"method='general' (or none), not {method!r}")
        from friction_control.sim.compiled import simulate_compiled
        return simulate_compiled(scenario, duration, controller, reference)
    clock = scenario.clock(duration)
    plant = SampledPlant.from_scenario(scenario, method=method or 'auto')
    if plant.has_memory:
        plant.bristle_deflections = []
    ref = reference if reference is not None else scenario.reference()
    ctrl = controller if controller is not None else scenario.controller()
    rows = np.empty((clock.samples, len(COLUMNS)))
    plausible = scenario.values['plant']['max_command_n']
    status, k, tau2, t, x_meas, v = run_samples(clock.last_index, clock.period_ns, plant, ref,
                                                ctrl, plausible, rows)
    if status != OK:  # on the objects the plant raises itself
        raise CommandDivergedError(command_diverged_message(k, tau2, t, x_meas, v, plausible))
    out = columns(rows)
    if plant.bristle_deflections is not None:  # LuGre: its state beyond x and v
        out['z'] = np.array(plant.bristle_deflections)
    return out


def write_trajectory_csv(columns: dict[str, np.ndarray], path: str) -> None:
    """One row per sample, header line first."""
    names = list(columns)
    data = np.column_stack([columns[c] for c in names])
    np.savetxt(path, data, delimiter=',', header=','.join(names), comments='', fmt='%.17g')
