"""The node decodes JPEGs reduced to its model's letterbox input (``input.reduced_decode``)."""

from types import SimpleNamespace

import numpy as np
import pytest

pytest.importorskip('insmapper_msgs.msg', reason='insmapper_msgs not built: run setup.sh')
pytest.importorskip('tf2_msgs.msg', reason='tf2_msgs not built: run setup.sh')

from node_harness import CAMS, FakePredictor, H, Harness, K, W  # noqa: E402

pytestmark = [pytest.mark.ros, pytest.mark.timeout(120)]


class LetterboxPredictor(FakePredictor):
    """A fake predictor with a letterbox model's config, recording what it is given."""

    def __init__(self, resize: str = 'letterbox') -> None:
        super().__init__()
        # a quarter of the harness's 32x24 images: 1/2 covers twice the input, 1/4 does not
        self.config = SimpleNamespace(
            input=SimpleNamespace(width=W // 4, height=H // 4, resize=resize),
            bev_frame='base_link', num_classes=4)
        self.sizes: list[list[tuple[int, int]]] = []
        self.intrinsics: list[list[np.ndarray]] = []

    def predict(self, images, intrinsics, base_from_optical, score_threshold, max_elements):
        self.sizes.append([im.shape[1::-1] for im in images])
        self.intrinsics.append([np.asarray(k) for k in intrinsics])
        return super().predict(images, intrinsics, base_from_optical, score_threshold,
                               max_elements)


def _first_set(predictor: LetterboxPredictor, params: dict) -> tuple[list, list]:
    with Harness(predictor, params=params) as h:
        h.setup_calibration()
        h.wait_output(h.publish_frame(0))
        h.wait_for(lambda: len(h.markers) == 1, 'markers')  # the worker is done with the set
    return predictor.sizes[0], predictor.intrinsics[0]


def test_the_node_decodes_at_half_size_for_a_letterbox_model_and_scales_k():
    sizes, intrinsics = _first_set(LetterboxPredictor(), {})
    assert sizes == [(W // 2, H // 2)] * len(CAMS)
    expected = K.astype(float).copy()
    expected[:2] /= 2
    for k in intrinsics:
        np.testing.assert_allclose(k, expected)


@pytest.mark.parametrize(('params', 'resize'), [({'input.reduced_decode': False}, 'letterbox'),
                                                ({}, 'fixed_scale')])
def test_the_node_decodes_at_full_size_when_off_or_for_a_fixed_scale_model(params, resize):
    sizes, intrinsics = _first_set(LetterboxPredictor(resize), params)
    assert sizes == [(W, H)] * len(CAMS)
    for k in intrinsics:
        np.testing.assert_allclose(k, K)
