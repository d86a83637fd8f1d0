"""One procedural road: a reference curve with lanes, markings, kerbs and crossings.

Used by :mod:`insmapper_ros.worlds.procedural`. Frame: a local map frame, metres. Traffic drives
on the right: ``n_forward`` lanes lie to the right of the reference curve and run along it,
``n_backward`` lanes lie to its left and run against it. Offsets are positive to the left.
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass

import numpy as np

from insmapper_ros.polyline import resample_by_spacing
from insmapper_ros.vector_map import Lane, PaintedLine

REF_SPACING_M = 0.5
BIKE_LANE_MIN_M = 1.4
LANE_POINT_SPACING_M = 1.0


@dataclass(frozen=True)
class RoadSpec:
    """Cross-section and paint of a road.

    Attributes:
        n_forward: lanes along the reference direction (right side), >= 0.
        n_backward: lanes against it (left side), >= 0.
        lane_width_m: width of every lane, metres.
        shoulder_right_m: paved verge / parking strip right of the right-most lane, metres.
        shoulder_left_m: the same on the left.
        center_marking: ``'double_yellow'``, ``'solid_yellow'``, ``'dashed_yellow'`` or
            ``'none'``; only drawn when both directions have lanes.
        lane_marking: ``'dashed'`` or ``'solid'`` white between lanes of one direction.
        edge_lines: solid edge lines at the outer lane edges.
        bike_lanes: with edge lines, every verge of at least ``BIKE_LANE_MIN_M`` is a bike lane
            (a lane of the graph, as Argoverse 2 maps bike lanes) running with the traffic
            next to it; bike lanes end at junctions.
        median_m: painted median between the directions (two yellow lines), metres; next to a
            junction it holds a left-turn pocket lane (:meth:`Road.pocket`).
    """

    n_forward: int
    n_backward: int
    lane_width_m: float
    shoulder_right_m: float = 0.0
    shoulder_left_m: float = 0.0
    center_marking: str = 'double_yellow'
    lane_marking: str = 'dashed'
    edge_lines: bool = False
    bike_lanes: bool = False
    median_m: float = 0.0

    @property
    def right_edge_m(self) -> float:
        """Offset of the right kerb (negative), metres."""
        return -(self.median_m / 2 + self.n_forward * self.lane_width_m + self.shoulder_right_m)

    @property
    def left_edge_m(self) -> float:
        """Offset of the left kerb (positive), metres."""
        return self.median_m / 2 + self.n_backward * self.lane_width_m + self.shoulder_left_m

    def reversed(self) -> RoadSpec:
        """The same road seen from its other end."""
        return dataclasses.replace(self, n_forward=self.n_backward, n_backward=self.n_forward,
                                   shoulder_right_m=self.shoulder_left_m,
                                   shoulder_left_m=self.shoulder_right_m)


def sample_spec(rng: np.random.Generator, one_way_p: float = 0.0) -> RoadSpec:
    """A random cross-section: 1-3 lanes a side, 2.8-3.8 m lanes, varied paint."""
    counts = np.array([1, 2, 3])
    n_fwd = int(rng.choice(counts, p=[0.5, 0.35, 0.15]))
    n_bwd = 0 if rng.random() < one_way_p else int(rng.choice(counts, p=[0.5, 0.35, 0.15]))
    shoulders = [0.0 if rng.random() < 0.4 else float(rng.uniform(0.3, 2.5)) for _ in range(2)]
    edge_lines = bool(rng.random() < 0.5)
    center = str(rng.choice(['double_yellow', 'solid_yellow', 'dashed_yellow', 'none'],
                            p=[0.45, 0.15, 0.2, 0.2]))
    return RoadSpec(n_forward=n_fwd, n_backward=n_bwd,
                    lane_width_m=float(rng.uniform(2.8, 3.8)),
                    shoulder_right_m=shoulders[0], shoulder_left_m=shoulders[1],
                    center_marking=center,
                    lane_marking='dashed' if rng.random() < 0.85 else 'solid',
                    edge_lines=edge_lines,
                    bike_lanes=edge_lines and bool(rng.random() < 0.5),
                    median_m=float(rng.uniform(2.8, 3.6)) if n_bwd and rng.random() < 0.25
                    else 0.0)


def reference_curve(rng: np.random.Generator, start: np.ndarray, heading: float,
                    length_m: float, min_radius_m: float | None, straight_start_m: float = 0.0,
                    ) -> np.ndarray:
    """A smooth curve of piecewise constant curvature, sampled every ``REF_SPACING_M``.

    Args:
        rng: random generator.
        start: (2,) first point, metres.
        heading: initial direction, radians.
        length_m: arc length, metres.
        min_radius_m: tightest radius of a bend; ``None`` for a straight line.
        straight_start_m: length kept straight at the start (next to a junction).

    Returns:
        (N, 2) float64 points.
    """
    n = int(np.ceil(length_m / REF_SPACING_M)) + 1
    s = np.linspace(0.0, length_m, n)
    curvature = np.zeros(n)
    if min_radius_m is not None:
        pos, turned = straight_start_m, 0.0
        while pos < length_m:
            seg = float(rng.uniform(25.0, 120.0))
            if rng.random() < 0.65:
                radius = float(rng.uniform(min_radius_m, 4.0 * min_radius_m))
                seg = min(seg, radius * float(rng.uniform(0.3, 1.4)))  # bends up to 80 deg
                # turn back towards the initial heading once it drifted by more than 45 deg
                sign = -np.sign(turned) if abs(turned) > np.pi / 4 else rng.choice([-1.0, 1.0])
                curvature[(s >= pos) & (s < pos + seg)] = sign / radius
                turned += sign * seg / radius
            pos += seg
    step = np.diff(s)
    theta = heading + np.concatenate([[0.0], np.cumsum(curvature[:-1] * step)])
    dx = np.concatenate([[0.0], np.cumsum(np.cos(theta[:-1]) * step)])
    dy = np.concatenate([[0.0], np.cumsum(np.sin(theta[:-1]) * step)])
    return np.asarray(start, dtype=np.float64) + np.stack([dx, dy], axis=1)


class Road:
    """A road along a reference curve; all geometry is queried by arc length ``s``.

    Args:
        name: id prefix for its lanes.
        reference: (N, 2) reference curve, metres.
        spec: cross-section.
    """

    def __init__(self, name: str, reference: np.ndarray, spec: RoadSpec) -> None:
        self.name = name
        self.spec = spec
        self.reference = np.asarray(reference, dtype=np.float64)
        step = np.linalg.norm(np.diff(self.reference, axis=0), axis=1)
        self.s = np.concatenate([[0.0], np.cumsum(step)])
        tangent = np.gradient(self.reference, axis=0)
        self.tangent = tangent / np.linalg.norm(tangent, axis=1, keepdims=True)
        self.normal = np.stack([-self.tangent[:, 1], self.tangent[:, 0]], axis=1)
        self.crossings: list[tuple[float, float]] = []

    @property
    def length(self) -> float:
        """Arc length of the reference, metres."""
        return float(self.s[-1])

    def _interp(self, values: np.ndarray, s: np.ndarray) -> np.ndarray:
        return np.stack([np.interp(s, self.s, values[:, 0]), np.interp(s, self.s, values[:, 1])],
                        axis=1)

    def offset_line(self, offset_m: float, s0: float = 0.0, s1: float | None = None,
                    ) -> np.ndarray:
        """(M, 2) curve at a lateral offset between arc lengths s0 and s1 (s1 None = end)."""
        s1 = self.length if s1 is None else s1
        inner = self.s[(self.s > s0) & (self.s < s1)]
        s = np.concatenate([[s0], inner, [s1]])
        normal = self._interp(self.normal, s)
        normal /= np.linalg.norm(normal, axis=1, keepdims=True)
        return self._interp(self.reference, s) + offset_m * normal

    def point(self, s: float, offset_m: float = 0.0) -> np.ndarray:
        """(2,) point at arc length s and lateral offset."""
        return self.offset_line(offset_m, s, s)[0]

    def direction(self, s: float) -> np.ndarray:
        """(2,) unit tangent at arc length s."""
        t = self._interp(self.tangent, np.array([s]))[0]
        return t / np.linalg.norm(t)

    def forward_offset(self, k: int) -> float:
        """Lateral offset of forward lane k (0 next to the centre line)."""
        return -(self.spec.median_m / 2 + (k + 0.5) * self.spec.lane_width_m)

    def backward_offset(self, k: int) -> float:
        """Lateral offset of backward lane k (0 next to the centre line)."""
        return self.spec.median_m / 2 + (k + 0.5) * self.spec.lane_width_m

    def pocket(self, at_start: bool, length_m: float, taper_m: float,
               ) -> tuple[float, np.ndarray]:
        """A left-turn pocket in the median before the junction at one road end.

        It branches off entering lane 0 at ``length_m + taper_m`` from the end, shifts into
        the median over ``taper_m`` and runs along the median centre (offset 0) to the end.

        Args:
            at_start: the junction is at s = 0 (entering lanes are the backward lanes) or at
                the road's end (the forward lanes).
            length_m: length of the full-width pocket, metres.
            taper_m: length of the shift from lane 0 into the median, metres.

        Returns:
            (branch arc length, (N, 2) centre path in driving order).
        """
        n = int((length_m + taper_m) / 0.5) + 2
        if at_start:
            s_branch, lane0 = length_m + taper_m, self.backward_offset(0)
            s = np.linspace(s_branch, 0.0, n)
        else:
            s_branch, lane0 = self.length - length_m - taper_m, self.forward_offset(0)
            s = np.linspace(s_branch, self.length, n)
        x = np.clip(np.abs(s - s_branch) / taper_m, 0.0, 1.0)
        offset = lane0 * (1.0 - x * x * (3.0 - 2.0 * x))  # smoothstep from lane 0 to 0
        normal = self._interp(self.normal, s)
        normal /= np.linalg.norm(normal, axis=1, keepdims=True)
        return s_branch, self._interp(self.reference, s) + offset[:, None] * normal

    def drivable_area(self) -> np.ndarray:
        """(N, 2) polygon ring (not closed) of the paved surface kerb to kerb."""
        right = self.offset_line(self.spec.right_edge_m)
        left = self.offset_line(self.spec.left_edge_m)
        return np.concatenate([right, left[::-1]], axis=0)

    def add_crossing(self, s0: float, width_m: float) -> np.ndarray:
        """Mark a zebra crossing between s0 and s0 + width; returns its (4, 2) polygon."""
        s1 = s0 + width_m
        self.crossings.append((s0, s1))
        lo, hi = self.spec.right_edge_m, self.spec.left_edge_m
        return np.stack([self.point(s0, lo), self.point(s1, lo), self.point(s1, hi),
                         self.point(s0, hi)])

    def driveways(self, rng: np.random.Generator, margin_m: float = 10.0) -> list[np.ndarray]:
        """Random driveway aprons / parking bays: paved notches on the kerbs.

        Returns:
            (4, 2) rectangles, 3-7 m along the road and 1.5-4 m deep, on both sides, about
            one per 40 m per side, kept ``margin_m`` from the road ends and off crossings.
        """
        out = []
        for edge, side in ((self.spec.right_edge_m, -1.0), (self.spec.left_edge_m, 1.0)):
            s = margin_m + float(rng.uniform(0.0, 40.0))
            while s < self.length - margin_m - 7.0:
                width, depth = float(rng.uniform(3.0, 7.0)), float(rng.uniform(1.5, 4.0))
                if not any(c0 - 2.0 < s + width and s < c1 + 2.0 for c0, c1 in self.crossings):
                    # start 0.1 m inside the kerb so the union with the road has no seam
                    inner, outer = edge - side * 0.1, edge + side * depth
                    out.append(np.stack([self.point(s, inner), self.point(s + width, inner),
                                         self.point(s + width, outer), self.point(s, outer)]))
                s += width + float(rng.uniform(15.0, 70.0))
        return out

    def _paint_intervals(self, s0: float, s1: float) -> list[tuple[float, float]]:
        """[s0, s1] without the crossings (1 m gap on each side)."""
        intervals = [(s0, s1)]
        for c0, c1 in sorted(self.crossings):
            out = []
            for a, b in intervals:
                if c1 + 1.0 <= a or c0 - 1.0 >= b:
                    out.append((a, b))
                    continue
                if c0 - 1.0 > a:
                    out.append((a, c0 - 1.0))
                if c1 + 1.0 < b:
                    out.append((c1 + 1.0, b))
            intervals = out
        return [(a, b) for a, b in intervals if b - a > 2.0]

    def markings(self, s0: float = 0.0, s1: float | None = None) -> list[PaintedLine]:
        """Painted lines between s0 and s1, interrupted at crossings."""
        spec = self.spec
        s1 = self.length if s1 is None else s1
        lines: list[tuple[float, str, str, bool]] = []  # offset, style, colour, double
        half = spec.median_m / 2
        if spec.median_m > 0:
            lines += [(-half, 'solid', 'yellow', False), (half, 'solid', 'yellow', False)]
        elif spec.n_forward > 0 and spec.n_backward > 0 and spec.center_marking != 'none':
            style = 'dashed' if spec.center_marking == 'dashed_yellow' else 'solid'
            lines.append((0.0, style, 'yellow', spec.center_marking == 'double_yellow'))
        w = spec.lane_width_m
        for k in range(1, spec.n_forward):
            lines.append((-half - k * w, spec.lane_marking, 'white', False))
        for k in range(1, spec.n_backward):
            lines.append((half + k * w, spec.lane_marking, 'white', False))
        if spec.edge_lines:
            if spec.n_forward > 0:
                lines.append((-half - spec.n_forward * w, 'solid', 'white', False))
            if spec.n_backward > 0:
                lines.append((half + spec.n_backward * w, 'solid', 'white', False))
        out = []
        for a, b in self._paint_intervals(s0, s1):
            for offset, style, color, double in lines:
                out.append(PaintedLine(points=self.offset_line(offset, a, b), style=style,
                                       color=color, double=double))
        return out

    def lanes(self, breaks: np.ndarray) -> tuple[list[Lane], list[list[str]], list[list[str]]]:
        """Lane segments split at the arc lengths ``breaks`` (sorted, including 0 and end).

        Returns:
            (lanes, forward_ids, backward_ids): every segment with successor / predecessor
            links along the road; ``forward_ids[k]`` lists the ids of forward lane k in
            driving order (the same for backward lanes, which run against the reference).
        """
        lanes: list[Lane] = []
        forward_ids: list[list[str]] = []
        backward_ids: list[list[str]] = []
        for direction, count, ids_out in (('f', self.spec.n_forward, forward_ids),
                                          ('b', self.spec.n_backward, backward_ids)):
            for k in range(count):
                offset = self.forward_offset(k) if direction == 'f' else self.backward_offset(k)
                pieces = [(float(a), float(b)) for a, b in zip(breaks[:-1], breaks[1:],
                                                               strict=True)]
                if direction == 'b':
                    pieces = pieces[::-1]
                ids = [f'{self.name}_{direction}{k}_{j}' for j in range(len(pieces))]
                for j, (a, b) in enumerate(pieces):
                    line = self.offset_line(offset, min(a, b), max(a, b))
                    line = line if direction == 'f' else line[::-1]
                    lanes.append(Lane(id=ids[j], centerline=_resample(line),
                                      successors=(ids[j + 1],) if j + 1 < len(ids) else (),
                                      predecessors=(ids[j - 1],) if j > 0 else ()))
                ids_out.append(ids)
        lanes.extend(self._bike_lanes(breaks))
        return lanes, forward_ids, backward_ids

    def _bike_lanes(self, breaks: np.ndarray) -> list[Lane]:
        """Bike lanes along wide verges (see :attr:`RoadSpec.bike_lanes`), linked in order."""
        spec = self.spec
        out: list[Lane] = []
        if not (spec.bike_lanes and spec.edge_lines):
            return out
        sides = (('f', spec.n_forward, spec.shoulder_right_m, spec.right_edge_m),
                 ('b', spec.n_backward, spec.shoulder_left_m, spec.left_edge_m))
        for direction, count, width, edge in sides:
            if count == 0 or width < BIKE_LANE_MIN_M:
                continue
            offset = edge + (width / 2 if direction == 'f' else -width / 2)
            pieces = list(zip(breaks[:-1], breaks[1:], strict=True))
            pieces = pieces if direction == 'f' else pieces[::-1]
            ids = [f'{self.name}_{direction}bike_{j}' for j in range(len(pieces))]
            for j, (a, b) in enumerate(pieces):
                line = self.offset_line(offset, float(min(a, b)), float(max(a, b)))
                out.append(Lane(id=ids[j], centerline=_resample(line if direction == 'f'
                                                                else line[::-1]),
                                successors=(ids[j + 1],) if j + 1 < len(ids) else (),
                                predecessors=(ids[j - 1],) if j > 0 else ()))
        return out


def _resample(line: np.ndarray) -> np.ndarray:
    return resample_by_spacing(line, LANE_POINT_SPACING_M)


def segment_breaks(rng: np.random.Generator, length_m: float) -> np.ndarray:
    """Arc lengths where lane segments end, 25-60 m apart like AV2 lane segments."""
    breaks = [0.0]
    pos = float(rng.uniform(25.0, 60.0))
    while pos < length_m - 10.0:
        breaks.append(pos)
        pos += float(rng.uniform(25.0, 60.0))
    breaks.append(length_m)
    return np.array(breaks)
