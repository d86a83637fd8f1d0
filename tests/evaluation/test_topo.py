import numpy as np
import pytest

from insmapper_ros.errors import ConfigError
from insmapper_ros.evaluation import EvalFrame
from insmapper_ros.evaluation.topo import TopoParams, evaluate_topo, topo_score


def _seg(a, b, n=2):
    return np.linspace(np.asarray(a, float), np.asarray(b, float), n)


# Three arms meeting at the origin, and a separate closed ring.
ARMS = [_seg((0, 0), (20, 0)), _seg((0, 0), (-20, 0), 7), _seg((0, 0), (0, 12))]
RING = np.array([[5.0, 5.0], [12.0, 5.0], [12.0, 9.0], [5.0, 9.0], [5.0, 5.0]])


def test_identical_graphs_score_one():
    score = topo_score(ARMS + [RING], ARMS + [RING])
    assert score == pytest.approx((1.0, 1.0, 1.0))
    # Vertex layout and direction of travel do not matter.
    reordered = [a[::-1] for a in ARMS] + [RING[::-1]]
    assert topo_score(ARMS + [RING], reordered).f1 == pytest.approx(1.0, abs=0.02)


def test_shift_within_tolerance_keeps_score_and_beyond_drops_to_zero():
    near = [a + [0.0, 0.6] for a in ARMS]
    far = [a + [0.0, 2.0] for a in ARMS]
    assert topo_score(ARMS, near).f1 > 0.9
    assert topo_score(ARMS, far).f1 < 0.35  # only the vertical arm still overlaps
    assert topo_score([ARMS[0]], [far[0]]) == (0.0, 0.0, 0.0)


def test_broken_graph_loses_recall_not_precision():
    gt = [_seg((-30, 0), (30, 0))]
    broken = [_seg((-30, 0), (-2, 0)), _seg((2, 0), (30, 0))]  # 4 m gap, not joined
    score = topo_score(gt, broken)
    assert score.precision > 0.95
    assert score.recall < 0.85
    assert score.f1 < topo_score(gt, gt).f1


def test_missing_branch_lowers_recall_and_extra_branch_lowers_precision():
    missing = topo_score(ARMS, ARMS[:2])
    assert missing.precision == pytest.approx(1.0)
    assert missing.recall < 0.9
    extra = topo_score(ARMS[:2], ARMS)
    assert extra.recall == pytest.approx(1.0)
    assert extra.precision < 0.95


def test_no_prediction_and_no_gt():
    assert topo_score(ARMS, []) == (0.0, 0.0, 0.0)
    assert topo_score([], ARMS) == (0.0, 0.0, 0.0)


def test_evaluate_topo_per_class_with_score_filter():
    frames = [
        EvalFrame(gt=[(3, a) for a in ARMS], pred=[(3, 0.9, a) for a in ARMS]),
        EvalFrame(gt=[(0, ARMS[0])], pred=[(0, 0.2, ARMS[0])]),  # below min_score 0.3
    ]
    result = evaluate_topo(frames)
    assert result.per_class[3].f1 == pytest.approx(1.0)
    assert result.per_class[0].f1 == 0.0
    assert result.num_seeds[0] == 4 and result.num_seeds[1] == 0  # 20 m arm: int(20 / 5)
    assert result.topo == pytest.approx(0.5)  # mean over the two classes with GT
    assert result.as_dict()['classes']['centerline']['f1'] == pytest.approx(1.0)
    lenient = evaluate_topo(frames, params=TopoParams(min_score=0.1))
    assert lenient.topo == pytest.approx(1.0)


def test_params_are_validated():
    with pytest.raises(ConfigError, match='spacing_m = 0'):
        TopoParams(spacing_m=0)
    with pytest.raises(ConfigError, match='match_angle_deg'):
        TopoParams(match_angle_deg=120)
