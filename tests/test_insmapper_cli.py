import importlib
import subprocess
import sys

import pytest

from insmapper_ros.cli import COMMANDS, main


@pytest.mark.parametrize('name', sorted(COMMANDS))
def test_every_command_has_a_main(name):
    module = importlib.import_module(COMMANDS[name][0])
    assert callable(module.main)


@pytest.mark.parametrize('name', ['eval', 'train', 'convert-nuscenes', 'convert-av2',
                                  'make-sample', 'make-worlds', 'replay', 'record', 'demo'])
def test_command_help_exits_zero(name):
    result = subprocess.run([sys.executable, '-m', 'insmapper_ros.cli', name, '--help'],
                            capture_output=True, text=True, timeout=120)
    assert result.returncode == 0, result.stderr
    assert 'usage' in result.stdout.lower()


def test_top_level_help_and_unknown_command(capsys):
    assert main(['--help']) == 0
    out = capsys.readouterr().out
    assert all(name in out for name in COMMANDS)
    assert main(['no-such-command']) == 2
    assert "unknown command 'no-such-command'" in capsys.readouterr().err
