"""The base of the plant, controller and reference nodes: configured from the table, healthy.

A :class:`ConfiguredNode` declares its parameters
(:mod:`~friction_control.nodes.node_parameters`), pins its process to the CPUs it is given
and reports its health on ``/diagnostics``. The nodes hold no numerics: they build the core's
objects from these parameters and convert messages to and from the core's types
(:mod:`~friction_control.nodes.messages`).
"""
from __future__ import annotations

from typing import Any, Mapping, Sequence

from diagnostic_msgs.msg import DiagnosticArray
from rclpy.clock import Clock, ClockType
from rclpy.context import Context
from rclpy.node import Node
from rclpy.parameter import Parameter

from friction_control.interface import DIAGNOSTICS_TOPIC
from friction_control.nodes.messages import diagnostics_msg
from friction_control.nodes.node_parameters import (ConfigurationError, NodeParameters,
                                                    warn_unknown_overrides)
from friction_control.nodes.qos import QOS
from friction_control.nodes.timing import pin_process

DIAGNOSTICS_PERIOD_S = 1.0
"""How often the plant and the controller publish their health on ``/diagnostics`` (steady
time, s): diagnostic_updater's default period, so ``rqt_robot_monitor`` and the diagnostic
aggregator show them like any driver's."""


class ConfiguredNode(Node):
    """A node that configures itself from the parameter table, or is destroyed cleanly.

    The parameters of the ``shared`` section and the node's own (its default name) are
    declared first, as :attr:`params`, validated by :meth:`_check` and applied by
    :meth:`_apply`; subclasses then implement :meth:`_configure` (build core objects, create
    topics) and raise :class:`ConfigurationError` for parameters that cannot work
    (:func:`~friction_control.nodes.node_parameters.build_or_raise`).

    :param context: rclpy context (None: the default one).
    :param cli_args: node arguments, e.g. ``['--ros-args', '--params-file', 'x.yaml']``.
    :param parameter_overrides: parameter values overriding the defaults.
    :param node_name: node name (default the class's); a scenario file's section for the
        node is its default name.
    :raises ConfigurationError: for parameters of a wrong type, out of range or inconsistent.
    """

    default_name = ''

    def __init__(self, *, context: Context | None = None, cli_args: list[str] | None = None,
                 parameter_overrides: list[Parameter] | None = None,
                 node_name: str | None = None) -> None:
        super().__init__(node_name or self.default_name, context=context, cli_args=cli_args,
                         parameter_overrides=parameter_overrides)
        try:
            self.params = NodeParameters(self, ('shared', self.default_name),
                                         check=self._check, apply=self._apply)
            warn_unknown_overrides(self)
            self.cpus = apply_cpu_affinity(self, self.params.values['cpu_affinity'])
            self._configure()
        except ConfigurationError:
            self.destroy_node()
            raise

    def _configure(self) -> None:
        raise NotImplementedError

    def _check(self, candidate: dict[str, Any]) -> str | None:
        """A reason to reject these candidate values (after a change), or None."""
        return None

    def _apply(self, changed: set[str]) -> None:
        """React to the parameters ``changed`` (already stored in :attr:`params`)."""

    def health(self, since: Mapping[str, Any] | None = None
               ) -> tuple[bytes, str, dict[str, Any]]:
        """(level, message, figures) of this node; counts that grew since ``since`` (the
        last report's figures; None: since the start) are news. For :meth:`report_health`."""
        raise NotImplementedError

    def report_health(self, title: str) -> None:
        """Publish :meth:`health` on ``/diagnostics`` as ``<node name>: <title>`` every
        :data:`DIAGNOSTICS_PERIOD_S` of steady time, each report relative to the last."""
        publisher = self.create_publisher(DiagnosticArray, DIAGNOSTICS_TOPIC, QOS)
        last: dict[str, Any] = {}

        def report() -> None:
            nonlocal last
            level, message, last = self.health(last)
            publisher.publish(diagnostics_msg(self.get_clock().now().nanoseconds,
                                              f'{self.get_name()}: {title}', level, message,
                                              last))

        self.create_timer(DIAGNOSTICS_PERIOD_S, report,
                          clock=Clock(clock_type=ClockType.STEADY_TIME))


def apply_cpu_affinity(node: Node, cpus: Sequence[int]) -> list[int]:
    """Pin the node's process to ``cpus`` (parameter ``cpu_affinity``; empty: no change) and
    log it; the CPUs pinned to, sorted.

    :raises ConfigurationError: if the process may not run on them.
    """
    try:
        pinned = pin_process(cpus)
    except ValueError as exc:
        raise ConfigurationError(str(exc)) from None
    if pinned:
        node.get_logger().info(f'process pinned to CPU {pinned}')
    return pinned


def grown_counts(counts: Mapping[str, int], since: Mapping[str, Any] | None) -> list[str]:
    """``'3 dropped commands since the last report'`` for each count above its value in
    ``since`` (the last report's figures; None: since the start, ``'... so far'``)."""
    when = 'so far' if since is None else 'since the last report'
    base = since or {}
    return [f'{n - base.get(k, 0)} {k.replace("_", " ")} {when}' for k, n in counts.items()
            if n > base.get(k, 0)]
