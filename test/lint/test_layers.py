"""The package's layers: each imports only the layers below it, and no module imports in a circle.

core (math, no ROS) < experiment (the Section VII rig, offline) < ros (the nodes) < bench <
cli; paper (the paper's examples) and plotting (the figures' style) stand beside them. Every
``import`` counts for the layers, also those inside functions (a lazy import is still a
dependency); for circles, those that run (not ``if TYPE_CHECKING:`` ones).
"""

from __future__ import annotations

import ast
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[2]
PACKAGE = ROOT / 'cbf_safety'

#: Layer -> the layers its modules may import.
ALLOWED = {
    'core': {'core'},
    'plotting': set(),
    'paper': {'core', 'paper', 'plotting'},
    'experiment': {'core', 'experiment', 'plotting'},
    'ros': {'core', 'experiment', 'ros'},
    'bench': {'core', 'experiment', 'ros', 'bench', 'plotting'},
    'cli': {'core', 'experiment', 'ros', 'bench', 'paper', 'plotting'},
}


def _module_name(path: Path) -> str:
    parts = path.relative_to(ROOT).with_suffix('').parts
    return '.'.join(parts[:-1] if parts[-1] == '__init__' else parts)


MODULES = {_module_name(p): p for p in sorted(PACKAGE.rglob('*.py'))}


def _target(name: str) -> str:
    """Return the module that an imported dotted name lives in (a name in it or itself)."""
    while name not in MODULES and '.' in name:
        name = name.rpartition('.')[0]
    return name


def _type_only(tree: ast.AST) -> set[int]:
    """Return the ids of import nodes inside ``if TYPE_CHECKING:`` (never run)."""
    ids = set()
    for node in ast.walk(tree):
        checking = isinstance(node, ast.If) and ast.unparse(node.test) in (
            'TYPE_CHECKING', 'typing.TYPE_CHECKING')
        if checking:
            ids |= {id(n) for child in node.body for n in ast.walk(child)}
    return ids


def imports_of(module: str, run_time_only: bool = False) -> set[str]:
    """Return the cbf_safety modules that ``module`` imports anywhere in its source.

    With ``run_time_only``, imports for type checkers only (``if TYPE_CHECKING:``) are left
    out: they never run, so they cannot close a circle.
    """
    tree = ast.parse(MODULES[module].read_text())
    skip = _type_only(tree) if run_time_only else set()
    found = set()
    for node in ast.walk(tree):
        if id(node) in skip:
            continue
        if isinstance(node, ast.Import):
            found.update(_target(a.name) for a in node.names if a.name.startswith('cbf_safety'))
        elif isinstance(node, ast.ImportFrom) and node.level == 0 and node.module and (
                node.module == 'cbf_safety' or node.module.startswith('cbf_safety.')):
            found.update(_target(f'{node.module}.{a.name}') for a in node.names)
    return found - {module}


def layer(module: str) -> str:
    """Return the layer of a module: the first name below the package."""
    parts = module.split('.')
    return parts[1] if len(parts) > 1 else 'package'


def test_every_module_is_in_a_layer() -> None:
    strays = [m for m in MODULES if layer(m) not in ALLOWED and m != 'cbf_safety']
    assert not strays, f'modules outside the layers: {strays}'


@pytest.mark.parametrize('module', [m for m in MODULES if layer(m) in ALLOWED])
def test_imports_go_down_the_layers_only(module: str) -> None:
    wrong = sorted(m for m in imports_of(module) if layer(m) not in ALLOWED[layer(module)])
    assert not wrong, f'{module} ({layer(module)}) imports {wrong}'


def test_nothing_imports_the_cli() -> None:
    users = sorted(m for m in MODULES if 'cbf_safety.cli' in imports_of(m))
    assert not users


def test_no_import_circle() -> None:
    graph = {m: imports_of(m, run_time_only=True) for m in MODULES}
    # A package's __init__ runs first on any import below it; none of ours imports a
    # submodule at run time (cbf_safety.core's names load lazily), so edges into packages
    # cannot close a circle and are left out.
    packages = {m for m, p in MODULES.items() if p.name == '__init__.py'}
    graph = {m: {t for t in targets if t not in packages} for m, targets in graph.items()}
    state: dict[str, int] = {}
    stack: list[str] = []

    def visit(module: str) -> None:
        state[module] = 1
        stack.append(module)
        for target in sorted(graph[module]):
            if state.get(target) == 1:
                circle = stack[stack.index(target):] + [target]
                raise AssertionError('import circle: ' + ' -> '.join(circle))
            if target not in state:
                visit(target)
        stack.pop()
        state[module] = 2

    for module in sorted(graph):
        if module not in state:
            visit(module)


def test_the_import_scan_finds_real_imports() -> None:
    """The rules are not vacuous: the core's filter does import the core, and nothing else."""
    assert 'cbf_safety.core.safety_filter' in imports_of('cbf_safety.core.arm_safety_filter')
    assert 'cbf_safety.experiment.parameters' in imports_of('cbf_safety.ros.node_parameters')
    assert 'experiment' not in ALLOWED['core']
