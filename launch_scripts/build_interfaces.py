"""Build ROS 2 interface packages into a virtual environment that has Jazzy from PyPI.

Used by ``setup.sh``; see docs/spec/ros.md section 1. Steps:

1. Rewrite the wheels' CMake export files under ``<venv>/share/*/cmake/``: they name the wheel
   build machine's Python and numpy include directories (under ``/opt/python/cp3XX-cp3XX/``);
   point them at this interpreter's own.
2. Configure, build and install ``insmapper_msgs`` into the venv prefix when its sources changed.
3. Do the same for ``tf2_msgs`` (``TFMessage`` only, ``launch_scripts/interfaces/tf2_msgs``) when
   ``tf2_msgs.msg`` is not importable.

Run: ``python launch_scripts/build_interfaces.py [--force]`` with the venv's interpreter.
"""

from __future__ import annotations

import argparse
import hashlib
import os
import re
import shutil
import subprocess
import sys
import sysconfig
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
PREFIX = Path(sys.prefix)
BUILD_DIR = ROOT / 'build' / 'interfaces'
PACKAGES = {
    'insmapper_msgs': ROOT / 'insmapper_msgs',
    'tf2_msgs': ROOT / 'launch_scripts' / 'interfaces' / 'tf2_msgs',
}
WHEEL_PYTHON_INCLUDE = re.compile(r'/opt/python/cp3\d+-cp3\d+/include/python3\.\d+')
WHEEL_NUMPY_INCLUDE = re.compile(
    r'/opt/python/cp3\d+-cp3\d+/lib/python3\.\d+/site-packages/numpy/(?:_)?core/include')


class BuildError(RuntimeError):
    """A build step failed; the message names the step and the log file."""


def fix_cmake_exports(prefix: Path) -> int:
    """Point the wheels' exported include paths at this interpreter; return files changed."""
    import numpy

    python_include = sysconfig.get_paths()['include']
    numpy_include = numpy.get_include()
    changed = 0
    for path in prefix.glob('share/*/cmake/*.cmake'):
        text = path.read_text()
        new = WHEEL_NUMPY_INCLUDE.sub(numpy_include, text)
        new = WHEEL_PYTHON_INCLUDE.sub(python_include, new)
        if new != text:
            path.write_text(new)
            changed += 1
    return changed


def source_digest(source: Path) -> str:
    """SHA-256 over the package's files, so unchanged sources are not rebuilt."""
    digest = hashlib.sha256()
    for path in sorted(p for p in source.rglob('*') if p.is_file()):
        digest.update(str(path.relative_to(source)).encode())
        digest.update(path.read_bytes())
    return digest.hexdigest()


def importable(package: str) -> bool:
    """Whether ``<package>.msg`` imports in a fresh interpreter (no stale module cache)."""
    result = subprocess.run([sys.executable, '-c', f'import {package}.msg'],
                            capture_output=True, check=False)
    return result.returncode == 0


def run_logged(cmd: list[str], log: Path, env: dict[str, str], step: str) -> None:
    """Run one build command, appending its output to ``log``; raise naming the step."""
    with log.open('a') as out:
        out.write(f'$ {" ".join(cmd)}\n')
        out.flush()
        result = subprocess.run(cmd, stdout=out, stderr=subprocess.STDOUT, env=env, check=False)
    if result.returncode != 0:
        tail = ''.join(log.read_text().splitlines(keepends=True)[-25:])
        raise BuildError(f'{step} failed (exit {result.returncode}); full log: {log}\n{tail}')


def build_package(name: str, source: Path) -> None:
    """Configure, build and install one ament_cmake interface package into the venv."""
    cmake = shutil.which('cmake', path=str(PREFIX / 'bin')) or shutil.which('cmake')
    if cmake is None:
        raise BuildError('cmake not found: install it with `pip install cmake` in the venv')
    if shutil.which('cc') is None and shutil.which('gcc') is None:
        raise BuildError('no C compiler (cc/gcc) found: install one, '
                         'e.g. `apt-get install gcc g++`')
    build = BUILD_DIR / name
    build.mkdir(parents=True, exist_ok=True)
    log = build / 'build.log'
    log.write_text('')
    env = dict(os.environ, AMENT_PREFIX_PATH=str(PREFIX), CMAKE_PREFIX_PATH=str(PREFIX))
    run_logged([cmake, '-S', str(source), '-B', str(build), f'-DCMAKE_INSTALL_PREFIX={PREFIX}',
                f'-DCMAKE_PREFIX_PATH={PREFIX}', f'-DPython3_EXECUTABLE={sys.executable}',
                '-DBUILD_TESTING=OFF', '-DCMAKE_BUILD_TYPE=Release'], log, env,
               f'configuring {name}')
    run_logged([cmake, '--build', str(build), '-j', str(os.cpu_count() or 2)], log, env,
               f'building {name}')
    run_logged([cmake, '--install', str(build)], log, env, f'installing {name}')


def main(argv: list[str] | None = None) -> int:
    """Build what is missing or stale; print one line per package."""
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument('--force', action='store_true', help='rebuild even when up to date')
    args = parser.parse_args(argv)
    changed = fix_cmake_exports(PREFIX)
    if changed:
        print(f'  rewrote include paths in {changed} CMake export files')
    for name, source in PACKAGES.items():
        stamp = PREFIX / 'share' / name / '.insmapper-source-digest'
        digest = source_digest(source)
        if name == 'tf2_msgs' and not args.force and (
                not stamp.exists() and importable(name)):
            print('  tf2_msgs: already importable (system or wheel), not built')
            continue
        if not args.force and stamp.exists() and stamp.read_text() == digest and importable(name):
            print(f'  {name}: up to date')
            continue
        print(f'  {name}: building (about 15 s) ...', flush=True)
        try:
            build_package(name, source)
        except BuildError as err:
            print(f'error: {err}', file=sys.stderr)
            return 1
        if not importable(name):
            print(f'error: {name} built but `import {name}.msg` fails', file=sys.stderr)
            return 1
        stamp.write_text(digest)
        print(f'  {name}: installed into {PREFIX}')
    return 0


if __name__ == '__main__':
    sys.exit(main())
