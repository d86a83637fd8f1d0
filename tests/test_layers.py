"""The layer order drawn in docs/architecture.md holds, and the page and README match the tree.

Imports are read with ``ast`` (module-level and function-local alike), so the check needs no
import of the code. A unit is a top-level module or package of ``insmapper_ros`` (``rig.py``,
``model/``) or ``msg_conversions``.
"""

import ast
import re
import subprocess
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parent.parent
PACKAGE = ROOT / 'insmapper_ros'
ARCHITECTURE = ROOT / 'docs' / 'architecture.md'
ROW = re.compile(r'^\|\s*(\d+|-)\s*\|\s*`([\w.]+/?)`\s*\|', re.MULTILINE)
ROS_LAYER = 5


def _layers() -> dict[str, int | None]:
    """Unit name (``rig``, ``model``) -> layer from the page's table; None for data folders."""
    return {name.removesuffix('/').removesuffix('.py'): None if layer == '-' else int(layer)
            for layer, name in ROW.findall(ARCHITECTURE.read_text())}


def _units_in_tree() -> set[str]:
    units = {'msg_conversions'}
    for entry in PACKAGE.iterdir():
        if entry.name.startswith(('_', '.')):
            continue
        if entry.is_dir() or entry.suffix == '.py':
            units.add(entry.stem)
    return units


def _unit_of(module: str) -> str | None:
    parts = module.split('.')
    if parts[0] == 'msg_conversions':
        return 'msg_conversions'
    if parts[0] == 'insmapper_ros' and len(parts) > 1:
        return parts[1]
    return None


def _imports(path: Path) -> list[tuple[str, int]]:
    """Absolute module names a file imports, with line numbers (relative imports resolved)."""
    module = '.'.join(path.relative_to(ROOT).with_suffix('').parts)
    package = module.split('.') if path.name == '__init__.py' else module.split('.')[:-1]
    if path.name == '__init__.py':
        package = package[:-1]
    out = []
    for node in ast.walk(ast.parse(path.read_text(), str(path))):
        if isinstance(node, ast.Import):
            out += [(alias.name, node.lineno) for alias in node.names]
        elif isinstance(node, ast.ImportFrom):
            base = package[:len(package) - node.level + 1] if node.level else []
            name = '.'.join([*base, node.module] if node.module else base)
            out.append((name, node.lineno))
            # ``from insmapper_ros import topics`` imports the unit ``topics``.
            if name == 'insmapper_ros':
                out += [(f'insmapper_ros.{alias.name}', node.lineno) for alias in node.names]
    return out


def _source_files() -> list[Path]:
    return sorted(p for top in (PACKAGE, ROOT / 'msg_conversions') for p in top.rglob('*.py')
                  if '__pycache__' not in p.parts)


def _edges() -> list[tuple[str, str, str]]:
    """(importing unit, imported unit, 'path:line') for every import between two units."""
    edges = []
    for path in _source_files():
        source = (_unit_of('.'.join(path.relative_to(ROOT).with_suffix('').parts))
                  if path.parent != PACKAGE or path.name != '__init__.py' else None)
        for name, line in _imports(path):
            target = _unit_of(name)
            if source and target and target != source:
                edges.append((source, target, f'{path.relative_to(ROOT)}:{line}'))
    return edges


def test_every_unit_of_the_tree_is_on_the_page_and_nothing_else():
    assert set(_layers()) == _units_in_tree()


def test_no_unit_imports_a_unit_drawn_above_it():
    layers = _layers()
    upward = [f'{where}: {src} (layer {layers[src]}) imports {dst} (layer {layers[dst]})'
              for src, dst, where in _edges()
              if layers.get(dst) is None or layers[dst] > layers[src]]
    assert not upward, '\n'.join(upward)


def test_units_form_no_import_cycle():
    graph: dict[str, set[str]] = {}
    for src, dst, _ in _edges():
        graph.setdefault(src, set()).add(dst)

    def reaches(start: str, goal: str, seen: set[str]) -> bool:
        for nxt in graph.get(start, ()):
            if nxt == goal or (nxt not in seen and reaches(nxt, goal, seen | {nxt})):
                return True
        return False

    cycles = sorted(u for u in graph if reaches(u, u, {u}))
    assert not cycles, f'units on an import cycle: {cycles}'


def test_only_the_shell_imports_rclpy():
    layers = _layers()
    offenders = []
    for path in _source_files():
        unit = _unit_of('.'.join(path.relative_to(ROOT).with_suffix('').parts))
        if unit is not None and layers.get(unit) == ROS_LAYER:
            continue
        offenders += [f'{path.relative_to(ROOT)}:{line}' for name, line in _imports(path)
                      if name.split('.')[0] in ('rclpy', 'rosidl_runtime_py', 'launch_ros')]
    assert not offenders, offenders


def test_relative_and_package_imports_are_resolved():
    imports = dict(_imports(PACKAGE / 'bags' / 'frames.py'))
    assert 'insmapper_ros.topics' in imports
    assert _unit_of('insmapper_ros.bags.reader') == 'bags'


def _tracked_top_level_folders() -> set[str]:
    try:
        files = subprocess.run(['git', 'ls-files'], cwd=ROOT, capture_output=True, text=True,
                               check=True).stdout.split()
    except (OSError, subprocess.CalledProcessError):
        pytest.skip('not a git checkout')
    return {f.split('/')[0] for f in files if '/' in f and not f.startswith('.')}


def _readme_layout_table() -> str:
    text = (ROOT / 'README.md').read_text()
    section = text.split('## Layout', 1)[1].split('\n## ', 1)[0]
    return '\n'.join(line for line in section.splitlines() if line.startswith('|'))


def test_readme_layout_table_lists_every_package_and_folder():
    table = _readme_layout_table()
    packages = [f'insmapper_ros/{p.name}/' for p in sorted(PACKAGE.iterdir())
                if p.is_dir() and not p.name.startswith(('_', '.'))]
    folders = [f'{name}/' for name in sorted(_tracked_top_level_folders())]
    missing = [name for name in packages + folders if f'`{name}' not in table]
    assert not missing, f'README layout table lacks {missing}'
