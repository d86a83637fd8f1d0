"""The lane graph split into simple centerline polylines (InsMapper paper, section 3.1).

Lanes are edges; their end points are vertices, merged through the successor / predecessor
relation (lane A's end is the same vertex as each successor's start). Every vertex of degree
> 2 is removed while its incident edges are kept: chains of edges through degree-2 vertices
become one polyline, and a polyline ends at a vertex of degree 1 or > 2. The result has no
branching, so each polyline is one undirected centerline instance.
"""

from __future__ import annotations

from collections import defaultdict

import numpy as np

from insmapper_ros.data.polyline import drop_repeated_points
from insmapper_ros.vector_map import Lane

_JOIN_TOL_M = 1e-6


class _UnionFind:
    def __init__(self) -> None:
        self.parent: dict = {}

    def find(self, key):
        self.parent.setdefault(key, key)
        root = key
        while self.parent[root] != root:
            root = self.parent[root]
        while self.parent[key] != root:
            self.parent[key], key = root, self.parent[key]
        return root

    def union(self, a, b) -> None:
        self.parent[self.find(a)] = self.find(b)


def _join(parts: list[np.ndarray]) -> np.ndarray:
    """Concatenate oriented pieces, dropping the duplicated joint points."""
    return drop_repeated_points(np.concatenate(parts, axis=0), _JOIN_TOL_M)


def split_lane_graph(lanes: tuple[Lane, ...] | list[Lane]) -> list[np.ndarray]:
    """Join lanes through the lane graph and split at every vertex of degree > 2.

    Args:
        lanes: lanes with centre paths (N, 2) in one frame, metres; links to ids that are not
            in ``lanes`` are ignored (map extracts cut the graph).

    Returns:
        list of (M, 2) float64 polylines, each a maximal chain of lanes through degree-2
        vertices. The orientation is arbitrary (centerlines are undirected). A cycle of
        degree-2 vertices comes out once, starting at an arbitrary lane.
    """
    by_id = {lane.id: lane for lane in lanes if len(lane.centerline) >= 2}
    uf = _UnionFind()
    for lane in by_id.values():
        uf.find((lane.id, 0))
        uf.find((lane.id, 1))
        for succ in lane.successors:
            if succ in by_id:
                uf.union((lane.id, 1), (succ, 0))
        for pred in lane.predecessors:
            if pred in by_id:
                uf.union((pred, 1), (lane.id, 0))
    # vertex -> list of (lane id, end at this vertex: 0 start / 1 end)
    incident: dict = defaultdict(list)
    for lane_id in by_id:
        incident[uf.find((lane_id, 0))].append((lane_id, 0))
        incident[uf.find((lane_id, 1))].append((lane_id, 1))

    visited: set[str] = set()
    chains: list[np.ndarray] = []

    def walk(lane_id: str, enter_end: int) -> np.ndarray:
        """Follow edges from ``lane_id`` entered at ``enter_end`` while vertices have degree 2."""
        parts = []
        while True:
            visited.add(lane_id)
            points = np.asarray(by_id[lane_id].centerline, dtype=np.float64)[:, :2]
            parts.append(points if enter_end == 0 else points[::-1])
            vertex = uf.find((lane_id, 1 - enter_end))
            nxt = [e for e in incident[vertex] if e != (lane_id, 1 - enter_end)]
            if len(incident[vertex]) != 2 or nxt[0][0] in visited:
                return _join(parts)
            lane_id, enter_end = nxt[0]

    # Start at every vertex of degree != 2 so chains end at junctions and dead ends.
    for lane_id in by_id:
        for end in (0, 1):
            if lane_id not in visited and len(incident[uf.find((lane_id, end))]) != 2:
                chains.append(walk(lane_id, end))
    for lane_id in by_id:  # what is left are cycles through degree-2 vertices only
        if lane_id not in visited:
            chains.append(walk(lane_id, 0))
    return [c for c in chains if len(c) >= 2]
