"""Procedural junctions: the paved core and the turning connectors between road arms.

Used by :mod:`insmapper_ros.worlds.procedural`. An :class:`Arm` is one road end at a junction;
a road between two junctions is an arm of both (``at_start`` True at its s = 0 end, False at
its s = length end). Frame: the layout's local frame, metres; traffic drives on the right.
"""

from __future__ import annotations

from collections import defaultdict
from dataclasses import dataclass

import numpy as np

from insmapper_ros.polyline import resample_by_spacing
from insmapper_ros.vector_map import Lane
from insmapper_ros.worlds.procedural_road import LANE_POINT_SPACING_M, Road, RoadSpec


@dataclass(frozen=True)
class Arm:
    """One road end at a junction.

    Attributes:
        road: the road.
        forward_ids: lane segment ids of each forward lane in driving order.
        backward_ids: the same for the backward lanes.
        at_start: True when the junction is at the road's s = 0 end.
        pocket_id: id of the left-turn pocket lane entering the junction, if any; it takes
            over the left turn from entering lane 0.
    """

    road: Road
    forward_ids: list[list[str]]
    backward_ids: list[list[str]]
    at_start: bool = True
    pocket_id: str | None = None

    @property
    def s(self) -> float:
        """Arc length of the road end at the junction."""
        return 0.0 if self.at_start else self.road.length

    @property
    def outward(self) -> np.ndarray:
        """(2,) unit direction pointing away from the junction."""
        t = self.road.direction(self.s)
        return t if self.at_start else -t

    @property
    def angle(self) -> float:
        """Direction of :attr:`outward`, radians."""
        return float(np.arctan2(self.outward[1], self.outward[0]))

    @property
    def n_out(self) -> int:
        """Lanes leaving the junction on this arm."""
        return self.road.spec.n_forward if self.at_start else self.road.spec.n_backward

    @property
    def n_in(self) -> int:
        """Lanes entering the junction from this arm."""
        return self.road.spec.n_backward if self.at_start else self.road.spec.n_forward

    def out_point(self, k: int) -> np.ndarray:
        """Start of leaving lane k (0 next to the centre line)."""
        road = self.road
        return road.point(self.s, road.forward_offset(k) if self.at_start
                          else road.backward_offset(k))

    def in_point(self, k: int) -> np.ndarray:
        """End of entering lane k (0 next to the centre line)."""
        road = self.road
        return road.point(self.s, road.backward_offset(k) if self.at_start
                          else road.forward_offset(k))

    def out_id(self, k: int) -> str:
        """Id of the first segment of leaving lane k."""
        return (self.forward_ids if self.at_start else self.backward_ids)[k][0]

    def in_id(self, k: int) -> str:
        """Id of the last segment of entering lane k."""
        return (self.backward_ids if self.at_start else self.forward_ids)[k][-1]

    def kerbs(self) -> tuple[np.ndarray, np.ndarray]:
        """(right, left) kerb corners at the junction, as seen looking outward."""
        spec = self.road.spec
        right, left = spec.right_edge_m, spec.left_edge_m
        if not self.at_start:
            right, left = left, right
        return self.road.point(self.s, right), self.road.point(self.s, left)


def core_radius(rng: np.random.Generator, specs: list[RoadSpec], angles: np.ndarray) -> float:
    """Distance from the junction centre to where the arms start, so arms do not overlap."""
    half_width = max(max(-s.right_edge_m, s.left_edge_m) for s in specs)
    order = np.sort(np.mod(angles, 2 * np.pi))
    gaps = np.diff(np.concatenate([order, order[:1] + 2 * np.pi]))
    return float(half_width / np.tan(gaps.min() / 2) + rng.uniform(1.0, 5.0))


def bezier(p0: np.ndarray, h0: np.ndarray, p3: np.ndarray, h3: np.ndarray,
           scale: float = 0.4) -> np.ndarray:
    """Cubic Bezier from p0 leaving along h0 to p3 arriving along h3, (M, 2) points."""
    d = scale * float(np.linalg.norm(p3 - p0))
    p1, p2 = p0 + d * h0, p3 - d * h3
    t = np.linspace(0.0, 1.0, max(8, int(np.linalg.norm(p3 - p0) / 0.25)))[:, None]
    return ((1 - t) ** 3 * p0 + 3 * (1 - t) ** 2 * t * p1 + 3 * (1 - t) * t ** 2 * p2
            + t ** 3 * p3)


