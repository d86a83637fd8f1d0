"""Bird's-eye-view pictures of map elements: predictions drawn over ground truth.

Image axes follow the usual BEV convention for a forward-driving car: ``base_link`` +x (forward)
points up the image, +y (left) points left. Ground truth is drawn thick and pale, predictions thin
and saturated, in the class colours of the markers (divider red, ped_crossing blue, boundary
green, centerline pink).
"""

from __future__ import annotations

from collections.abc import Sequence

import cv2
import numpy as np

from insmapper_ros.geometry import DEFAULT_RANGE, BevRange
from insmapper_ros.map_element import CLASS_NAMES, MapElement

# BGR for OpenCV, same hues as msg_conversions.map_elements.CLASS_COLORS.
_BGR = {
    'divider': (0, 0, 255),
    'ped_crossing': (255, 0, 0),
    'boundary': (0, 200, 0),
    'centerline': (180, 105, 255),
}


def _to_pixels(points_m: np.ndarray, bev_range: BevRange, px_per_m: float) -> np.ndarray:
    """(P, 2) base_link metres -> (P, 2) int32 pixel (col, row)."""
    col = (bev_range.y_max - points_m[:, 1]) * px_per_m
    row = (bev_range.x_max - points_m[:, 0]) * px_per_m
    return np.round(np.stack([col, row], axis=1)).astype(np.int32)


def draw_bev(predictions: Sequence[MapElement], ground_truth: Sequence[MapElement] = (),
             bev_range: BevRange = DEFAULT_RANGE, px_per_m: float = 10.0,
             title: str = '') -> np.ndarray:
    """Draw one frame; returns an (H, W, 3) uint8 BGR image ready for ``cv2.imwrite``.

    Args:
        predictions: predicted elements in ``base_link``.
        ground_truth: ground-truth elements in ``base_link``, drawn underneath.
        bev_range: the patch to draw.
        px_per_m: scale.
        title: text written in the top-left corner.
    """
    length, width = bev_range.size_m
    height_px, width_px = int(round(length * px_per_m)), int(round(width * px_per_m))
    canvas = np.full((height_px, width_px, 3), 255, dtype=np.uint8)
    for element in ground_truth:
        color = _BGR[CLASS_NAMES[element.category]]
        pale = tuple(int(255 - (255 - c) * 0.35) for c in color)
        pts = _to_pixels(np.asarray(element.points_m), bev_range, px_per_m)
        cv2.polylines(canvas, [pts], False, pale, thickness=7, lineType=cv2.LINE_AA)
    for element in predictions:
        color = _BGR[CLASS_NAMES[element.category]]
        pts = _to_pixels(np.asarray(element.points_m), bev_range, px_per_m)
        cv2.polylines(canvas, [pts], False, color, thickness=2, lineType=cv2.LINE_AA)
        cv2.circle(canvas, tuple(int(v) for v in pts[0]), 3, color, -1)
    # The ego car: a 4.5 m x 1.9 m box whose rear axle is at the origin.
    car = _to_pixels(np.array([[3.7, 0.95], [3.7, -0.95], [-0.8, -0.95], [-0.8, 0.95]]),
                     bev_range, px_per_m)
    cv2.fillPoly(canvas, [car], (60, 60, 60))
    legend_y = 18
    if title:
        cv2.putText(canvas, title, (6, legend_y), cv2.FONT_HERSHEY_SIMPLEX, 0.45, (0, 0, 0), 1,
                    cv2.LINE_AA)
        legend_y += 18
    for name in CLASS_NAMES:
        cv2.putText(canvas, name, (6, legend_y), cv2.FONT_HERSHEY_SIMPLEX, 0.4, _BGR[name], 1,
                    cv2.LINE_AA)
        legend_y += 15
    return canvas
