"""The soak benchmark's fault draws and per-window figures (benchmarks/soak.py), ROS-free.

Unit-tested in tests/node/test_soak_windows.py; the soak itself needs a running node.
"""

from __future__ import annotations

import dataclasses
import random
from collections import Counter

import numpy as np

from insmapper_ros.online.stats import LatencyStats, LatencySummary

# Injected kind -> the kind the node counts it as (fault/<kind>/<camera> on /diagnostics).
NODE_KIND = {'corrupt_jpeg': 'decode', 'jpeg_bomb': 'size', 'future_stamp': 'stamp',
             'zero_stamp': 'stamp', 'bad_camera_info': 'camera_info'}
FAULT_KINDS = tuple(NODE_KIND)


# -- faults --------------------------------------------------------------------------------------

def choose_fault(rng: random.Random, rate: float) -> str | None:
    """One draw per image: a fault kind with probability ``rate``, else None."""
    return rng.choice(FAULT_KINDS) if rng.random() < rate else None


def corrupt_jpeg(jpeg: bytes) -> bytes:
    """``jpeg`` with every byte after its start marker flipped: no marker can be found."""
    return jpeg[:2] + (np.frombuffer(jpeg[2:], np.uint8) ^ 0x5A).tobytes()


# -- windows -------------------------------------------------------------------------------------

@dataclasses.dataclass(frozen=True)
class SentSet:
    """A complete set of the stream: its stamp, when its last image was published, fault flag."""

    stamp_ns: int
    sent_s: float
    faulty: bool


@dataclasses.dataclass(frozen=True)
class Received:
    """An output: its stamp, when it was received, the node's ``processing_time_ms``."""

    stamp_ns: int
    received_s: float
    node_ms: float


@dataclasses.dataclass(frozen=True)
class NodeCounters:
    """The node's cumulative counters from ``/diagnostics``.

    Attributes:
        dropped: ``sets_dropped`` (latest-wins).
        skipped: ``sets_skipped`` (bad input).
        faults: fault kind -> count, summed over cameras.
    """

    dropped: int = 0
    skipped: int = 0
    faults: dict[str, int] = dataclasses.field(default_factory=dict)


def node_counters(values: dict[str, str]) -> NodeCounters:
    """Parse the merged key/values of the node's statuses (``fault/<kind>[/<camera>]``)."""
    faults: Counter[str] = Counter()
    for key, value in values.items():
        if key.startswith('fault/'):
            faults[key.split('/')[1]] += int(value)
    return NodeCounters(int(values.get('sets_dropped', 0)), int(values.get('sets_skipped', 0)),
                        dict(faults))


def latency_summary(values_ms: list[float]) -> LatencySummary:
    """Nearest-rank p50 / p95 of ``values_ms`` as the node computes its own (NaN when empty)."""
    stats = LatencyStats(window=max(1, len(values_ms)))
    for value in values_ms:
        stats.add_ms(value)
    return stats.summary()


def window_row(index: int, start_s: float, end_s: float, sets: list[SentSet],
               outputs: list[Received], injected: list[tuple[float, str]],
               before: NodeCounters, after: NodeCounters,
               rss_kib: list[tuple[float, int]]) -> dict:
    """One window's figures.

    Args:
        index: window number from 0.
        start_s: window start, seconds from the soak's start; ``end_s`` its end.
        sets: every set of the run; the window's are those whose last image went out in it.
        outputs: every output of the run; the window's are those received in it.
        injected: (time, kind) of every fault injected.
        before: the node's counters at the window's start; ``after`` at its end.
        rss_kib: (time, VmRSS KiB) samples of the run.

    Returns:
        A flat dict: counts, ``injected/<kind>`` and ``node/<kind>`` per node kind, latency
        p50 / p95 in ms (NaN without outputs), RSS in MiB (NaN without samples).
    """
    def within(t: float) -> bool:
        return start_s <= t < end_s

    window_sets = [s for s in sets if within(s.sent_s)]
    got = {o.stamp_ns for o in outputs}
    sent_at = {s.stamp_ns: s.sent_s for s in sets}
    received = [o for o in outputs if within(o.received_s)]
    e2e = latency_summary([(o.received_s - sent_at[o.stamp_ns]) * 1e3 for o in received
                           if o.stamp_ns in sent_at])
    node = latency_summary([o.node_ms for o in received])
    kinds = sorted(set(NODE_KIND.values()))
    by_node_kind = Counter(NODE_KIND[kind] for t, kind in injected if within(t))
    rss = [kib for t, kib in rss_kib if within(t)]
    row = {'window': index, 'start_min': start_s / 60, 'end_min': end_s / 60,
           'sets': len(window_sets), 'faulty_sets': sum(s.faulty for s in window_sets),
           'outputs': len(received),
           'lost': sum(1 for s in window_sets if not s.faulty and s.stamp_ns not in got),
           'dropped': after.dropped - before.dropped, 'skipped': after.skipped - before.skipped}
    row.update({f'injected/{k}': by_node_kind[k] for k in kinds})
    row.update({f'node/{k}': after.faults.get(k, 0) - before.faults.get(k, 0) for k in kinds})
    row.update({'e2e_p50_ms': e2e.p50_ms, 'e2e_p95_ms': e2e.p95_ms,
                'node_p50_ms': node.p50_ms, 'node_p95_ms': node.p95_ms,
                'rss_end_mib': rss[-1] / 1024 if rss else float('nan'),
                'rss_max_mib': max(rss) / 1024 if rss else float('nan')})
    return row


