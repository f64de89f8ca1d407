"""The layering rule (docs/design.md §1): the core never imports ROS, the package has no import
circle. Read from the import graph (tools/check_imports.py) and proven in fresh interpreters."""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path


ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT / 'tools'))

import check_imports  # noqa: E402

EDGES = check_imports.graph()
CORE = sorted(check_imports.core_modules(EDGES))


def test_the_core_is_most_of_the_package_and_the_ros_side_is_one_folder():
    ros_side = [m for m in EDGES if m.startswith('quad_rl.ros')]
    assert 'quad_rl.sim.physics' in CORE and 'quad_rl.learning.training' in CORE
    assert 'quad_rl.ros.lockstep_env' in ros_side and 'quad_rl.ros.nodes.simulator' in ros_side
    assert not set(CORE) & set(ros_side)


def test_importing_a_core_module_loads_no_ros():
    # One interpreter imports the core modules one after another and looks after each: while
    # none has loaded ROS, whatever ROS module appears next came with this import (the
    # module, or one it imports), so the first to load it is named; one process per module
    # cost 24 s of the suite.
    code = ('import importlib, json, sys\n'
            f'for module in {CORE!r}:\n'
            '    importlib.import_module(module)\n'
            "    ros = sorted(m for m in sys.modules if m.split('.')[0] in "
            f'{check_imports.ROS_ROOTS!r} or m.startswith("quad_rl.ros"))\n'
            '    if ros:\n'
            '        print(json.dumps([module, ros]))\n'
            '        sys.exit(1)\n')
    proc = subprocess.run([sys.executable, '-c', code], cwd=ROOT, capture_output=True,
                          text=True, timeout=300)
    assert proc.returncode == 0, f'{proc.stdout.strip()} {proc.stderr[-2000:]}'
    assert len(CORE) > 40


def test_no_core_module_imports_ros_even_inside_a_function():
    assert check_imports.ros_imports(EDGES) == {}


def test_the_package_has_no_import_circle():
    assert check_imports.cycles(EDGES) == []


def test_the_checks_see_a_circle_and_a_core_module_importing_ros():
    # The checks themselves can fail: a graph with a circle and a core module reaching ROS.
    edges = {'quad_rl.a': {'quad_rl.b'}, 'quad_rl.b': {'quad_rl.c'},
             'quad_rl.c': {'quad_rl.a', 'numpy'}, 'quad_rl.d': {'rclpy.node'},
             'quad_rl.e': {'quad_rl.ros.protocol'}, 'quad_rl.ros': set(),
             'quad_rl.ros.protocol': {'rclpy', 'quad_rl.a'}}
    assert check_imports.cycles(edges) == [['quad_rl.a', 'quad_rl.b', 'quad_rl.c']]
    assert check_imports.ros_imports(edges) == {'quad_rl.d': ['rclpy.node'],
                                                'quad_rl.e': ['quad_rl.ros.protocol']}


def test_the_script_passes_on_the_package():
    proc = subprocess.run([sys.executable, str(ROOT / 'tools' / 'check_imports.py')],
                          capture_output=True, text=True, timeout=60)
    assert proc.returncode == 0, proc.stdout
    assert 'no circle' in proc.stdout
