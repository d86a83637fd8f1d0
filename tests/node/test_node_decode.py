"""How the node decodes: reduced to a letterbox input (``input.reduced_decode``), and ahead."""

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


def test_the_node_decodes_each_image_once_starting_as_it_arrives(monkeypatch):
    import insmapper_ros.online.frame as frame_module
    decoded = []
    real = frame_module.image_msg_to_rgb
    monkeypatch.setattr(frame_module, 'image_msg_to_rgb',
                        lambda msg, max_pixels, min_size=None:
                        decoded.append(msg) or real(msg, max_pixels, min_size))
    frames = 3
    with Harness(FakePredictor()) as h:
        assembler = h.node._assembler
        if assembler._pool is None:
            pytest.skip('one CPU: the node decodes inline, nothing ahead')
        started = []
        prefetch = assembler.prefetch
        monkeypatch.setattr(assembler, 'prefetch',
                            lambda camera, msg: started.append((camera, prefetch(camera, msg)))
                            or started[-1][1])
        h.setup_calibration()
        h.wait_for(lambda: all(f'{c}_optical' in h.node._tf.frames for c in CAMS), 'tf')
        for k in range(frames):
            h.wait_output(h.publish_frame(k))
            h.wait_for(lambda k=k: len(h.markers) == k + 1, 'markers')  # worker done with k
    # every image of every set was queued, decoded ahead (each camera's slot was free: the
    # previous set had taken it) and not decoded again by its set
    assert sorted(started) == sorted([(c, True) for c in CAMS] * frames)
    assert len(decoded) == frames * len(CAMS)
