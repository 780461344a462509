"""The nodes' executables, light to import: each node's module is imported only inside.

A node's imports (rclpy, the core, numpy) take about a second, and a Ctrl-C in that second
(``ros2 launch`` stopped at once, a ``run`` interrupted while its nodes start) used to end
the process with a ``KeyboardInterrupt`` traceback from the middle of some import. Here it
ends as a Ctrl-C of a spinning node does: quietly, exit 0. The console scripts (``ros2 run
friction_control plant``), the launchers of a pip install and the supervisor's processes
all start the nodes through this module; ``python -m friction_control.nodes.plant_node``
still runs the node itself.
"""
from __future__ import annotations

import importlib
import sys

NODE_MODULES = {name: f'friction_control.nodes.{name}_node'
                for name in ('plant', 'controller', 'reference', 'recorder')}
"""The node executables and the module whose ``main`` each runs."""


def run_node(name: str, args: list[str] | None = None) -> int:
    """Import node ``name``'s module and run its ``main`` on ``args`` (default the command
    line); 0 without a traceback when interrupted while importing."""
    try:
        module = importlib.import_module(NODE_MODULES[name])
    except KeyboardInterrupt:
        return 0
    return int(module.main(args) or 0)


def plant() -> int:
    return run_node('plant')


def controller() -> int:
    return run_node('controller')


def reference() -> int:
    return run_node('reference')


def recorder() -> int:
    return run_node('recorder')


def main(argv: list[str] | None = None) -> int:
    """``python -m friction_control.nodes.entry NODE [node arguments]``: the node, its name
    taken off the command line the node sees."""
    argv = sys.argv[1:] if argv is None else argv
    if not argv or argv[0] not in NODE_MODULES:
        print(f'usage: python -m friction_control.nodes.entry {{{",".join(NODE_MODULES)}}} '
              f'[--ros-args ...]', file=sys.stderr)
        return 2
    sys.argv = sys.argv[:1] + argv[1:]
    return run_node(argv[0])


if __name__ == '__main__':
    sys.exit(main())
