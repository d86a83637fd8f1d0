"""Conversion and evaluation faults: one line, exit 1, nothing half-written (issue 14 item 6)."""

import contextlib
import io
import subprocess
import sys
from pathlib import Path

import pytest
from tiny_nuscenes import write_tiny_dataset

from insmapper_ros.bags import bag_topics
from insmapper_ros.convert.convert_nuscenes import main as convert_main

ROOT = Path(__file__).resolve().parents[2]


def _run(main, argv):
    out, err = io.StringIO(), io.StringIO()
    with contextlib.redirect_stdout(out), contextlib.redirect_stderr(err):
        code = main(argv)
    return code, out.getvalue(), err.getvalue()


@pytest.fixture(scope='module')
def dataroot(tmp_path_factory):
    data = tmp_path_factory.mktemp('nusc_faults') / 'data'
    write_tiny_dataset(data, num_scenes=1, num_poses=2)
    return data


def test_convert_to_an_existing_file_says_so_and_keeps_it(dataroot, tmp_path):
    target = tmp_path / 'bags'
    target.write_text('not a folder\n')
    code, _, err = _run(convert_main, ['--dataroot', str(dataroot), '--out', str(target),
                                       '--quiet'])
    assert code == 1 and len(err.strip().splitlines()) == 1, err
    assert f"'{target}' is a file, not a folder" in err
    assert target.read_text() == 'not a folder\n'


def test_strict_conversion_leaves_no_bag_under_its_name(dataroot, tmp_path):
    good = _run(convert_main, ['--dataroot', str(dataroot), '--out', str(tmp_path / 'b'),
                               '--quiet'])
    assert good[0] == 0, good[2]
    before = bag_topics(tmp_path / 'b' / 'scene-0001')
    broken = tmp_path / 'broken'
    subprocess.run(['cp', '-r', str(dataroot), str(broken)], check=True)
    victim = sorted((broken / 'samples' / 'CAM_BACK').glob('*.jpg'))[-1]
    victim.write_bytes(victim.read_bytes()[:300])  # truncated: the last image of the scene
    for out, extra in ((tmp_path / 'fresh', []), (tmp_path / 'b', ['--overwrite'])):
        code, _, err = _run(convert_main, ['--dataroot', str(broken), '--out', str(out),
                                           '--quiet', '--strict', *extra])
        assert code == 1 and 'corrupt image' in err and victim.name in err, err
        assert len(err.strip().splitlines()) == 1, err
        assert not list(out.glob('.scene-0001.*'))  # no temporary bag left over
    assert not (tmp_path / 'fresh' / 'scene-0001').exists()
    assert bag_topics(tmp_path / 'b' / 'scene-0001') == before  # the good bag survived


def test_eval_with_a_mis_sized_checkpoint_fails_with_one_line(tmp_path):
    import dataclasses

    import torch
    from safetensors import safe_open
    from safetensors.torch import load_file, save_file

    sys.path.insert(0, str(ROOT / 'tests' / 'training'))
    from training_helpers import make_bags, tiny_model_config

    from insmapper_ros.model.checkpoint import save_checkpoint
    from insmapper_ros.model.insmapper import build_model

    bag = make_bags(tmp_path / 'worlds', '0:1', poses=1)[0]
    good = tmp_path / 'good.safetensors'
    torch.manual_seed(0)
    save_checkpoint(build_model(tiny_model_config()), good)
    with safe_open(str(good), framework='pt') as handle:
        metadata = handle.metadata()
    tensors = load_file(str(good))
    name = sorted(k for k, v in tensors.items() if v.ndim == 2)[0]
    tensors[name] = torch.zeros(tensors[name].shape[0] + 1, tensors[name].shape[1])
    resized = tmp_path / 'resized.safetensors'
    save_file(tensors, str(resized), metadata=metadata)
    truncated = tmp_path / 'truncated.safetensors'
    truncated.write_bytes(good.read_bytes()[:good.stat().st_size // 2])
    config = tiny_model_config()
    two_cameras = tmp_path / 'two_cameras.safetensors'
    save_checkpoint(build_model(config.replace(
        input=dataclasses.replace(config.input, num_cameras=2))), two_cameras)
    for checkpoint, says in ((resized, name), (truncated, 'truncated'),
                             (two_cameras, 'the model expects 2')):
        result = subprocess.run(
            [sys.executable, '-m', 'insmapper_ros.cli', 'eval', '--gt', str(bag),
             '--checkpoint', str(checkpoint), '--device', 'cpu', '--threads', '1'],
            capture_output=True, text=True, timeout=300)
        assert result.returncode == 1, result.stdout + result.stderr
        lines = result.stderr.strip().splitlines()
        assert len(lines) == 1 and says in lines[0], lines
        assert str(checkpoint) in lines[0] or str(bag) in lines[0], lines
