"""FrameCache(reduced_decode=True) (`insmapper eval --checkpoint`) decodes as the node does."""

import dataclasses
from pathlib import Path

import numpy as np
import pytest

import msg_conversions.image as image_module
from insmapper_ros.bags.frame_cache import FrameCache
from insmapper_ros.model.config import preset

SAMPLE_BAG = Path(__file__).resolve().parents[2] / 'bags' / 'sample_nuscenes'


@pytest.fixture
def decoded_sizes(monkeypatch):
    """The (width, height) of every image the frame cache decodes."""
    sizes = []
    real = image_module.image_msg_to_rgb

    def recording(msg, max_pixels=image_module.DEFAULT_MAX_PIXELS, min_size=None):
        rgb = real(msg, max_pixels, min_size)
        sizes.append(rgb.shape[1::-1])
        return rgb

    monkeypatch.setattr(image_module, 'image_msg_to_rgb', recording)
    return sizes


def test_small_lite_decodes_the_sample_bag_at_full_size(decoded_sizes):
    """800x450 at 1/2 would not cover twice small_lite's 320x176 input: full decode."""
    frames = FrameCache([SAMPLE_BAG], preset('small_lite'), reduced_decode=True)
    assert frames.decode_min_size == (640, 352)
    assert set(decoded_sizes) == {(800, 450)}


def test_reduced_decode_halves_the_sample_bag_for_a_small_input_and_keeps_the_geometry(
        decoded_sizes, tmp_path):
    """800x450 JPEGs at 1/2 for a 160x88 input; the network's K and image size are unchanged.

    Measured: mean |difference| of the letterboxed images under 2 grey levels; the bound is 4.
    """
    small = preset('small_lite')
    config = dataclasses.replace(small, input=dataclasses.replace(small.input, width=160,
                                                                  height=88))
    full = FrameCache([SAMPLE_BAG], config)
    assert set(decoded_sizes) == {(800, 450)}
    decoded_sizes.clear()
    reduced = FrameCache([SAMPLE_BAG], config, tmp_path, reduced_decode=True)
    assert reduced.decode_min_size == (320, 176)
    assert set(decoded_sizes) == {(400, 225)}
    assert len(reduced) == len(full) == 40
    for i in (0, 17, 39):
        a, b = full.frame(i), reduced.frame(i)
        np.testing.assert_allclose(b.intrinsics, a.intrinsics, rtol=1e-12)
        for x, y in zip(a.images, b.images, strict=True):
            assert x.shape == y.shape and x.shape[0] == 88
            assert np.abs(x.astype(int) - y).mean() < 4.0
    # the on-disk cache is its own: a full-decode cache in the same folder is not confused
    decoded_sizes.clear()
    again = FrameCache([SAMPLE_BAG], config, tmp_path, reduced_decode=True)
    assert decoded_sizes == []
    np.testing.assert_array_equal(np.asarray(again.frame(5).images[2]),
                                  reduced.frame(5).images[2])
    FrameCache([SAMPLE_BAG], config, tmp_path)
    assert set(decoded_sizes) == {(800, 450)}
    assert len(list(tmp_path.iterdir())) == 2


def test_maptr_fixed_scale_models_decode_at_full_size(decoded_sizes):
    frames = FrameCache([SAMPLE_BAG], preset('maptr_nano'), reduced_decode=True)
    assert frames.decode_min_size is None
    assert set(decoded_sizes) == {(800, 450)}
    assert frames.frame(0).images[0].shape == (450, 800, 3)


def test_the_on_disk_cache_is_keyed_on_the_decode_bound(decoded_sizes, tmp_path, monkeypatch):
    """A cache written under another bound (e.g. before it became twice the input) is not
    reused: the frames it holds were decoded at another factor."""
    import insmapper_ros.bags.frame_cache as frame_cache

    config = preset('small_lite')
    FrameCache([SAMPLE_BAG], config, tmp_path, reduced_decode=True)
    assert set(decoded_sizes) == {(800, 450)}
    decoded_sizes.clear()
    monkeypatch.setattr(frame_cache, 'reduced_decode_size',
                        lambda inp: (inp.width, inp.height))
    other = FrameCache([SAMPLE_BAG], config, tmp_path, reduced_decode=True)
    assert other.decode_min_size == (320, 176)
    assert set(decoded_sizes) == {(400, 225)}
    assert len(list(tmp_path.iterdir())) == 2
