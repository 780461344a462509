"""Scenario files: ROS 2 parameter-file YAML read without ROS, and the core objects they define.

A scenario keeps the shared physics under ``/**: ros__parameters:`` and each node's own
parameters under its name, so the very same file is given to every node with
``--params-file`` and to ``python -m friction_control simulate``. It is read as ROS gives it
to each node (:meth:`Scenario.from_dict`): ``/**`` and the node's own section, the later entry
winning; a file that would give the nodes different values of one ``/**`` parameter is
refused, saying what each node would get. Nested maps are flattened to dotted names, as ROS
does. Every key is checked against :mod:`friction_control.sim.parameters`; an unknown key, a
wrong type, a value out of range or an inconsistent combination raises
:class:`ScenarioError` naming the offending key.
"""
from __future__ import annotations

import math
from dataclasses import dataclass, field, fields, is_dataclass
from pathlib import Path
from typing import Any, Mapping, TypeVar, get_type_hints

from friction_control.control.laws import (Controller, ForceBalanceController, IdealController,
                                           PDController, TrackingGains)
from friction_control.control.settings import ControllerSettings
from friction_control.physics.encoder import Encoder
from friction_control.physics.forces import (BandLimitedNoise, ExternalForce, PiecewiseLinearForce,
                                             SineForce, SumForce, ZeroForce)
from friction_control.physics.friction import FrictionModel, NormalLoad
from friction_control.sim.clock import SampleClock
from friction_control.sim.friction_values import friction_of, normal_load_of
from friction_control.sim.parameter_yaml import ParameterFileError, load
from friction_control.sim.parameters import (NODE_NAMES, SECTIONS, SPECS, bound_errors,
                                             defaults, spec)
from friction_control.physics.lugre import LuGreFriction
from friction_control.physics.plant import PlantParameters
from friction_control.physics.reference import (ConstantReference, PointToPointReference,
                                                Reference, SineReference)


class ScenarioError(ValueError):
    """A scenario file that cannot be used; the message names the file and the key."""


def flatten(tree: Mapping[str, Any], prefix: str = '') -> dict[str, Any]:
    """``{'a': {'b': 1}}`` -> ``{'a.b': 1}``, the way ROS names nested parameters."""
    flat: dict[str, Any] = {}
    for key, value in tree.items():
        name = f'{prefix}{key}'
        if isinstance(value, Mapping):
            flat.update(flatten(value, name + '.'))
        else:
            flat[name] = value
    return flat


SHARED_READERS = ('plant', 'controller', 'reference')
"""The nodes that declare the ``/**`` parameters (each its own section besides; the recorder
declares only its own)."""
SHARED_HINTS = {
    'mass_kg': '; a controller that assumes another mass than the stage has sets '
               'model_mass_kg in its own section',
    'alpha_n_per_m': '; a controller that assumes another spring than the stage has sets '
                     'model_alpha_n_per_m in its own section',
}
"""What to write instead, for the ``/**`` parameters whose per-node value has a name of its
own."""
WILDCARDS = ('/**', '**')

Entry = tuple[str, str, dict[str, Any]]
"""One entry of a parameter file: its key as written (``/**``, ``plant``, ``/controller``), the
section it stands for (``shared`` or a node's name) and its parameters, flattened."""


def _is_shared(name: str) -> bool:
    return any(s.name == name for s in SPECS['shared'])


def parameter_entries(data: Any, source: str) -> list[Entry]:
    """A parameter file's tree as its entries, in the order they appear; structure checked."""
    if not isinstance(data, Mapping):
        raise ScenarioError(f'{source}: a scenario is a map of node names to '
                            f'ros__parameters, got {type(data).__name__}')
    entries: list[Entry] = []
    for node, body in data.items():
        key = str(node)
        section = 'shared' if key in WILDCARDS else key.lstrip('/')
        if section not in SECTIONS:
            raise ScenarioError(f'{source}: unknown section {node!r}; expected /** or one '
                                f'of {list(NODE_NAMES)}')
        if not (isinstance(body, Mapping) and set(body) == {'ros__parameters'}):
            raise ScenarioError(f'{source}: {node}: expected exactly one key '
                                f'ros__parameters')
        params = body['ros__parameters'] or {}
        if not isinstance(params, Mapping):
            raise ScenarioError(f'{source}: {node}.ros__parameters must be a map')
        entries.append((key, section, flatten(params)))
    return entries


