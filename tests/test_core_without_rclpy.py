"""The ROS-free core imports without rclpy.

The core is everything in insmapper_ros but the rclpy shell, and msg_conversions (which builds
messages for rclpy or rosbags, whichever is asked for). The shell is the four modules of
insmapper_ros.node in :data:`RCLPY_SHELL`; every other module of the node package (its
parameter, diagnostics, calibration and loader tables) must import without ROS too.
"""

import subprocess
import sys
import textwrap
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
RCLPY_SHELL = ('node', 'main', 'replay', 'record')

# A meta-path hook makes every ROS 2 runtime module unimportable, as in a Python without ROS.
SCRIPT = textwrap.dedent('''
    import importlib, pkgutil, sys

    BLOCKED = ('rclpy', 'rosidl_runtime_py', 'rpyutils')

    class NoRos:
        def find_spec(self, name, path=None, target=None):
            if name.split('.')[0] in BLOCKED:
                raise ImportError(f'{name} blocked: this test runs without ROS')
            return None

    sys.meta_path.insert(0, NoRos())
    try:
        import rclpy  # noqa: F401
        raise SystemExit('rclpy still importable: the block does not work')
    except ImportError:
        pass
    import insmapper_ros
    import msg_conversions
    names = []
    walk = [*pkgutil.walk_packages(insmapper_ros.__path__, 'insmapper_ros.'),
            *pkgutil.walk_packages(msg_conversions.__path__, 'msg_conversions.')]
    shell = {f'insmapper_ros.node.{m}' for m in sys.argv[1:]}  # RCLPY_SHELL
    for info in walk:
        if info.name in shell:
            continue
        importlib.import_module(info.name)
        names.append(info.name)
    leaked = sorted(m for m in sys.modules if m.split('.')[0] in BLOCKED)
    print(len(names), 'modules;', 'leaked:', leaked)
    raise SystemExit(1 if leaked or not names else 0)
''')


def test_core_imports_without_rclpy():
    result = subprocess.run([sys.executable, '-c', SCRIPT, *RCLPY_SHELL], cwd=ROOT,
                            capture_output=True, text=True, timeout=300)
    assert result.returncode == 0, result.stdout + result.stderr
    assert 'leaked: []' in result.stdout
