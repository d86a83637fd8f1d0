import numpy as np
import pytest
import shapely

from insmapper_ros.errors import InputError
from insmapper_ros.evaluation import (
    EvalFrame,
    average_precision,
    chamfer_distance,
    evaluate,
    frame_from_elements,
    resample_polylines,
)
from insmapper_ros.map_element import MapElement

DIV, PED, BOUND = 0, 1, 2


def _line(y=0.0, x0=-10.0, x1=10.0, n=20):
    return np.stack([np.linspace(x0, x1, n), np.full(n, y)], axis=1)


def _ap(frames, cls=DIV):
    return evaluate(frames).ap[cls]


def test_perfect_predictions_give_ap_one():
    ring = np.array([[0.0, 0.0], [4.0, 0.0], [4.0, 3.0], [0.0, 3.0], [0.0, 0.0]])
    frame = EvalFrame(gt=[(DIV, _line()), (PED, ring)],
                      pred=[(DIV, 0.9, _line()), (PED, 0.8, ring)])
    result = evaluate([frame])
    np.testing.assert_allclose(result.ap[[DIV, PED]], 1.0)
    np.testing.assert_allclose(result.ap[[BOUND, 3]], 0.0)  # no GT: AP 0, as MapTR
    assert result.mean_ap == pytest.approx(0.5)
    assert result.num_gt.tolist() == [1, 1, 0, 0]
    assert result.num_pred.tolist() == [1, 1, 0, 0]


def test_offset_of_0_7_m_is_tp_at_1_and_1_5_but_fp_at_0_5():
    frame = EvalFrame(gt=[(DIV, _line())], pred=[(DIV, 0.9, _line(y=0.7))])
    np.testing.assert_allclose(_ap([frame]), [0.0, 1.0, 1.0])
    assert evaluate([frame]).ap_per_class[DIV] == pytest.approx(2 / 3)


def test_duplicate_is_a_false_positive():
    gt = [(DIV, _line(y=0.0)), (DIV, _line(y=8.0))]
    frame = EvalFrame(gt=gt, pred=[(DIV, 0.9, _line(y=0.0)), (DIV, 0.8, _line(y=0.05)),
                                   (DIV, 0.7, _line(y=8.0))])
    # ranks TP, FP, TP: recall 0.5, 0.5, 1; precision 1, 0.5, 2/3 -> AP 0.5 + 0.5 * 2/3
    np.testing.assert_allclose(_ap([frame]), 5 / 6)
    without = EvalFrame(gt=gt, pred=[frame.pred[0], frame.pred[2]])
    np.testing.assert_allclose(_ap([without]), 1.0)


def test_no_predictions_give_ap_zero():
    result = evaluate([EvalFrame(gt=[(DIV, _line())], pred=[])])
    np.testing.assert_array_equal(result.ap, 0.0)
    assert result.mean_ap == 0.0


def test_frame_without_gt_of_a_class_turns_its_predictions_into_fps():
    with_gt = EvalFrame(gt=[(DIV, _line())], pred=[(DIV, 0.9, _line())])
    no_gt = EvalFrame(gt=[(BOUND, _line())], pred=[(DIV, 0.95, _line())])
    # ranks FP (0.95, frame 2), TP (0.9): recall 0, 1; precision 0, 0.5 -> AP 0.5
    np.testing.assert_allclose(_ap([with_gt, no_gt]), 0.5)
    np.testing.assert_allclose(_ap([with_gt]), 1.0)


def test_each_prediction_looks_only_at_its_best_gt():
    gt = [(DIV, _line(y=0.0)), (DIV, _line(y=1.2))]
    # The second prediction's best GT (0.4 m) is taken; the other GT (0.8 m) is not tried.
    frame = EvalFrame(gt=gt, pred=[(DIV, 0.9, _line(y=0.1)), (DIV, 0.8, _line(y=0.4))])
    np.testing.assert_allclose(_ap([frame])[1], 0.5)


def test_buffer_prefilter_rejects_pairs_whose_flat_capped_buffers_do_not_touch():
    gt = _line(x0=0.0, x1=1.0)
    apart = _line(x0=1.3, x1=2.3)  # collinear, 0.3 m beyond the end: CD 0.8 m
    cd = chamfer_distance(resample_polylines([apart])[None, 0], resample_polylines([gt]))
    assert cd[0] == pytest.approx(0.8, abs=1e-3)
    np.testing.assert_allclose(_ap([EvalFrame(gt=[(DIV, gt)], pred=[(DIV, 0.9, apart)])]), 0.0)
    overlapping = _line(x0=0.9, x1=1.9)  # CD 0.405 m, buffers overlap
    np.testing.assert_allclose(
        _ap([EvalFrame(gt=[(DIV, gt)], pred=[(DIV, 0.9, overlapping)])]), 1.0)


def test_resampling_to_100_points_makes_vertex_layout_irrelevant():
    gt = np.array([[-10.0, 0.0], [10.0, 0.0]])  # 2 vertices
    xs = np.array([-10.0, -9.5, -9.0, 0.0, 9.0, 9.9, 10.0])  # 7 uneven vertices, same line
    pred = np.stack([xs, np.zeros_like(xs)], axis=1)
    single = np.array([[0.0, 0.0]])  # fewer than 2 points: dropped, not an FP
    frame = EvalFrame(gt=[(DIV, gt)], pred=[(DIV, 0.9, pred), (DIV, 0.95, single)])
    result = evaluate([frame])
    np.testing.assert_allclose(result.ap[DIV], 1.0)
    assert result.num_pred[DIV] == 1
    # On the raw vertices the same pair would be far apart (mean nearest-vertex distance).
    raw = 0.5 * (np.abs(np.abs(xs) - 10).mean() + 0.0)
    assert raw > 0.5


