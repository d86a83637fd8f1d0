import json

import numpy as np
import pytest

from insmapper_ros.errors import InputError
from insmapper_ros.evaluation import EvalFrame, evaluate, evaluate_topo
from insmapper_ros.evaluation.report import format_table, write_json


def _frames():
    line = np.stack([np.linspace(-10, 10, 20), np.zeros(20)], axis=1)
    return [EvalFrame(gt=[(0, line), (3, line)],
                      pred=[(0, 0.9, line + [0, 0.7]), (3, 0.8, line)])]


def test_table_lists_every_class_and_the_means():
    frames = _frames()
    table = format_table(evaluate(frames), evaluate_topo(frames))
    lines = table.splitlines()
    assert lines[0].split() == ['class', 'gt', 'pred', 'AP@0.5', 'AP@1', 'AP@1.5', 'AP', 'TOPO']
    divider = next(x for x in lines if x.startswith('divider')).split()
    assert divider[3:7] == ['0.00', '100.00', '100.00', '66.67']
    mean = lines[-1].split()
    assert mean[0] == 'mean' and mean[-2] == f'{100 * (2 / 3 + 1) / 4:.2f}'
    assert len({len(x) for x in lines}) == 1  # aligned


def test_json_round_trip(tmp_path):
    frames = _frames()
    result, topo = evaluate(frames), evaluate_topo(frames)
    path = write_json(tmp_path / 'sub' / 'eval.json', result, topo, meta={'checkpoint': 'x.pt'})
    data = json.loads(path.read_text())
    assert data['chamfer']['mAP'] == pytest.approx(result.mean_ap)
    assert data['chamfer']['classes']['divider']['ap_by_threshold']['1'] == pytest.approx(1.0)
    assert data['topo']['classes']['centerline']['f1'] == pytest.approx(1.0)
    assert data['meta'] == {'checkpoint': 'x.pt'}


def test_mismatched_classes_are_rejected():
    frames = _frames()
    with pytest.raises(InputError, match='TOPO classes'):
        format_table(evaluate(frames), evaluate_topo(frames, class_names=('a', 'b', 'c', 'd')))