def node_view(entries: list[Entry], node: str, name: str) -> tuple[str, Any] | None:
    """What ROS gives ``node`` for ``name`` from these entries: (the entry's key, the value),
    or None when no entry for it sets the name.

    rcl keeps a file's (and every ``-p``'s) entries in the order their node names first
    appear; rclpy applies each entry that matches the node, in that order, so a later entry
    wins (``/**`` before ``controller:``, as the package's files have it: the node's own
    section wins). No node sees another node's section.
    """
    found = None
    for key, section, flat in entries:
        if section in ('shared', node) and name in flat:
            found = (key, flat[name])
    return found


@dataclass
class Scenario:
    """Validated parameters of every section, with builders for the core objects."""

    values: dict[str, dict[str, Any]] = field(
        default_factory=lambda: {s: defaults(s) for s in SECTIONS})
    source: str = '<defaults>'

    # -- loading ---------------------------------------------------------------------------
    @classmethod
    def from_file(cls, path: str | Path) -> 'Scenario':
        """The scenario of a parameter file, its text read as ROS reads it
        (:mod:`friction_control.sim.parameter_yaml`: ``1e-05`` is a double, ``[1, 2.5]``
        refused, as for the nodes' ``--params-file``)."""
        path = Path(path)
        try:
            text = path.read_text()
        except OSError as exc:
            raise ScenarioError(f'{path}: cannot read scenario file: {exc.strerror}') from exc
        try:
            data = load(text, str(path))
        except ParameterFileError as exc:
            raise ScenarioError(str(exc)) from None
        return cls.from_dict(data, source=str(path))

    @classmethod
    def from_dict(cls, data: Any, source: str = '<dict>') -> 'Scenario':
        """The scenario a parameter file's tree holds, read as ROS gives it to each node.

        Each node gets the ``/**`` entries and its own section, applied in the order the
        entries first appear, the later one winning (rcl's parameter overrides, as rclpy
        applies them: :func:`node_view`); a node never sees another node's section. A node's
        parameter under ``/**`` therefore reaches that node, and a ``/**`` parameter under a
        node's name reaches that node only. Where that would give the nodes different values
        of one ``/**`` parameter (``mass_kg`` under ``plant:`` alone: the plant simulates 3 kg
        while the controller assumes the default 1 kg), the file has no single meaning and is
        refused with the values each node would get: one stage has one mass.
        """
        scenario = cls(source=source)
        entries = parameter_entries(data, source)
        for key, section, flat in entries:
            for name in flat:
                scenario._check_placement(key, section, name)
        for name in sorted({n for _, _, flat in entries for n in flat}):
            if name == 'use_sim_time':
                continue  # a ROS built-in every node understands; nothing to simulate
            if _is_shared(name):
                scenario._set_shared(entries, name)
            for node in NODE_NAMES:
                if any(s.name == name for s in SPECS[node]):
                    found = node_view(entries, node, name)
                    if found is not None:
                        key, value = found
                        scenario.set(node, name, value, where=f'{key}.ros__parameters.')
        scenario.validate()
        return scenario

    def _check_placement(self, key: str, section: str, name: str) -> None:
        """Refuse a name no node reads where it is written: a typo, or another node's."""
        if name == 'use_sim_time':
            return
        where = f'{key}.ros__parameters.{name}'
        if section == 'shared':
            if not any(s.name == name for specs in SPECS.values() for s in specs):
                known = ', '.join(s.name for s in SPECS['shared'])
                raise ScenarioError(f'{self.source}: unknown parameter {where}; no node '
                                    f"declares it (/** parameters: {known}; each node's own "
                                    f'in docs/parameters.md)')
            return
        if _is_shared(name) or any(s.name == name for s in SPECS[section]):
            return
        owners = [n for n in NODE_NAMES if any(s.name == name for s in SPECS[n])]
        hint = (f' ({name} is a parameter of the {" and ".join(owners)} node: under '
                f'{section}: it reaches no node that reads it)') if owners else ''
        known = ', '.join(s.name for s in SPECS[section])
        raise ScenarioError(f'{self.source}: unknown parameter {where}{hint}; known here: '
                            f'{known}, and the /** parameters')

    def _set_shared(self, entries: list['Entry'], name: str) -> None:
        """Set a ``/**`` parameter if every node that reads it gets one value, else refuse."""
        s = spec('shared', name)
        views: dict[str, tuple[str, Any]] = {}
        for node in SHARED_READERS:
            found = node_view(entries, node, name)
            if found is None:
                views[node] = ('the default', s.default)
                continue
            key, value = found
            try:
                views[node] = (f'{key}.ros__parameters', s.check(value))
            except ValueError as exc:
                raise ScenarioError(f'{self.source}: {key}.ros__parameters.{exc}') from None
        values = {repr(v) for _, v in views.values()}
        if len(values) > 1:
            got = '; '.join(f'the {node} {value!r} ({where})'
                            for node, (where, value) in views.items())
            hint = SHARED_HINTS.get(name, '')
            raise ScenarioError(
                f'{self.source}: {name} is a /** parameter that every node reads, and ROS '
                f'gives each node only /** and its own section: {got}. One stage has one '
                f'{name}: write it under /** (for every node){hint}')
        self.values['shared'][name] = next(iter(views.values()))[1]

    def set(self, section: str, name: str, value: Any, where: str = '') -> None:
        """Set one parameter after checking it; raise :class:`ScenarioError` if it is wrong.

        ``section`` is ``shared`` (the ``/**`` part) or a node's name, as the table has it: a
        ``/**`` parameter set under a node's name would reach that node alone under ROS, so it
        is refused here, naming the section to use.
        """
        if name == 'use_sim_time' and isinstance(value, bool):
            return  # a ROS built-in every node understands; nothing to simulate
        try:
            s = spec(section, name)
        except KeyError:
            if section != 'shared' and _is_shared(name):
                raise ScenarioError(
                    f'{self.source}: {where}{name} is a /** parameter (shared by every node): '
                    f'set it as shared.{name}; under {section} alone the other nodes would not '
                    f'get it{SHARED_HINTS.get(name, "")}') from None
            known = ', '.join(p.name for p in SPECS[section])
            raise ScenarioError(f'{self.source}: unknown parameter {where}{name}; '
                                f'known here: {known}') from None
        try:
            self.values[section][name] = s.check(value)
        except ValueError as exc:
            raise ScenarioError(f'{self.source}: {where}{exc}') from None

    def get(self, section: str, name: str) -> Any:
        return self.values[section][name]

    def validate(self) -> None:
        """Check combinations that single parameters cannot: the table's bounds between
        parameters, then every object built once."""
        for section in NODE_NAMES:
            errors = bound_errors(SPECS[section], {**self.values['shared'],
                                                   **self.values[section]})
            if errors:
                raise ScenarioError(f'{self.source}: {section}.ros__parameters.{errors[0]}')
        try:
            self.plant_parameters()
            self.external_force()
            self.encoder()
            self.reference()
            self.controller()
        except (ValueError, TypeError) as exc:
            if isinstance(exc, ScenarioError):
                raise
            raise ScenarioError(f'{self.source}: {exc}') from None

    # -- builders --------------------------------------------------------------------------
    @property
    def sample_period(self) -> float:
        return self.values['shared']['sample_period_s']

    @property
    def duration(self) -> float:
        return self.values['shared']['duration_s']

    def clock(self, duration: float | None = None) -> SampleClock:
        """The run's sample clock: every ``sample_period_s`` up to ``duration`` (s; default
        ``duration_s``)."""
        return SampleClock.of(self.sample_period, self.duration if duration is None
                              else duration)

    def normal_load(self) -> NormalLoad:
        try:
            return normal_load_of(self.values['shared'])
        except ValueError as exc:
            raise ScenarioError(f'{self.source}: {exc}') from None

    def friction(self) -> FrictionModel:
        self.normal_load()  # its errors name this scenario
        return friction_of(self.values['shared'])

    def plant_friction(self) -> FrictionModel | LuGreFriction:
        """The plant's own friction: :meth:`friction` (the static law, which the controller
        assumes), or with ``friction_dynamics: lugre`` the LuGre model whose steady sliding
        is that law (``lugre.stribeck_exponent`` 1, the default, so that ``exp(-|v|/vs)`` is
        eq. 2b's ``exp(-mu |v|)``; 2 gives the 1995 paper's Gaussian curve instead)."""
        static = self.friction()
        pl = self.values['plant']
        if pl['friction_dynamics'] != 'lugre':
            return static
        if not static.coulomb.beta1 > 0.0:
            raise ScenarioError(f'{self.source}: friction_dynamics lugre needs '
                                f'friction.beta1_n > 0 (the Coulomb level Fc of its bristles), '
                                f'got {static.coulomb.beta1}')
        if static.stribeck.beta2 > 0.0 and not static.stribeck.mu > 0.0:
            raise ScenarioError(f'{self.source}: friction_dynamics lugre needs '
                                f'friction.mu_s_per_m > 0 with a Stribeck term (its Stribeck '
                                f'velocity is 1/mu), got {static.stribeck.mu}')
        return LuGreFriction.from_static(static, pl['lugre.sigma0_n_per_m'],
                                         pl['lugre.sigma1_n_s_per_m'],
                                         pl['lugre.stribeck_exponent'])

    def plant_parameters(self) -> PlantParameters:
        sh, pl = self.values['shared'], self.values['plant']
        limit = pl['actuator_limit_n'] or math.inf
        return PlantParameters(mass=sh['mass_kg'], stiffness=sh['alpha_n_per_m'],
                               friction=self.plant_friction(), force_limit=limit)

    def external_force(self) -> ExternalForce:
        pl = self.values['plant']
        terms: list[ExternalForce] = []
        if pl['external_force.sine_amplitude_n'] != 0.0:
            terms.append(SineForce(pl['external_force.sine_amplitude_n'],
                                   pl['external_force.sine_frequency_rad_s'],
                                   pl['external_force.sine_phase_rad']))
        if pl['external_force.noise_std_n'] > 0.0:
            terms.append(BandLimitedNoise(pl['external_force.noise_std_n'],
                                          pl['external_force.noise_cutoff_rad_s'],
                                          pl['external_force.noise_seed']))
        times, values = pl['external_force.profile_times_s'], pl['external_force.profile_values_n']
        if times or values:
            if len(times) != len(values):
                raise ScenarioError(
                    f'{self.source}: external_force.profile_times_s has {len(times)} entries '
                    f'but external_force.profile_values_n has {len(values)}')
            try:
                terms.append(PiecewiseLinearForce(times, values,
                                                  hold=pl['external_force.profile_hold']))
            except ValueError as exc:
                raise ScenarioError(f'{self.source}: external_force.profile_*: {exc}') from None
        if not terms:
            return ZeroForce()
        return terms[0] if len(terms) == 1 else SumForce(tuple(terms))

    def encoder(self) -> Encoder:
        pl, sh = self.values['plant'], self.values['shared']
        return Encoder(counts_per_metre=pl['encoder.counts_per_m'],
                       position_noise_std=pl['encoder.position_noise_m'],
                       velocity_noise_std=pl['encoder.velocity_noise_m_s'],
                       measure_velocity=sh['measure_velocity'], seed=pl['encoder.seed'])

    def reference(self) -> Reference:
        return build_reference(self.values['reference'], self.source)

    def gains(self) -> TrackingGains:
        c = self.values['controller']
        return TrackingGains(c['g1'], c['g2'])

    def controller_settings(self) -> ControllerSettings:
        """The control law's parameters, typed (:func:`controller_settings`)."""
        return controller_settings(self.values['controller'])

    def controller(self) -> Controller | None:
        return build_controller(self.values['shared'], self.values['controller'],
                                self.friction(), self.source)


