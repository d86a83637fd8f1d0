import numpy as np
import pytest

from insmapper_ros.map_element import CLASS_NAMES, MapElement
from msg_conversions import ConversionError
from msg_conversions.map_elements import (
    CLASS_COLORS,
    elements_to_markers,
    elements_to_msg,
    map_msg_to_markers,
    msg_to_elements,
)
from msg_conversions.time import stamp_to_ns


def _elements():
    rng = np.random.default_rng(3)
    ring = np.array([[0, 0], [4, 0], [4, 3], [0, 3], [0, 0]], dtype=float)
    return [
        MapElement(0, rng.uniform(-30, 30, (20, 2)).astype(np.float32).astype(float), 0.9),
        MapElement(1, ring, 0.5, closed=True),
        MapElement(2, rng.uniform(-15, 15, (7, 2)).astype(np.float32).astype(float), 0.25),
        MapElement(3, np.array([[1.5, -2.0], [10.0, 2.5]]), 1.0),
    ]


def test_round_trip(types):
    elements = _elements()
    msg = elements_to_msg(elements, types, 1_700_000_000_000_000_001, 'base_link', 12.5)
    assert stamp_to_ns(msg.header.stamp) == 1_700_000_000_000_000_001
    assert msg.processing_time_ms == pytest.approx(12.5)
    assert [e.id for e in msg.elements] == [0, 1, 2, 3]
    out = msg_to_elements(msg)
    assert len(out) == len(elements)
    for a, b in zip(elements, out, strict=True):
        assert (a.category, a.closed, b.frame_id) == (b.category, b.closed, 'base_link')
        assert b.score == pytest.approx(a.score, abs=1e-6)
        np.testing.assert_array_equal(a.points_m, b.points_m)


def test_message_constants_match_core_classes(types):
    cls = types.msg('insmapper_msgs/msg/MapElement')
    assert [cls.DIVIDER, cls.PED_CROSSING, cls.BOUNDARY, cls.CENTERLINE] == [0, 1, 2, 3]
    assert CLASS_NAMES == ('divider', 'ped_crossing', 'boundary', 'centerline')


def test_markers(types):
    elements = _elements()
    markers = elements_to_markers(elements, types, 99, 'base_link').markers
    marker_cls = types.msg('visualization_msgs/msg/Marker')
    assert markers[0].action == marker_cls.DELETEALL
    assert len(markers) == len(elements) + 1
    for element, marker in zip(elements, markers[1:], strict=True):
        assert marker.type == marker_cls.LINE_STRIP
        assert marker.ns == CLASS_NAMES[element.category]
        assert marker.header.frame_id == 'base_link'
        assert (marker.color.r, marker.color.g, marker.color.b) == pytest.approx(
            CLASS_COLORS[marker.ns][:3])
        np.testing.assert_allclose([[p.x, p.y] for p in marker.points], element.points_m)
    assert CLASS_COLORS['boundary'][1] > 0.5 and CLASS_COLORS['divider'][0] == 1.0


def test_markers_of_a_map_message_equal_the_markers_of_its_elements(types):
    elements = _elements()
    msg = elements_to_msg(elements, types, 99, 'base_link')
    direct = elements_to_markers(elements, types, 99, 'base_link').markers
    shared = map_msg_to_markers(msg, types).markers
    assert len(shared) == len(direct) == len(elements) + 1
    for a, b in zip(direct, shared, strict=True):
        assert (a.action, a.type, a.ns, a.id) == (b.action, b.type, b.ns, b.id)
        assert stamp_to_ns(b.header.stamp) == 99 and b.header.frame_id == 'base_link'
        assert (a.color.r, a.color.g, a.color.b, a.color.a, a.scale.x) == (
            b.color.r, b.color.g, b.color.b, b.color.a, b.scale.x)
        assert [(p.x, p.y, p.z) for p in a.points] == [(p.x, p.y, p.z) for p in b.points]
    assert shared[1].points[0] is msg.elements[0].points[0]  # shared, not rebuilt


@pytest.mark.parametrize(('element', 'match'), [
    (MapElement(7, np.zeros((3, 2))), 'category'),
    (MapElement(0, np.zeros((1, 2))), 'P >= 2'),
    (MapElement(0, np.array([[0, 0], [np.nan, 1]])), 'non-finite'),
    (MapElement(0, np.zeros((3, 2)), score=1.5), 'score'),
    (MapElement(0, np.zeros((3, 2)), frame_id='map'), "'map'"),
])
def test_rejections(types, element, match):
    with pytest.raises(ConversionError, match=match):
        elements_to_msg([element], types, 0)
