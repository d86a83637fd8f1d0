"""TOPO: the Sat2Graph / RoadRunner topology score, in metres on one frame's map graph.

Algorithm (He et al., RoadRunner 2018; Sat2Graph ``metrics/topo/topo.py``,
``TOPOGenerateStartingPoints`` / ``TOPOGeneratePairs`` / ``TOPOWithPairs``):

1. Seeds are placed along every GT polyline, ``n = max(int(L / seed_spacing), 1)`` of them at
   arc lengths ``L * (i + 1) / (n + 1)``; polylines shorter than half the spacing get none.
2. Each seed is paired with the nearest predicted-graph point within ``match_distance`` whose
   direction differs by less than ``match_angle`` (undirected). A seed without a partner counts
   as zero recall and does not enter the precision (Sat2Graph's "coverage").
3. From the seed, "holes" are placed every ``spacing`` metres along the GT graph up to a graph
   distance of ``propagation``; from its partner, "marbles" likewise along the predicted graph.
   The walk follows the graph, so it crosses junctions into every branch and stops at breaks.
4. Marbles and holes are matched one to one (maximum bipartite matching, Hopcroft-Karp) where
   they are closer than ``match_distance`` and their directions differ by less than
   ``match_angle``; precision = matched / marbles, recall = matched / holes.
5. Precision is averaged over paired seeds, recall over all seeds, TOPO = F1.

Our choices (InsMapper never published its settings; docs/spec/model.md section 6):

- Parameters in metres: seed spacing 5, propagation 15, marble/hole spacing 0.5, match
  distance 1.0, match angle 30 degrees, predictions with score >= 0.3.
- The graph of a set of polylines: each is densified to nodes at most ``spacing`` apart joined
  in order; end points of different polylines (or of the same one, closing a ring) closer than
  ``join_distance`` = 0.5 m are joined by an edge. Marbles and holes are these nodes within the
  propagation distance (Sat2Graph places them at exact multiples of the step from the start,
  the same up to half a step).
- A seed's partner is the nearest predicted node, not the nearest point on an edge (at most a
  quarter of the spacing apart), under the same angle limit as the marble matching (Sat2Graph
  pairs seeds within 15 degrees). Sat2Graph's extra de-duplication of nearby seeds
  (``TOPO121``) is not done.
- Per class: each class's polylines form their own graph; the aggregate pools seeds of all
  frames, and the overall TOPO is the mean F1 over classes that have GT.
- Without GT seeds the score is undefined and reported as 0 with ``num_seeds`` = 0.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass
from typing import NamedTuple

import numpy as np
from scipy.sparse import coo_matrix, csr_matrix
from scipy.sparse.csgraph import dijkstra, maximum_bipartite_matching
from scipy.spatial import cKDTree

from insmapper_ros.errors import ConfigError
from insmapper_ros.evaluation.chamfer_ap import EvalFrame
from insmapper_ros.evaluation.resample import resample_polylines
from insmapper_ros.map_element import CLASS_NAMES


@dataclass(frozen=True)
class TopoParams:
    """TOPO parameters, metres and degrees (see the module docstring).

    Attributes:
        seed_spacing_m: distance between seeds along the GT.
        propagation_m: graph distance the marbles and holes spread from a seed.
        spacing_m: marble / hole spacing.
        match_distance_m: largest marble-hole (and seed-partner) distance that matches.
        match_angle_deg: largest direction difference that matches (undirected).
        min_score: predictions below this score are left out.
        join_distance_m: end points closer than this are connected in the graph.
    """

    seed_spacing_m: float = 5.0
    propagation_m: float = 15.0
    spacing_m: float = 0.5
    match_distance_m: float = 1.0
    match_angle_deg: float = 30.0
    min_score: float = 0.3
    join_distance_m: float = 0.5

    def __post_init__(self) -> None:
        """Check the distances are positive and the angle within (0, 90]."""
        for name in ('seed_spacing_m', 'propagation_m', 'spacing_m', 'match_distance_m'):
            if not getattr(self, name) > 0:
                raise ConfigError(f'TOPO {name} = {getattr(self, name)!r} must be > 0')
        if not 0 < self.match_angle_deg <= 90:
            raise ConfigError(f'TOPO match_angle_deg = {self.match_angle_deg!r} must be in '
                              '(0, 90]')
        if self.join_distance_m < 0:
            raise ConfigError(f'TOPO join_distance_m = {self.join_distance_m!r} must be >= 0')


class TopoScore(NamedTuple):
    """Precision, recall and F1 (the TOPO score), each in [0, 1]."""

    precision: float
    recall: float
    f1: float


@dataclass(frozen=True)
class TopoResult:
    """TOPO aggregated over frames.

    Attributes:
        class_names: K names.
        per_class: K :class:`TopoScore`.
        num_seeds: (K,) GT seeds per class.
    """

    class_names: tuple[str, ...]
    per_class: tuple[TopoScore, ...]
    num_seeds: np.ndarray

    @property
    def topo(self) -> float:
        """Mean F1 over the classes with at least one seed (0 when none has)."""
        f1 = [s.f1 for s, n in zip(self.per_class, self.num_seeds, strict=True) if n > 0]
        return float(np.mean(f1)) if f1 else 0.0

    def as_dict(self) -> dict:
        """Plain JSON-ready dictionary."""
        return {'TOPO': self.topo, 'classes': {
            name: {**score._asdict(), 'num_seeds': int(n)} for name, score, n in
            zip(self.class_names, self.per_class, self.num_seeds, strict=True)}}


class _Graph(NamedTuple):
    nodes: np.ndarray  # (N, 2) metres
    dirs: np.ndarray  # (N, 2) unit tangents
    adjacency: csr_matrix  # (N, N) edge lengths, symmetric
    line_of: np.ndarray  # (N,) polyline index
    arc: np.ndarray  # (N,) arc length along its polyline


class _SeedStats(NamedTuple):
    precision_sum: float
    recall_sum: float
    num_paired: int
    num_seeds: int


def _build_graph(polylines: Sequence[np.ndarray], params: TopoParams) -> _Graph:
    nodes, dirs, line_of, arc, rows, cols = [], [], [], [], [], []
    ends = []  # (first node, last node) per polyline
    offset = 0
    for i, pts in enumerate(polylines):
        pts = np.asarray(pts, dtype=np.float64)
        length = float(np.linalg.norm(np.diff(pts, axis=0), axis=1).sum())
        count = max(int(np.ceil(length / params.spacing_m)), 1) + 1
        dense = resample_polylines([pts], count)[0]  # (count, 2)
        tangent = np.gradient(dense, axis=0)
        norm = np.linalg.norm(tangent, axis=1, keepdims=True)
        tangent = np.where(norm > 0, tangent / np.maximum(norm, 1e-12), 0.0)
        nodes.append(dense)
        dirs.append(tangent)
        line_of.append(np.full(count, i))
        arc.append(np.linspace(0.0, length, count))
        idx = np.arange(offset, offset + count)
        rows.append(idx[:-1])
        cols.append(idx[1:])
        ends.append((offset, offset + count - 1))
        offset += count
    if offset == 0:
        return _Graph(np.zeros((0, 2)), np.zeros((0, 2)), csr_matrix((0, 0)),
                      np.zeros(0, dtype=int), np.zeros(0))
    nodes_a, dirs_a = np.concatenate(nodes), np.concatenate(dirs)
    rows_a, cols_a = np.concatenate(rows), np.concatenate(cols)
    # Join end points of polylines that meet (junctions, closed rings).
    end_idx = np.array(ends).reshape(-1)
    pairs = cKDTree(nodes_a[end_idx]).query_pairs(params.join_distance_m, output_type='ndarray')
    if len(pairs):
        a, b = end_idx[pairs[:, 0]], end_idx[pairs[:, 1]]
        keep = a != b
        rows_a = np.concatenate([rows_a, a[keep]])
        cols_a = np.concatenate([cols_a, b[keep]])
    weights = np.linalg.norm(nodes_a[rows_a] - nodes_a[cols_a], axis=1)
    # csgraph treats an explicit 0 as "no edge": keep coincident joins with a tiny length.
    weights = np.maximum(weights, 1e-9)
    n = len(nodes_a)
    adj = coo_matrix((np.concatenate([weights, weights]),
                      (np.concatenate([rows_a, cols_a]), np.concatenate([cols_a, rows_a]))),
                     shape=(n, n)).tocsr()
    return _Graph(nodes_a, dirs_a, adj, np.concatenate(line_of), np.concatenate(arc))


def _seed_nodes(graph: _Graph, params: TopoParams) -> np.ndarray:
    """Indices of the GT nodes nearest to the seed positions along each polyline."""
    seeds = []
    for line in np.unique(graph.line_of):
        idx = np.nonzero(graph.line_of == line)[0]
        length = graph.arc[idx[-1]]
        if length < params.seed_spacing_m / 2:
            continue
        n = max(int(length / params.seed_spacing_m), 1)
        targets = length * (np.arange(n) + 1) / (n + 1)
        nearest = np.abs(graph.arc[idx][None, :] - targets[:, None]).argmin(axis=1)
        seeds.append(idx[nearest])
    return np.concatenate(seeds) if seeds else np.zeros(0, dtype=int)


def _match_count(pos_a: np.ndarray, dir_a: np.ndarray, pos_b: np.ndarray, dir_b: np.ndarray,
                 params: TopoParams) -> int:
    """Size of the maximum one-to-one matching of points a to points b."""
    d = np.linalg.norm(pos_a[:, None] - pos_b[None], axis=-1)
    cos = np.abs(dir_a @ dir_b.T)
    ok = (d < params.match_distance_m) & (cos >= np.cos(np.radians(params.match_angle_deg)))
    if not ok.any():
        return 0
    matching = maximum_bipartite_matching(csr_matrix(ok.astype(np.int8)), perm_type='column')
    return int((matching >= 0).sum())


def _seed_stats(gt_polylines: Sequence[np.ndarray], pred_polylines: Sequence[np.ndarray],
                params: TopoParams) -> _SeedStats:
    gt = _build_graph(gt_polylines, params)
    seeds = _seed_nodes(gt, params)
    if len(seeds) == 0:
        return _SeedStats(0.0, 0.0, 0, 0)
    pred = _build_graph(pred_polylines, params)
    if len(pred.nodes) == 0:
        return _SeedStats(0.0, 0.0, 0, len(seeds))
    # Partner of every seed: nearest predicted node with a compatible direction.
    d = np.linalg.norm(gt.nodes[seeds][:, None] - pred.nodes[None], axis=-1)
    cos = np.abs(gt.dirs[seeds] @ pred.dirs.T)
    d[cos < np.cos(np.radians(params.match_angle_deg))] = np.inf
    partner = d.argmin(axis=1)
    paired = d[np.arange(len(seeds)), partner] < params.match_distance_m
    if not paired.any():
        return _SeedStats(0.0, 0.0, 0, len(seeds))
    seeds, partner = seeds[paired], partner[paired]
    # Graph distances from every paired seed / partner, cut at the propagation distance.
    holes_d = dijkstra(gt.adjacency, indices=seeds, limit=params.propagation_m)
    marbles_d = dijkstra(pred.adjacency, indices=partner, limit=params.propagation_m)
    precision_sum = recall_sum = 0.0
    for s in range(len(seeds)):
        holes = np.nonzero(np.isfinite(holes_d[s]))[0]
        marbles = np.nonzero(np.isfinite(marbles_d[s]))[0]
        matched = _match_count(pred.nodes[marbles], pred.dirs[marbles], gt.nodes[holes],
                               gt.dirs[holes], params)
        precision_sum += matched / len(marbles)
        recall_sum += matched / len(holes)
    return _SeedStats(precision_sum, recall_sum, len(seeds), int(paired.size))


def _finish(stats: _SeedStats) -> TopoScore:
    precision = stats.precision_sum / stats.num_paired if stats.num_paired else 0.0
    recall = stats.recall_sum / stats.num_seeds if stats.num_seeds else 0.0
    f1 = 2 * precision * recall / (precision + recall) if precision + recall > 0 else 0.0
    return TopoScore(float(precision), float(recall), float(f1))


def topo_score(gt_polylines: Sequence[np.ndarray], pred_polylines: Sequence[np.ndarray],
               params: TopoParams = TopoParams()) -> TopoScore:
    """TOPO of one predicted graph against one GT graph.

    Args:
        gt_polylines: (N, 2) arrays in metres, N >= 2; polylines meeting at their end points
            form a connected graph.
        pred_polylines: (N, 2) arrays in metres, already filtered by score.
        params: the parameters.

    Returns:
        (precision, recall, f1).
    """
    return _finish(_seed_stats(gt_polylines, pred_polylines, params))


def evaluate_topo(frames: Sequence[EvalFrame], class_names: Sequence[str] = CLASS_NAMES,
                  params: TopoParams = TopoParams()) -> TopoResult:
    """TOPO per class over frames, seeds pooled across frames.

    Args:
        frames: :class:`EvalFrame` s (metres); predictions below ``params.min_score`` and with
            fewer than 2 points are left out.
        class_names: K names.
        params: the parameters.
    """
    totals = np.zeros((len(class_names), 4))
    for frame in frames:
        for k in range(len(class_names)):
            gt = [np.asarray(p) for c, p in frame.gt if c == k]
            pred = [np.asarray(p) for c, s, p in frame.pred
                    if c == k and s >= params.min_score and len(p) >= 2]
            if gt:
                totals[k] += np.array(_seed_stats(gt, pred, params))
    per_class = tuple(_finish(_SeedStats(t[0], t[1], int(t[2]), int(t[3]))) for t in totals)
    return TopoResult(tuple(class_names), per_class, totals[:, 3].astype(int))