def build_reference(values: Mapping[str, Any], source: str = '') -> Reference:
    """The reference the ``reference`` section describes."""
    shape = values['shape']
    if shape == 'sine':
        return SineReference(values['amplitude_m'], values['frequency_rad_s'],
                             values['phase_rad'], values['offset_m'])
    if shape == 'constant':
        return ConstantReference(values['offset_m'])
    times, positions = values['waypoint_times_s'], values['waypoint_positions_m']
    if not times or len(times) != len(positions):
        raise ScenarioError(f'{source}: reference.waypoint_times_s and '
                            f'reference.waypoint_positions_m must be non-empty and of equal '
                            f'length ({len(times)} vs {len(positions)})')
    try:
        return PointToPointReference(times, positions)
    except ValueError as exc:
        raise ScenarioError(f'{source}: reference.waypoint_*: {exc}') from None


Section = TypeVar('Section')


def typed_section(cls: type[Section], values: Mapping[str, Any], prefix: str = '') -> Section:
    """The dataclass ``cls`` of a parameter group from a section's checked values: field ``f``
    is ``values[prefix + f]``, a field that is itself a dataclass the group ``prefix + f.``
    (:mod:`friction_control.control.settings`).

    :raises KeyError: for a field the table does not declare (a drift, caught at once).
    """
    hints = get_type_hints(cls)
    kwargs: dict[str, Any] = {}
    for f in fields(cls):  # type: ignore[arg-type]
        kind = hints[f.name]
        name = f'{prefix}{f.name}'
        kwargs[f.name] = (typed_section(kind, values, f'{name}.') if is_dataclass(kind)
                          else values[name])
    return cls(**kwargs)


