"""The converters' shared command line: the output flags and the convert-and-report loop.

``insmapper convert-nuscenes`` and ``insmapper convert-av2`` write one bag per scene or log,
take the same options for what a bag holds and how bad images are handled
(:func:`add_bag_output_flags`) and end the same way (:func:`run_conversions`): one summary per
bag on stdout (:func:`~insmapper_ros.convert.scene_bag.print_summary`) and exit status 0, or
one ``error: ...`` line on stderr and exit status 1.
"""

from __future__ import annotations

import argparse
import sys
from collections.abc import Callable, Sequence

from insmapper_ros.convert.scene_bag import SceneSummary, print_summary
from insmapper_ros.errors import InsMapperError

Progress = Callable[[int], None]


def add_bag_output_flags(parser: argparse.ArgumentParser) -> None:
    """Add ``--no-ground-truth``, ``--strict``, ``--overwrite`` and ``--quiet`` to ``parser``."""
    parser.add_argument('--no-ground-truth', action='store_true',
                        help='do not write /ground_truth/* (no map needed)')
    parser.add_argument('--strict', action='store_true',
                        help='fail on the first missing or corrupt image instead of skipping it')
    parser.add_argument('--overwrite', action='store_true', help='replace existing bags')
    parser.add_argument('--quiet', action='store_true', help='no progress bar')


def run_conversions(plan: Callable[[], tuple[Sequence[str], int | None]],
                    convert: Callable[[int, Progress], SceneSummary], quiet: bool) -> int:
    """Convert scenes one after the other, then print their summaries.

    Args:
        plan: returns the scene (or log) names in order and the total image count for the
            progress bar (None: unknown); may raise like ``convert``.
        convert: converts scene ``i`` of the plan into its bag, calling the progress function
            with the number of images written.
        quiet: no progress bar.

    Returns:
        0 when every scene was converted, 1 after an :class:`InsMapperError` (printed as one
        ``error: ...`` line on stderr; the summaries are then not printed).
    """
    from tqdm import tqdm

    summaries = []
    try:
        names, total = plan()
        with tqdm(total=total, unit='img', disable=quiet, file=sys.stderr) as bar:
            for i, name in enumerate(names):
                bar.set_description(name)
                summaries.append(convert(i, bar.update))
    except InsMapperError as err:
        print(f'error: {err}', file=sys.stderr)
        return 1
    for summary in summaries:
        print_summary(summary)
    return 0
