"""Evaluation reports: a terminal table and a JSON file.

The JSON holds ``chamfer`` (:meth:`EvalResult.as_dict`), optionally ``topo``
(:meth:`TopoResult.as_dict`) and any caller ``meta`` (checkpoint, config, git revision).
"""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

from insmapper_ros.errors import InputError
from insmapper_ros.evaluation.chamfer_ap import EvalResult
from insmapper_ros.evaluation.topo import TopoResult


def format_table(result: EvalResult, topo: TopoResult | None = None) -> str:
    """A fixed-width table: per class GT / prediction counts, AP per threshold, AP, TOPO F1.

    Values are percentages with two decimals, as papers report them.
    """
    if topo is not None and tuple(topo.class_names) != tuple(result.class_names):
        raise InputError(f'TOPO classes {topo.class_names} differ from AP classes '
                         f'{result.class_names}')
    ap_heads = [f'AP@{t:g}' for t in result.thresholds]
    heads = ['class', 'gt', 'pred', *ap_heads, 'AP'] + (['TOPO'] if topo else [])
    rows = []
    for k, name in enumerate(result.class_names):
        row = [name, str(int(result.num_gt[k])), str(int(result.num_pred[k]))]
        row += [f'{100 * v:.2f}' for v in result.ap[k]]
        row.append(f'{100 * result.ap_per_class[k]:.2f}')
        if topo is not None:
            row.append(f'{100 * topo.per_class[k].f1:.2f}')
        rows.append(row)
    total = ['mean', str(int(result.num_gt.sum())), str(int(result.num_pred.sum()))]
    total += [f'{100 * v:.2f}' for v in result.ap.mean(axis=0)]
    total.append(f'{100 * result.mean_ap:.2f}')
    if topo is not None:
        total.append(f'{100 * topo.topo:.2f}')
    widths = [max(len(r[i]) for r in [heads, *rows, total]) for i in range(len(heads))]

    def line(cells: list[str]) -> str:
        first = cells[0].ljust(widths[0])
        rest = [c.rjust(w) for c, w in zip(cells[1:], widths[1:], strict=True)]
        return '  '.join([first, *rest])

    rule = '-' * len(line(heads))
    return '\n'.join([line(heads), rule, *map(line, rows), rule, line(total)])


def write_json(path: str | Path, result: EvalResult, topo: TopoResult | None = None,
               meta: dict[str, Any] | None = None) -> Path:
    """Write the results as indented JSON, creating parent folders; returns the path."""
    out: dict[str, Any] = {'chamfer': result.as_dict()}
    if topo is not None:
        out['topo'] = topo.as_dict()
    if meta:
        out['meta'] = meta
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text(json.dumps(out, indent=2, sort_keys=False) + '\n')
    return path
