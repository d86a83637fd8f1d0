"""The eight-frame learning test (benchmarks/eight_frame.py) with a lower bar than its goal.

The small_lite recipe must learn eight different scenes from their images within 150 steps: the
old ResNet-18-from-scratch recipe reaches mAP 0.03 here, small_lite 0.21 (seed 0, the one run
here) and 0.35 (seed 1), docs/training.md.
"""

import importlib.util
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[2]


@pytest.mark.slow
def test_small_lite_learns_eight_scenes_from_their_images(one_thread, tmp_path):
    spec = importlib.util.spec_from_file_location('eight_frame',
                                                  ROOT / 'benchmarks' / 'eight_frame.py')
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    scores = module.run(str(ROOT / 'insmapper_ros' / 'config' / 'train_small_lite.yaml'),
                        worlds=tmp_path / 'worlds')
    assert scores['map'] >= 0.15, scores