def longest_gap_s(times_s: list[float], start_s: float, end_s: float) -> float:
    """Longest stretch of ``[start_s, end_s]`` without a time of ``times_s`` (sorted)."""
    edges = [start_s] + [t for t in times_s if start_s <= t <= end_s] + [end_s]
    return max(b - a for a, b in zip(edges, edges[1:], strict=False))


def table(rows: list[dict]) -> str:
    """The rows as a Markdown table (docs/node.md shows it as printed)."""
    kinds = sorted(set(NODE_KIND.values()))
    head = ['min', 'sets', 'outputs', 'lost', 'dropped', 'skipped',
            'faults injected / counted ' + ' '.join(kinds),
            'e2e p50/p95 ms', 'node p50/p95 ms', 'RSS end/max MiB']
    lines = ['| ' + ' | '.join(head) + ' |', '|' + '---|' * len(head)]
    for r in rows:
        faults = ' '.join(f'{r[f"injected/{k}"]}/{r[f"node/{k}"]}' for k in kinds)
        lines.append(
            f'| {r["start_min"]:.3g}-{r["end_min"]:.3g} | {r["sets"]} | {r["outputs"]} | '
            f'{r["lost"]} | {r["dropped"]} | {r["skipped"]} | {faults} | '
            f'{r["e2e_p50_ms"]:.0f}/{r["e2e_p95_ms"]:.0f} | '
            f'{r["node_p50_ms"]:.0f}/{r["node_p95_ms"]:.0f} | '
            f'{r["rss_end_mib"]:.0f}/{r["rss_max_mib"]:.0f} |')
    return '\n'.join(lines)


def summary(rows: list[dict], outputs: list[Received], died: str, stall_s: float
            ) -> tuple[list[str], bool]:
    """Summary lines and whether the run failed.

    Args:
        rows: the windows' rows (:func:`window_row`).
        outputs: every output, received times in seconds from the stream's start.
        died: why the node died ('' while it ran throughout).
        stall_s: longest gap allowed between outputs, counted from the first output to the end
            of the last window.

    Returns:
        (lines, failed): failed when the node died, nothing came out, or a gap exceeded
        ``stall_s``.
    """
    end_s = rows[-1]['end_min'] * 60 if rows else 0.0
    first = min((o.received_s for o in outputs), default=None)
    gap = (longest_gap_s(sorted(o.received_s for o in outputs), first, end_s)
           if first is not None else end_s)
    kinds = sorted(set(NODE_KIND.values()))
    faults = ', '.join(f'{k} {sum(r[f"injected/{k}"] for r in rows)} injected / '
                       f'{sum(r[f"node/{k}"] for r in rows)} counted' for k in kinds)
    lines = [f'{sum(r["sets"] for r in rows)} sets published '
             f'({sum(r["faulty_sets"] for r in rows)} with a fault), {len(outputs)} outputs, '
             f'{sum(r["lost"] for r in rows)} clean sets lost, node dropped '
             f'{sum(r["dropped"] for r in rows)}, skipped {sum(r["skipped"] for r in rows)}',
             f'faults: {faults}',
             f'first output {first:.1f} s after the stream started; longest gap between '
             f'outputs {gap:.1f} s (limit {stall_s:g} s)' if first is not None
             else 'no output at all']
    if len(rows) >= 2:
        a, b = rows[0], rows[-1]
        lines.append(f'RSS at the end of the first window {a["rss_end_mib"]:.0f} MiB, of the '
                     f'last {b["rss_end_mib"]:.0f} MiB; e2e latency p50 {a["e2e_p50_ms"]:.0f} '
                     f'-> {b["e2e_p50_ms"]:.0f} ms, p95 {a["e2e_p95_ms"]:.0f} -> '
                     f'{b["e2e_p95_ms"]:.0f} ms')
    failed = bool(died) or first is None or gap > stall_s
    lines.append('FAILED: ' + (died or f'output stopped for {gap:.1f} s') if failed
                 else 'OK: the node ran throughout and output never stopped for long')
    return lines, failed