def junction_core(arms: list[Arm]) -> np.ndarray:
    """Paved junction area: the arms' end edges joined by rounded kerbs (counter-clockwise)."""
    arms = sorted(arms, key=lambda a: np.mod(a.angle, 2 * np.pi))
    ring = []
    for i, arm in enumerate(arms):
        nxt = arms[(i + 1) % len(arms)]
        right, left = arm.kerbs()
        nxt_right, _ = nxt.kerbs()
        ring.append(right)
        ring.extend(bezier(left, -arm.outward, nxt_right, nxt.outward, scale=0.3)[:-1])
    return np.array(ring)


def _turn_pairs(n_in: int, exits: list[tuple[int, float, int]], pocket: bool,
                ) -> list[tuple[int, int, int, bool]]:
    """Which entering lane goes to which leaving lane of which exit.

    Args:
        n_in: entering lanes.
        exits: (arm index, turn angle in radians, positive left; leaving lanes) per exit.
        pocket: the left turn starts from a pocket lane instead of lane 0.

    Returns:
        (arm index, entering lane k, leaving lane m, from the pocket) per connector. Every
        entering lane gets at least one connector when there is any exit.
    """
    straight = [(j, n) for j, turn, n in exits if abs(turn) < np.radians(45)]
    rights = [(j, n) for j, turn, n in exits if turn <= -np.radians(45)]
    lefts = [(j, n) for j, turn, n in exits if turn >= np.radians(45)]
    pairs = [(j, k, min(k, n - 1), False) for j, n in straight for k in range(n_in)]
    pairs += [(j, n_in - 1, n - 1, False) for j, n in rights]
    pairs += [(j, 0, 0, pocket) for j, n in lefts]
    if pocket and not lefts:  # a pocket towards a side without a road: it goes on straight
        pairs += [(j, 0, 0, True) for j, n in straight or rights[:1]]
    served = {k for _, k, _, from_pocket in pairs if not from_pocket}
    for k in range(n_in):  # no straight exit (a T): middle lanes share the turns
        if k in served:
            continue
        if lefts and (k < (n_in + 1) // 2 or not rights):
            pairs += [(j, k, min(k, n - 1), False) for j, n in lefts]
        elif rights:
            pairs += [(j, k, max(n - n_in + k, 0), False) for j, n in rights]
    return pairs


def connect_junction(name: str, arms: list[Arm], lanes: dict[str, Lane]) -> None:
    """Add turning connectors between the arms of one junction to ``lanes`` (in place).

    Straight through (|turn| < 45 deg) every entering lane k goes to leaving lane
    min(k, n_out - 1); a right turn goes from the right-most lane to the right-most lane, a
    left turn from the left-most (or the arm's left-turn pocket) to the left-most; lanes left
    without a connector (no straight exit) turn too; no U-turns. The entering and leaving
    lanes get the connectors as successors / predecessors.
    """
    succ: dict[str, list[str]] = defaultdict(list)
    pred: dict[str, list[str]] = defaultdict(list)
    for i, arm_in in enumerate(arms):
        exits = [(j, float(np.angle(np.exp(1j * (a.angle - arm_in.angle - np.pi)))), a.n_out)
                 for j, a in enumerate(arms) if j != i and a.n_out > 0]
        if arm_in.n_in == 0:
            continue
        for j, k, m, from_pocket in _turn_pairs(arm_in.n_in, exits,
                                                arm_in.pocket_id is not None):
            arm_out = arms[j]
            start, in_id = arm_in.in_point(k), arm_in.in_id(k)
            if from_pocket:
                start, in_id = arm_in.road.point(arm_in.s, 0.0), str(arm_in.pocket_id)
            line = bezier(start, -arm_in.outward, arm_out.out_point(m), arm_out.outward)
            cid = f'{name}_conn_{i}{"p" if from_pocket else k}_{j}{m}'
            out_id = arm_out.out_id(m)
            lanes[cid] = Lane(id=cid, centerline=resample_by_spacing(line, LANE_POINT_SPACING_M),
                              successors=(out_id,), predecessors=(in_id,))
            succ[in_id].append(cid)
            pred[out_id].append(cid)
    for lane_id in set(succ) | set(pred):
        lane = lanes[lane_id]
        lanes[lane_id] = Lane(id=lane.id, centerline=lane.centerline,
                              successors=lane.successors + tuple(succ[lane_id]),
                              predecessors=lane.predecessors + tuple(pred[lane_id]))
