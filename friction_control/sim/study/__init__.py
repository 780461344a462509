"""Parameter studies without ROS or Dask: the study file, its points, one point's run.

A study names a base scenario file and axes over any of its parameters; it expands to the
Cartesian product of its axes times its seed replicates, and each point is the base scenario
with the point's values set, run exactly as ``simulate`` runs a scenario file (``simulate``,
then ``compute_metrics``), giving one result row.

Everything a point computes follows from the point itself (its seeds and its id are hashes of
its values), so no result depends on where, when or in which order points run, and a row
computed once is valid for every later run of a study that contains the same point (``sweep``
resumes on it). One idea per module:

* :mod:`~friction_control.sim.study.schema`: the study file checked (axes, seeds, summary,
  figures) and the points it expands to;
* :mod:`~friction_control.sim.study.points`: one point's run, by values alone, and the code
  version every worker must share;
* :mod:`~friction_control.sim.study.results`: the rows reduced for the summary and figures.

The execution (Dask, journal, progress, files, figures) is
:mod:`friction_control.commands.sweep`; the study format is documented in docs/studies.md.
"""
from friction_control.sim.study.points import (FINAL, STATUSES, PointTask, code_version,
                                               non_finite, point_scenario, run_point,
                                               scenario_document, warm_up)
from friction_control.sim.study.results import aggregate, finite, summarise
from friction_control.sim.study.schema import (AGGREGATES, GOALS, MAX_POINTS, METRICS,
                                               REPLICATE, RESERVED, SAMPLERS, SEED_MODULUS,
                                               STUDY_KEYS, STUDY_SECTIONS, Axis, FigureSpec,
                                               Point, Seeds, Study, StudyError, SummarySpec,
                                               address_of, canonical, checked, derive_seed,
                                               digest, grid_values, parameter, parse_axis,
                                               sample_entries)

__all__ = [
    'AGGREGATES', 'FINAL', 'GOALS', 'MAX_POINTS', 'METRICS', 'REPLICATE', 'RESERVED',
    'SAMPLERS', 'SEED_MODULUS', 'STATUSES', 'STUDY_KEYS', 'STUDY_SECTIONS', 'Axis',
    'FigureSpec', 'Point', 'PointTask', 'Seeds', 'Study', 'StudyError', 'SummarySpec',
    'address_of', 'aggregate', 'canonical', 'checked', 'code_version', 'derive_seed', 'digest',
    'finite', 'grid_values', 'non_finite', 'parameter', 'parse_axis', 'point_scenario',
    'run_point', 'sample_entries', 'scenario_document', 'summarise', 'warm_up',
]
