"""The dependency rule of the package's layers, read from the source (every import, also the
ones inside functions): a layer imports only layers below it, and nothing below ``nodes``
imports rclpy. The layers and their order are the ones ``friction_control/__init__.py`` lists.
"""
from __future__ import annotations

import ast
from pathlib import Path

import pytest

from conftest import REPO

pytestmark = pytest.mark.core

PACKAGE = 'friction_control'
LAYERS = ('interface', 'physics', 'control', 'sim', 'recording', 'nodes', 'supervisor', 'testing',
          'commands')
"""Lowest first. ``interface`` is the one module ``friction_control/interface.py``."""
FIRST_ROS_LAYER = LAYERS.index('nodes')
ROS_CLIENT_MODULES = ('rclpy',)
TOP = len(LAYERS)  # friction_control/__main__.py: the entry point may import any layer


def layer_of(module: str) -> int | None:
    """The layer index of a dotted module name of the package; None for the package itself."""
    parts = module.split('.')
    if parts[0] != PACKAGE:
        raise ValueError(module)
    if len(parts) == 1:
        return None
    if parts[1] == '__main__':
        return TOP
    if parts[1] not in LAYERS:
        raise LookupError(f'{module} is in no layer; layers are {LAYERS}')
    return LAYERS.index(parts[1])


def module_name(path: Path, root: Path) -> str:
    rel = path.relative_to(root).with_suffix('')
    parts = list(rel.parts)
    if parts[-1] == '__init__':
        parts.pop()
    return '.'.join(parts)


def imports_of(path: Path, module: str) -> list[tuple[int, str]]:
    """Every module ``path`` imports, absolute, with its line (relative imports resolved)."""
    tree = ast.parse(path.read_text(), str(path))
    package = module.split('.') if path.name == '__init__.py' else module.split('.')[:-1]
    found: list[tuple[int, str]] = []
    for node in ast.walk(tree):
        if isinstance(node, ast.Import):
            found += [(node.lineno, alias.name) for alias in node.names]
        elif isinstance(node, ast.ImportFrom):
            if node.level:
                base = package[:len(package) - node.level + 1]
                target = '.'.join(base + ([node.module] if node.module else []))
            else:
                target = node.module or ''
            found.append((node.lineno, target))
            # ``from friction_control import sim`` imports the subpackage sim
            if target == PACKAGE:
                found += [(node.lineno, f'{PACKAGE}.{alias.name}') for alias in node.names]
    return found


def violations(root: Path) -> list[str]:
    """Every import in the package under ``root`` that breaks the layer rule."""
    problems = []
    for path in sorted((root / PACKAGE).rglob('*.py')):
        module = module_name(path, root)
        try:
            own = layer_of(module)
        except LookupError as exc:
            problems.append(str(exc))
            continue
        if own is None:
            own = -1  # the package's __init__ imports nothing of its own
        for line, target in imports_of(path, module):
            where = f'{path.relative_to(root)}:{line}'
            top = target.split('.')[0]
            if top in ROS_CLIENT_MODULES and own < FIRST_ROS_LAYER:
                problems.append(f'{where}: {LAYERS[own]} imports {target} (only nodes and '
                                'above may use rclpy)')
            if top != PACKAGE or target == PACKAGE:
                continue
            try:
                other = layer_of(target)
            except LookupError as exc:
                problems.append(f'{where}: {exc}')
                continue
            if other is not None and other > own:
                owner = LAYERS[own] if own >= 0 else 'the package __init__'
                problems.append(f'{where}: {owner} imports {target} of the higher layer '
                                f'{LAYERS[other]}')
    return problems


def module_imports(root: Path) -> dict[str, set[str]]:
    """Each module of the package under ``root`` and the package's modules it imports when it
    runs (inside functions too; not under ``if TYPE_CHECKING:``, which never runs): ``from
    a.b import c`` counts as importing ``a.b.c`` where that is a module, else ``a.b``."""
    files = {module_name(p, root): p for p in (root / PACKAGE).rglob('*.py')}
    graph: dict[str, set[str]] = {}
    for module, path in files.items():
        tree = ast.parse(path.read_text(), str(path))
        hidden = {id(n) for node in ast.walk(tree) if isinstance(node, ast.If)
                  and 'TYPE_CHECKING' in ast.unparse(node.test)
                  for stmt in node.body for n in ast.walk(stmt)}
        package = module.split('.') if path.name == '__init__.py' else module.split('.')[:-1]
        graph[module] = set()
        for node in ast.walk(tree):
            if id(node) in hidden:
                continue
            if isinstance(node, ast.Import):
                targets = [a.name for a in node.names]
            elif isinstance(node, ast.ImportFrom):
                base = ('.'.join(package[:len(package) - node.level + 1]
                                 + ([node.module] if node.module else []))
                        if node.level else node.module or '')
                targets = [f'{base}.{a.name}' if f'{base}.{a.name}' in files else base
                           for a in node.names]
            else:
                continue
            graph[module] |= {t for t in targets if t in files and t != module}
    return graph


