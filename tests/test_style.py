"""The linter test packages carry (as ros2 packages do): ruff, configured in pyproject.toml."""

import shutil
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parent.parent


def test_ruff_is_clean():
    if shutil.which('ruff') is None and subprocess.run(
            [sys.executable, '-m', 'ruff', '--version'], capture_output=True).returncode != 0:
        pytest.fail('ruff is not installed: it is in the test extra, run launch_scripts/setup.sh')
    result = subprocess.run([sys.executable, '-m', 'ruff', 'check', '--no-cache', str(ROOT)],
                            capture_output=True, text=True, cwd=ROOT)
    assert result.returncode == 0, result.stdout[-5000:]


def test_no_two_test_modules_share_a_basename():
    # the test folders are not packages: pytest imports test modules by basename, and a second
    # module of the same name stops the whole run at collection
    seen: dict[str, Path] = {}
    clashes = []
    for path in sorted((ROOT / 'tests').rglob('test_*.py')):
        if path.name in seen:
            clashes.append(f'{seen[path.name].relative_to(ROOT)} and {path.relative_to(ROOT)}')
        seen.setdefault(path.name, path)
    assert not clashes, clashes