def controller_settings(values: Mapping[str, Any]) -> ControllerSettings:
    """The ``controller`` section's control-law parameters, typed."""
    return typed_section(ControllerSettings, values)


def build_controller(shared: Mapping[str, Any], values: Mapping[str, Any],
                     friction: FrictionModel, source: str = '') -> Controller | None:
    """The controller the ``controller`` section describes; None for open loop."""
    settings = controller_settings(values)
    if settings.law == 'none':
        return None
    if settings.variant == 'full_state' and not shared['measure_velocity']:
        raise ScenarioError(f'{source}: controller.variant is full_state but '
                            f'measure_velocity is false (no velocity sensor): use '
                            f'position_only')
    try:
        gains = TrackingGains(settings.g1, settings.g2)
    except ValueError as exc:
        raise ScenarioError(f'{source}: controller.{exc}') from None
    mass, alpha = nominal_model(shared, settings)
    limit = settings.force_limit_n or math.inf
    law = settings.law
    if law == 'force_balance':
        from friction_control.control.estimators import build_estimator
        estimator = build_estimator(mass, alpha, shared['sample_period_s'], settings, values)
        return ForceBalanceController(mass, alpha, gains, variant=settings.variant,
                                      balance=settings.balance, force_limit=limit,
                                      estimator=estimator,
                                      hold_prediction=settings.hold_prediction)
    if law == 'pd':
        return PDController(mass, alpha, gains, variant=settings.variant, force_limit=limit)
    # the oracle knows the plant: its own mass and spring, never the nominal ones
    return IdealController(shared['mass_kg'], shared['alpha_n_per_m'], gains, friction,
                           force_limit=limit)


def nominal_model(shared: Mapping[str, Any],
                  settings: ControllerSettings) -> tuple[float, float]:
    """The mass (kg) and spring constant (N/m) the controller assumes.

    ``model_mass_kg`` (0: unset) and ``model_alpha_n_per_m`` (negative: unset) stand for the
    plant's ``mass_kg`` and ``alpha_n_per_m`` until set: a model the user knows, which real
    users never know exactly.
    """
    mass, alpha = settings.model_mass_kg, settings.model_alpha_n_per_m
    return (mass if mass > 0.0 else shared['mass_kg'],
            alpha if alpha >= 0.0 else shared['alpha_n_per_m'])