def test_frame_from_elements_and_errors():
    frame = frame_from_elements(
        [MapElement(DIV, _line())], [MapElement(DIV, _line(y=0.7), score=0.3)])
    assert frame.pred[0][1] == pytest.approx(0.3)
    np.testing.assert_allclose(_ap([frame]), [0.0, 1.0, 1.0])
    with pytest.raises(InputError, match='class id 7'):
        evaluate([EvalFrame(gt=[(7, _line())], pred=[])])
    with pytest.raises(InputError, match='thresholds'):
        evaluate([frame], thresholds=(0.0, 1.0))


def test_average_precision_voc_area():
    # precision envelope over recall steps 0.5 and 1.0: 0.5 * 1 + 0.5 * 2/3
    ap = average_precision(np.array([0.5, 0.5, 1.0]), np.array([1.0, 0.5, 2 / 3]))
    assert ap == pytest.approx(5 / 6)
    assert average_precision(np.array([]), np.array([])) == 0.0


def _naive_ap(frames, thresholds, num_classes=4):
    """Unpruned, unbatched reference: shapely buffers and a full CD per pair."""
    ap = np.zeros((num_classes, len(thresholds)))
    for t, tau in enumerate(thresholds):
        for k in range(num_classes):
            scores, tps, num_gt = [], [], 0
            for frame in frames:
                gts = [resample_polylines([p])[0] for c, p in frame.gt if c == k]
                preds = [(s, resample_polylines([p])[0]) for c, s, p in frame.pred if c == k]
                num_gt += len(gts)
                claimed = set()
                for s, p in sorted(preds, key=lambda sp: -sp[0]):
                    best, best_cd = -1, np.inf
                    for j, g in enumerate(gts):
                        pb = shapely.buffer(shapely.linestrings(p), 2.0, cap_style='flat',
                                            join_style='mitre')
                        gb = shapely.buffer(shapely.linestrings(g), 2.0, cap_style='flat',
                                            join_style='mitre')
                        if not pb.intersects(gb):
                            continue
                        d = np.linalg.norm(p[:, None] - g[None], axis=-1)
                        cd = 0.5 * (d.min(1).mean() + d.min(0).mean())
                        if cd < best_cd:
                            best, best_cd = j, cd
                    tp = best_cd <= tau and best not in claimed
                    if tp:
                        claimed.add(best)
                    scores.append(s)
                    tps.append(tp)
            if num_gt == 0:
                continue
            order = np.argsort(-np.array(scores), kind='stable')
            tp = np.array(tps, dtype=bool)[order]
            tp_cum, fp_cum = np.cumsum(tp), np.cumsum(~tp)
            ap[k, t] = average_precision(tp_cum / num_gt, tp_cum / np.maximum(tp_cum + fp_cum, 1))
    return ap


def test_matches_an_unpruned_reference_on_random_frames():
    rng = np.random.default_rng(3)
    frames = []
    for _ in range(12):
        gt = [(int(rng.integers(0, 3)), np.cumsum(rng.normal(0, 1, (int(rng.integers(2, 9)), 2)),
                                                   axis=0) * 2) for _ in range(4)]
        pred = []
        for _ in range(5):
            cls, src = gt[int(rng.integers(0, 4))]
            pts = resample_polylines([src], 20)[0] + rng.normal(0, rng.uniform(0.05, 1.5), 2)
            pred.append((cls, float(rng.random()), pts))
        frames.append(EvalFrame(gt=gt, pred=pred))
    thresholds = (0.5, 1.0, 1.5)
    np.testing.assert_allclose(evaluate(frames, thresholds=thresholds).ap,
                               _naive_ap(frames, thresholds), atol=1e-12)


def test_equals_the_maptr_reimplementation_of_the_benchmark():
    import importlib.util
    from pathlib import Path

    script = Path(__file__).resolve().parents[2] / 'benchmarks' / 'eval_speed.py'
    spec = importlib.util.spec_from_file_location('eval_speed', script)
    bench = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(bench)
    frames = bench.make_frames(15, seed=7)
    np.testing.assert_allclose(evaluate(frames, thresholds=bench.THRESHOLDS).ap,
                               bench.maptr_evaluate(frames), atol=1e-6)


def test_empty_frame_list_and_bad_gt_shape():
    result = evaluate([])
    assert result.ap.shape == (4, 3) and result.mean_ap == 0.0
    with pytest.raises(InputError, match=r'GT points in frame 0 .*\(1, 2\)'):
        evaluate([EvalFrame(gt=[(0, np.zeros((1, 2)))], pred=[])])
    with pytest.raises(InputError, match=r'prediction points in frame 0 .*\(5, 3\)'):
        evaluate([EvalFrame(gt=[], pred=[(0, 0.5, np.zeros((5, 3)))])])


def test_frame_chunking_changes_nothing(monkeypatch):
    from insmapper_ros.evaluation import chamfer_ap

    rng = np.random.default_rng(5)
    frames = []
    for _ in range(9):
        gt = [(int(rng.integers(0, 4)), _line(y=float(rng.uniform(-10, 10)))) for _ in range(3)]
        pred = [(c, float(rng.random()), p + rng.normal(0, 0.4, 2)) for c, p in gt]
        frames.append(EvalFrame(gt=gt, pred=pred))
    whole = evaluate(frames)
    monkeypatch.setattr(chamfer_ap, '_FRAME_CHUNK', 2)
    np.testing.assert_array_equal(evaluate(frames).ap, whole.ap)
    bad = frames[:3] + [EvalFrame(gt=[(0, np.zeros((1, 2)))], pred=[])]
    with pytest.raises(InputError, match='frame 3'):
        evaluate(bad)
