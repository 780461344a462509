"""One point of a study run as ``simulate`` runs a scenario file, anywhere, by values alone.

A :class:`PointTask` carries everything a point needs (the base values, the point's
assignments, the metric window, the engine and the code version), no file and no study, so a
Dask worker runs it as this process would; :func:`run_point` never raises for the point, it
records what happened as the row's ``status`` and ``error``. :func:`code_version` is a hash of
the sources a point runs, compared between the driver and every worker.
"""
from __future__ import annotations

import copy
import hashlib
import math
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Mapping

from friction_control.sim.metrics import compute_metrics
from friction_control.sim.scenario import Scenario
from friction_control.sim.simulation import DIVERGED, run_offline

STATUSES = ('ok', 'unstable', 'failed', 'lost')
"""``ok``: metrics computed. ``unstable``: the point's loop diverged (``simulate`` stopped it,
the reason in ``error``); a result like ``ok``, final. ``failed``: the point itself failed (a bad
combination, a non-finite metric); final, a re-run keeps it. ``lost``: the execution failed (a
worker died too often, other code on a worker); a re-run computes it again."""
FINAL = ('ok', 'unstable', 'failed')
"""The statuses that answer a point (``failed`` unless retried)."""


@dataclass(frozen=True)
class PointTask:
    """What a worker needs to run a point: no file, no study, only values."""

    point_id: str
    source: str
    base: dict[str, dict[str, Any]]
    assignments: dict[str, Any]
    window_start: float | None
    code: str
    engine: str = 'compiled'
    """What runs the point (:data:`~friction_control.sim.simulation.ENGINES`)."""


def point_scenario(base: Mapping[str, Mapping[str, Any]], assignments: Mapping[str, Any],
                   source: str) -> Scenario:
    """The base values with ``assignments`` set, checked as a scenario file is checked."""
    scenario = Scenario(values=copy.deepcopy({s: dict(v) for s, v in base.items()}),
                        source=source)
    for address, value in assignments.items():
        section, name = address.split('.', 1)
        scenario.set(section, name, value, where=f'{section}.')
    scenario.validate()
    return scenario


PACKAGE_ROOT = Path(__file__).resolve().parents[2]
"""The folder ``friction_control``."""


def _source_files() -> list[Path]:
    files = [PACKAGE_ROOT / 'interface.py']
    for layer in ('physics', 'control', 'sim'):
        files += sorted((PACKAGE_ROOT / layer).rglob('*.py'))  # sim/study/ too
    return files


def _hash_sources() -> str:
    h = hashlib.sha256()
    for path in _source_files():
        h.update(path.relative_to(PACKAGE_ROOT).as_posix().encode())
        h.update(path.read_bytes())
    return h.hexdigest()[:12]


_CODE_VERSION = _hash_sources()
"""Taken when this module is imported, with the modules it runs: the code in memory, even if
the files change later."""


def code_version() -> str:
    """A hash of the sources a point runs (physics, control, sim): equal on every worker that
    runs the same code, so a worker with other code is caught instead of mixing results."""
    return _CODE_VERSION


def non_finite(metrics: Mapping[str, Any]) -> list[str]:
    """The metrics that came out NaN or infinite (None means "not defined", e.g. open loop)."""
    return [k for k, v in metrics.items()
            if isinstance(v, float) and not math.isfinite(v)]


def warm_up(task: PointTask) -> float:
    """Run ``task``'s point for two samples on its engine; the seconds it took.

    A process's first run on the compiled engine imports numba and loads the loop from the
    disk cache (about a second here), or compiles it (a minute) after an edit: a worker does
    that before its first batch, all workers at once, instead of inside a point whose time
    then misleads the batch sizes. A failure is left for the point itself to report.
    """
    started = time.perf_counter()
    if task.engine == 'compiled':
        try:
            scenario = point_scenario(task.base, task.assignments, task.source)
            run_offline(scenario, 1.5 * scenario.sample_period, engine=task.engine)
        except Exception:  # noqa: BLE001  (the point's own row says what is wrong)
            pass
    return time.perf_counter() - started


def run_point(task: PointTask) -> dict[str, Any]:
    """Run one point exactly as ``simulate`` runs a scenario file; never raises for the point.

    Returns ``point_id``, ``status`` (see :data:`STATUSES`), ``error`` (the reason, or None),
    the metrics ``simulate`` prints and ``code`` (this process's :func:`code_version`).
    """
    row: dict[str, Any] = {'point_id': task.point_id, 'status': 'ok', 'error': None,
                           'code': code_version()}
    if task.code != row['code']:
        row.update(status='lost', error=f'worker runs other code ({row["code"]}, the study '
                   f'{task.code}): install the same friction_control on every worker')
        return row
    try:
        scenario = point_scenario(task.base, task.assignments, task.source)
        started = time.perf_counter()
        columns = run_offline(scenario, engine=task.engine)
        elapsed = time.perf_counter() - started
        metrics = compute_metrics(columns, task.window_start)
    except DIVERGED as exc:  # the loop ran away: the point's result
        row.update(status='unstable', error=f'{type(exc).__name__}: {exc}')
        return row
    except Exception as exc:  # the point's own failure, recorded as its result
        row.update(status='failed', error=f'{type(exc).__name__}: {exc}')
        return row
    metrics['wall_time_s'] = elapsed
    bad = non_finite(metrics)
    if bad:
        row.update(status='failed', error='non-finite metrics: ' + ', '.join(
            f'{k}={metrics[k]}' for k in bad))
    row.update(metrics)
    return row


def scenario_document(scenario: Scenario) -> dict[str, Any]:
    """``scenario`` as a ROS 2 parameter file (``/**`` and node sections, nested names)."""
    doc: dict[str, Any] = {}
    for section, values in scenario.values.items():
        tree: dict[str, Any] = {}
        for name, value in values.items():
            *groups, leaf = name.split('.')
            node = tree
            for group in groups:
                node = node.setdefault(group, {})
            node[leaf] = copy.deepcopy(value)
        doc['/**' if section == 'shared' else section] = {'ros__parameters': tree}
    return doc
