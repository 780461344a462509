"""The static friction law that a scenario's shared values describe, built in one place.

:meth:`~friction_control.sim.scenario.Scenario.friction` builds it for a scenario, and the
parameter table (:mod:`~friction_control.sim.parameters`) builds it for the bound it derives
from it (a force limit above the breakaway force), so neither module imports the other.
"""
from __future__ import annotations

from typing import Any, Mapping

from friction_control.physics.friction import (CoulombFriction, ConstantLoad, FrictionModel,
                                               LinearLoad, NormalLoad, PiecewiseLinearLoad,
                                               StribeckFriction, ViscousFriction)


def normal_load_of(shared: Mapping[str, Any]) -> NormalLoad:
    """phi(x) from ``normal_load.*``; ValueError naming the parameter that is wrong."""
    shape = shared['normal_load.shape']
    if shape == 'constant':
        return ConstantLoad(shared['normal_load.value'])
    if shape == 'linear':
        return LinearLoad(shared['normal_load.k_per_m'])
    xs, ys = shared['normal_load.table_x_m'], shared['normal_load.table_values']
    if not xs:
        raise ValueError('normal_load.shape is table but normal_load.table_x_m is empty')
    if len(xs) != len(ys):
        raise ValueError(f'normal_load.table_x_m has {len(xs)} entries but '
                         f'normal_load.table_values has {len(ys)}')
    try:
        return PiecewiseLinearLoad(xs, ys)
    except ValueError as exc:
        raise ValueError(f'normal_load.table_*: {exc}') from None


def friction_of(shared: Mapping[str, Any]) -> FrictionModel:
    """Eqs. (2)-(4) from ``friction.*`` and ``normal_load.*``; ValueError as
    :func:`normal_load_of`, or from a friction term's own check."""
    return FrictionModel(coulomb=CoulombFriction(shared['friction.beta1_n']),
                         stribeck=StribeckFriction(shared['friction.beta2_n'],
                                                   shared['friction.mu_s_per_m']),
                         viscous=ViscousFriction(shared['friction.beta3_n_s_per_m']),
                         load=normal_load_of(shared))
