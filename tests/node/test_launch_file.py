"""The launch file is not importable here (no launch / launch_ros on PyPI): check its text."""

import ast
from pathlib import Path

from insmapper_ros.node.params import SPECS

LAUNCH = Path(__file__).resolve().parents[2] / 'launch_scripts' / 'insmapper.launch.py'


def test_launch_file_defines_the_node_with_shipped_parameters():
    tree = ast.parse(LAUNCH.read_text())
    functions = {n.name for n in tree.body if isinstance(n, ast.FunctionDef)}
    assert 'generate_launch_description' in functions
    strings = {n.value for n in ast.walk(tree) if isinstance(n, ast.Constant)
               and isinstance(n.value, str)}
    assert {'insmapper_ros', 'insmapper_node', 'insmapper_node.yaml', 'use_sim_time'} <= strings
    overridden = {s for s in strings if s in SPECS}
    assert overridden == {'model.checkpoint'}
