import numpy as np

from insmapper_ros.map_element import MapElement
from insmapper_ros.visualize import draw_bev


def test_forward_is_up_and_left_is_left():
    # A divider 10 m ahead, running left-right; a boundary 10 m to the left, running forward.
    ahead = MapElement(0, np.array([[10.0, -10.0], [10.0, 10.0]]), 0.9)
    left = MapElement(2, np.array([[-20.0, 10.0], [20.0, 10.0]]), 0.9)
    image = draw_bev([ahead, left], px_per_m=10.0)
    assert image.shape == (600, 300, 3) and image.dtype == np.uint8
    row_ahead, col_left = (30 - 10) * 10, (15 - 10) * 10
    assert tuple(image[row_ahead, 150]) == (0, 0, 255)        # red divider (BGR) above the car
    assert tuple(image[450, col_left]) == (0, 200, 0)         # green boundary on the left side
    assert tuple(image[450, 300 - col_left]) == (255, 255, 255)  # nothing on the right


def test_ground_truth_is_drawn_pale_under_predictions():
    gt = MapElement(3, np.array([[-20.0, 0.0], [20.0, 0.0]]))
    image = draw_bev([], [gt], px_per_m=10.0)
    pixel = image[100, 150].astype(int)
    assert (pixel != 255).any() and pixel.min() > 100   # tinted, lighter than the pink prediction
