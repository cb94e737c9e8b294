"""The package's layers, read from its source: which module may import which.

Layers, bottom up (a module may import its own layer and those below, never above):
``core`` (numerics, numpy/scipy only) < ``contract`` and ``command`` (ROS-free ground floor)
< ``recording`` (MCAP, no rclpy) < ``nodes`` (rclpy) < ``graph`` (processes) < ``tools``
(user commands). Imports inside functions count, and no two modules import each other in a
circle.
"""
import ast
import json
import os
import subprocess
import sys
from pathlib import Path

import pytest

PACKAGE = Path(__file__).resolve().parents[1] / 'adl_slew'
LAYERS = {'core': 0, 'contract': 1, 'command': 1, 'recording': 2, 'nodes': 3, 'graph': 4,
          'tools': 5}
#: Imports a layer must never make (at any depth), besides the layers above it.
FORBIDDEN = {'core': ('rclpy', 'mcap', 'mcap_ros2', 'matplotlib'),
             'contract': ('rclpy', 'mcap', 'mcap_ros2'),
             'recording': ('rclpy',)}


def _module_name(path: Path) -> str:
    parts = path.relative_to(PACKAGE.parent).with_suffix('').parts
    return '.'.join(parts[:-1] if parts[-1] == '__init__' else parts)


def _imports(path: Path) -> set:
    """Every module a file imports, anywhere in it (relative imports resolved)."""
    name = _module_name(path)
    package = name if path.name == '__init__.py' else name.rpartition('.')[0]
    found = set()
    for node in ast.walk(ast.parse(path.read_text())):
        if isinstance(node, ast.Import):
            found.update(alias.name for alias in node.names)
        elif isinstance(node, ast.ImportFrom):
            base = node.module or ''
            if node.level:
                parent = package.split('.')
                parent = parent[:len(parent) - node.level + 1]
                base = '.'.join(parent + ([base] if base else []))
            found.add(base)
            # `from adl_slew import contract` imports the module adl_slew.contract.
            found.update(f'{base}.{alias.name}' for alias in node.names)
    return found


def _graph() -> dict:
    modules = {_module_name(p): p for p in PACKAGE.rglob('*.py')}
    return {name: {m for m in _imports(path) if m in modules and m != name}
            for name, path in modules.items()}, modules


def _layer(module: str):
    parts = module.split('.')
    return parts[1] if len(parts) > 1 else None


def test_no_module_imports_a_layer_above_its_own():
    graph, modules = _graph()
    wrong = []
    for name, targets in graph.items():
        mine = _layer(name)
        if mine not in LAYERS:
            continue
        for target in targets:
            theirs = _layer(target)
            if theirs in LAYERS and LAYERS[theirs] > LAYERS[mine]:
                wrong.append(f'{name} -> {target}')
    assert not wrong, wrong


def test_the_lower_layers_import_no_ros_and_no_plotting():
    wrong = []
    for path in PACKAGE.rglob('*.py'):
        layer = _layer(_module_name(path))
        for banned in FORBIDDEN.get(layer, ()):
            wrong += [f'{_module_name(path)} imports {m}' for m in _imports(path)
                      if m == banned or m.startswith(banned + '.')]
    assert not wrong, wrong


def test_no_import_cycle():
    graph, _ = _graph()
    state: dict = {}
    cycles = []

    def visit(node, stack):
        state[node] = 'open'
        stack.append(node)
        for target in sorted(graph.get(node, ())):
            if state.get(target) == 'open':
                cycles.append(stack[stack.index(target):] + [target])
            elif target not in state:
                visit(target, stack)
        stack.pop()
        state[node] = 'done'

    for node in sorted(graph):
        if node not in state:
            visit(node, [])
    assert not cycles, cycles


def test_the_reader_sees_the_imports_it_must():
    """The checks above would pass on an empty graph: make sure they read real imports."""
    graph, modules = _graph()
    assert len(modules) > 30
    assert 'adl_slew.core.params' in graph['adl_slew.core.plant']
    assert 'adl_slew.contract' in graph['adl_slew.nodes.plant_sim']
    assert 'adl_slew.core.maneuver' in graph['adl_slew.core.simulate']


#: Modules every process of the package imports (each node, each ``adl-slew`` command, each
#: sweep worker): scipy costs 0.5-1 s to import, more than a maneuver, so they must not.
STARTUP_MODULES = ('adl_slew.contract', 'adl_slew.tools.cli', 'adl_slew.core.simulate',
                   'adl_slew.tools.sweep', 'adl_slew.tools.backends')
NODE_MODULES = ('adl_slew.nodes.plant_sim', 'adl_slew.nodes.sensor_publisher',
                'adl_slew.nodes.etfe_estimator', 'adl_slew.nodes.adl_controller',
                'adl_slew.nodes.recorder')


def _imported_scipy(modules) -> list:
    """scipy modules in sys.modules of a fresh interpreter after importing ``modules``."""
    env = dict(os.environ)
    env['PYTHONPATH'] = os.pathsep.join([str(PACKAGE.parent)]
                                        + [p for p in [env.get('PYTHONPATH')] if p])
    code = ('import importlib, json, sys\n'
            f'for name in {list(modules)!r}:\n'
            '    importlib.import_module(name)\n'
            'print(json.dumps(sorted(m for m in sys.modules if m.split(".")[0] == "scipy")))\n')
    done = subprocess.run([sys.executable, '-c', code], env=env, capture_output=True,
                          text=True, timeout=120, check=True)
    return json.loads(done.stdout.splitlines()[-1])


def test_start_up_imports_no_scipy():
    assert _imported_scipy(STARTUP_MODULES) == []


def test_nodes_import_no_scipy():
    pytest.importorskip('rclpy')
    assert _imported_scipy(NODE_MODULES) == []