def import_cycles(root: Path) -> list[list[str]]:
    """The package's modules that import one another, round a circle (each circle once)."""
    graph = module_imports(root)
    cycles: list[list[str]] = []
    for start in sorted(graph):
        seen, path = {start}, [start]

        def walk(module: str) -> bool:
            for nxt in sorted(graph[module]):
                if nxt == start:
                    return True
                if nxt not in seen and nxt > start:  # each circle from its smallest module
                    seen.add(nxt)
                    path.append(nxt)
                    if walk(nxt):
                        return True
                    path.pop()
            return False
        if walk(start):
            cycles.append(list(path))
    return cycles


def test_no_two_modules_import_each_other_even_inside_functions():
    """One direction between any two modules: a circle (such as the compiled engine and
    ``simulate`` once were) means neither can be read, tested or moved without the other."""
    cycles = import_cycles(REPO)
    assert not cycles, '\n'.join(' -> '.join(c + c[:1]) for c in cycles)


def test_the_cycle_check_catches_a_lazy_import_and_skips_type_checking(tmp_path: Path):
    pkg = tmp_path / PACKAGE / 'sim'
    pkg.mkdir(parents=True)
    (pkg.parent / '__init__.py').write_text('')
    (pkg / '__init__.py').write_text('')
    (pkg / 'a.py').write_text('from friction_control.sim import b\n')
    (pkg / 'b.py').write_text('def f():\n    from friction_control.sim.a import x\n')
    (pkg / 'c.py').write_text('from typing import TYPE_CHECKING\nif TYPE_CHECKING:\n'
                              '    from friction_control.sim.a import y\n')
    (pkg / 'd.py').write_text('from friction_control.sim import c\n')
    assert import_cycles(tmp_path) == [['friction_control.sim.a', 'friction_control.sim.b']]
    (pkg / 'c.py').write_text('from friction_control.sim.d import z\n')
    assert ['friction_control.sim.c', 'friction_control.sim.d'] in import_cycles(tmp_path)


def test_every_layer_exists_and_is_documented():
    doc = (REPO / PACKAGE / '__init__.py').read_text()
    for layer in LAYERS:
        path = REPO / PACKAGE / (layer + '.py' if layer == 'interface' else layer)
        assert path.exists(), path
        assert f'``{layer}``' in doc, f'{layer} missing from the package docstring'
        if path.is_dir():
            init = path / '__init__.py'
            assert ast.get_docstring(ast.parse(init.read_text())), f'{init} says nothing'


def test_no_layer_imports_a_higher_one_and_the_core_needs_no_rclpy():
    problems = violations(REPO)
    assert not problems, '\n'.join(problems)


@pytest.mark.parametrize('source,expected', [
    ('from friction_control.nodes.messages import encoder_msg\n', 'of the higher layer nodes'),
    ('def f():\n    from friction_control.commands import cli\n', 'higher layer commands'),
    ('def f():\n    import rclpy\n', 'only nodes and above may use rclpy'),
    ('from ..recording import writer\n', 'higher layer recording'),
    ('from friction_control import testing\n', 'higher layer testing'),
])
def test_the_rule_catches_an_upward_import(tmp_path: Path, source: str, expected: str):
    """The checker itself: an upward or ROS import planted in the physics layer is reported."""
    pkg = tmp_path / PACKAGE
    (pkg / 'physics').mkdir(parents=True)
    (pkg / '__init__.py').write_text('')
    (pkg / 'physics' / '__init__.py').write_text('')
    (pkg / 'physics' / 'plant.py').write_text(source)
    problems = violations(tmp_path)
    assert len(problems) == 1 and expected in problems[0], problems


def test_a_module_outside_every_layer_is_reported(tmp_path: Path):
    pkg = tmp_path / PACKAGE
    pkg.mkdir()
    (pkg / '__init__.py').write_text('')
    (pkg / 'helpers.py').write_text('import os\n')
    assert any('in no layer' in p for p in violations(tmp_path))


def test_the_benchmark_scripts_use_no_command_as_a_library() -> None:
    """``benchmarks/`` runs the package's layers (the supervisor, the core), never a command
    module: a command is a command line, the layers below it are the library."""
    problems = []
    for path in sorted((REPO / 'benchmarks').glob('*.py')):
        for line, target in imports_of(path, f'benchmarks.{path.stem}'):
            if target.startswith(f'{PACKAGE}.commands'):
                problems.append(f'{path.relative_to(REPO)}:{line}: imports {target}')
    assert not problems, '\n'.join(problems)


def test_run_children_import_this_package_from_any_directory(tmp_path: Path):
    """``run`` puts the folder that holds the package on its nodes' PYTHONPATH; after the move
    into layer folders a path computed from the module's own place must still name it."""
    import subprocess
    import sys

    from friction_control.supervisor.processes import child_environment
    env = child_environment(domain_id=0, log_dir=tmp_path)
    proc = subprocess.run([sys.executable, '-c', 'import friction_control; '
                           'print(friction_control.__file__)'], cwd=tmp_path, env=env,
                          capture_output=True, text=True, timeout=60)
    assert proc.returncode == 0, proc.stderr
    assert Path(proc.stdout.strip()).resolve() == REPO / PACKAGE / '__init__.py'
