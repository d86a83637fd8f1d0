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

from insmapper_ros.polyline import drop_repeated_points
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


def chain_edges(ends: list[tuple[object, object]]) -> list[list[tuple[int, bool]]]:
    """Group graph edges into maximal chains through vertices of degree 2.

    Args:
        ends: per edge its (start vertex, end vertex); vertices are any hashable keys.

    Returns:
        chains as lists of (edge index, reversed) in walking order; every edge is in exactly
        one chain. A chain ends at a vertex of degree 1 or > 2; a cycle of degree-2 vertices is
        one chain starting at its lowest edge index.
    """
    incident: dict = defaultdict(list)  # vertex -> [(edge, end at this vertex: 0 / 1)]
    for edge, (start, end) in enumerate(ends):
        incident[start].append((edge, 0))
        incident[end].append((edge, 1))
    visited: set[int] = set()

    def walk(edge: int, enter_end: int) -> list[tuple[int, bool]]:
        chain = []
        while True:
            visited.add(edge)
            chain.append((edge, enter_end == 1))
            vertex = ends[edge][1 - enter_end]
            nxt = [e for e in incident[vertex] if e != (edge, 1 - enter_end)]
            if len(incident[vertex]) != 2 or nxt[0][0] in visited:
                return chain
            edge, enter_end = nxt[0]

    chains = []
    # Start at every vertex of degree != 2 so chains end at junctions and dead ends.
    for edge in range(len(ends)):
        for end in (0, 1):
            if edge not in visited and len(incident[ends[edge][end]]) != 2:
                chains.append(walk(edge, end))
    for edge in range(len(ends)):  # what is left are cycles through degree-2 vertices only
        if edge not in visited:
            chains.append(walk(edge, 0))
    return chains


def _chain_points(lines: list[np.ndarray], chain: list[tuple[int, bool]]) -> np.ndarray:
    return _join([lines[e][::-1] if rev else lines[e] for e, rev in chain])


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
    ids = list(by_id)
    lines = [np.asarray(by_id[i].centerline, dtype=np.float64)[:, :2] for i in ids]
    ends = [(uf.find((i, 0)), uf.find((i, 1))) for i in ids]
    chains = [_chain_points(lines, chain) for chain in chain_edges(ends)]
    return [c for c in chains if len(c) >= 2]


def touching_chains(lines: list[np.ndarray], tol_m: float = 0.01) -> list[list[tuple[int, bool]]]:
    """Chains of polylines whose end points coincide (within ``tol_m``), split where > 2 meet.

    Args:
        lines: (N, 2) polylines, metres.
        tol_m: end points closer than this (on a grid of this size) are the same vertex.

    Returns:
        :func:`chain_edges` chains over ``lines``.
    """
    def key(point: np.ndarray) -> tuple[int, int]:
        return int(np.round(point[0] / tol_m)), int(np.round(point[1] / tol_m))

    return chain_edges([(key(line[0]), key(line[-1])) for line in lines])

