"""The ROS-free core imports without rclpy.

The core is everything in insmapper_ros but insmapper_ros.node, and msg_conversions (which
builds messages for rclpy or rosbags, whichever is asked for).
"""

import subprocess
import sys
import textwrap
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent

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
    for info in walk:
        if info.name == 'insmapper_ros.node' or info.name.startswith('insmapper_ros.node.'):
            continue
        importlib.import_module(info.name)
        names.append(info.name)
    leaked = sorted(m for m in sys.modules if m.split('.')[0] in BLOCKED)
    print(len(names), 'modules;', 'leaked:', leaked)
    raise SystemExit(1 if leaked or not names else 0)
''')


def test_core_imports_without_rclpy():
    result = subprocess.run([sys.executable, '-c', SCRIPT], cwd=ROOT, capture_output=True,
                            text=True, timeout=300)
    assert result.returncode == 0, result.stdout + result.stderr
    assert 'leaked: []' in result.stdout
