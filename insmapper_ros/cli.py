"""The ``insmapper`` command: one entry point, one subcommand per tool.

Each subcommand lives in its own module with a ``main(argv) -> int``; this file only dispatches,
so ``insmapper <tool> --help`` imports just that tool (no torch for a bag conversion, no rclpy
for an evaluation).
"""

from __future__ import annotations

import importlib
import sys

# name -> (module with main(argv), one-line help)
COMMANDS: dict[str, tuple[str, str]] = {
    'demo': ('insmapper_ros.node.demo', 'the main job: sample bag through the node, report'),
    'node': ('insmapper_ros.node.main', 'run the ROS 2 node (same as insmapper_node)'),
    'replay': ('insmapper_ros.node.replay', 'publish a bag over ROS 2, paced or in lockstep'),
    'record': ('insmapper_ros.node.record', "record the node's outputs to an MCAP bag"),
    'bag-recover': ('insmapper_ros.bags.recover',
                    'repair a bag left by a killed writer (summary, metadata.yaml)'),
    'eval': ('insmapper_ros.evaluation.cli', 'Chamfer AP / mAP / TOPO of predictions vs GT'),
    'train': ('insmapper_ros.training.cli', 'train a model on bags'),
    'export-onnx': ('insmapper_ros.model.onnx_export', 'export a checkpoint as ONNX'),
    'convert-nuscenes': ('insmapper_ros.convert.convert_nuscenes',
                         'nuScenes dataroot -> MCAP bag'),
    'convert-av2': ('insmapper_ros.convert.convert_av2', 'Argoverse 2 log -> MCAP bag'),
    'make-sample': ('insmapper_ros.convert.make_sample', 'regenerate the sample bag in bags/'),
    'make-worlds': ('insmapper_ros.convert.make_worlds', 'render procedural worlds to bags'),
}


def usage() -> str:
    """The top-level help text."""
    width = max(len(name) for name in COMMANDS)
    lines = ['usage: insmapper <command> [options]   (insmapper <command> --help for more)', '',
             'commands:']
    lines += [f'  {name:<{width}}  {text}' for name, (_, text) in COMMANDS.items()]
    return '\n'.join(lines)


def main(argv: list[str] | None = None) -> int:
    """Dispatch ``insmapper <command> ...`` to the command's module."""
    args = sys.argv[1:] if argv is None else list(argv)
    if not args or args[0] in ('-h', '--help', 'help'):
        print(usage())
        return 0
    name, rest = args[0], args[1:]
    if name not in COMMANDS:
        print(f'insmapper: unknown command {name!r}\n\n{usage()}', file=sys.stderr)
        return 2
    module_name = COMMANDS[name][0]
    try:
        module = importlib.import_module(module_name)
    except ModuleNotFoundError as err:
        if err.name and module_name.startswith(err.name):
            print(f'insmapper: command {name!r} is not available in this build ({err.name} is '
                  'missing)', file=sys.stderr)
            return 2
        raise
    return int(module.main(rest) or 0)


if __name__ == '__main__':
    sys.exit(main())
