"""The converters' shared loop: samples and camera images of one scene -> one bag, time ordered.

A source (nuScenes, Argoverse 2, rendered) gives :class:`SceneSample` (sample time, ego pose)
and :class:`SceneImage` (camera, stamp, ego pose, a reader for the encoded bytes) lists; this
module writes them in the layout of :mod:`insmapper_ros.bags.layout`: ``/tf_static`` once
at the first stamp, then events in time order (at equal stamps a sample before its images).
Unreadable or corrupt images are reported and counted, or fatal with ``strict``.
"""

from __future__ import annotations

import time
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from insmapper_ros.bags import BagWriter
from insmapper_ros.bags.layout import SceneBagWriter, image_format, jpeg_problem
from insmapper_ros.errors import DataError
from insmapper_ros.map_element import MapElement
from insmapper_ros.rig import CameraModel, Rig


@dataclass(frozen=True)
class SceneSample:
    """A sample: its time (ns) and ``map <- base_link`` (4, 4) ego pose there."""

    stamp_ns: int
    map_from_base: np.ndarray


@dataclass(frozen=True)
class SceneImage:
    """One camera image to write.

    Attributes:
        camera: the camera (name, intrinsics, size) the image belongs to.
        stamp_ns: the image's own timestamp.
        map_from_base: (4, 4) ego pose at ``stamp_ns``.
        read: returns the encoded JPEG / PNG bytes; may raise ``OSError``.
        source: what to name in messages (usually the file path).
    """

    camera: CameraModel
    stamp_ns: int
    map_from_base: np.ndarray
    read: Callable[[], bytes]
    source: str


@dataclass
class SceneSummary:
    """What one scene's conversion wrote and skipped."""

    scene: str
    bag: Path
    samples: int = 0
    images: int = 0
    skipped: list[str] = field(default_factory=list)
    counts: dict[str, int] = field(default_factory=dict)
    seconds: float = 0.0


def file_reader(path: Path) -> Callable[[], bytes]:
    """A :attr:`SceneImage.read` for a file."""
    return Path(path).read_bytes


def _checked_bytes(image: SceneImage) -> tuple[bytes | None, str | None]:
    try:
        data = image.read()
    except OSError as err:
        return None, f'cannot read {image.source}: {err.strerror or err}'
    problem = jpeg_problem(data)
    if problem is not None:
        return None, f'corrupt image {image.source}: {problem}'
    return data, None


def write_scene_bag(name: str, out_bag: Path, rig: Rig, samples: list[SceneSample],
                    images: list[SceneImage],
                    ground_truth: Callable[[np.ndarray], list[MapElement]] | None, *,
                    strict: bool = False, overwrite: bool = False,
                    progress: Callable[[int], None] | None = None) -> SceneSummary:
    """Write one scene's bag (see the module docstring).

    Args:
        name: scene name, for messages and the summary.
        out_bag: bag directory to create.
        rig: cameras for ``/tf_static`` and the topic list.
        samples: sample times and poses (ground truth and ``/tf`` at each).
        images: camera images with their poses.
        ground_truth: ``map_from_base -> elements in base_link``, or None for no ground truth.
        strict: raise on the first unreadable or corrupt image instead of skipping it.
        overwrite: replace an existing bag.
        progress: called with 1 after each image.

    Raises:
        DataError: nothing to write, an existing bag, or (``strict``) a bad image.
    """
    if not samples and not images:
        raise DataError(f'scene {name!r} has no samples and no images')
    start = time.perf_counter()
    events = sorted([(s.stamp_ns, 0, i) for i, s in enumerate(samples)]
                    + [(im.stamp_ns, 1, i) for i, im in enumerate(images)])
    summary = SceneSummary(name, out_bag, samples=len(samples))
    with BagWriter(out_bag, overwrite=overwrite) as writer:
        layout = SceneBagWriter(writer, rig.camera_names, ground_truth=ground_truth is not None)
        layout.static_tf(rig, events[0][0])
        for stamp_ns, kind, index in events:
            if kind == 0:
                sample = samples[index]
                layout.pose(stamp_ns, sample.map_from_base)
                if ground_truth is not None:
                    layout.ground_truth(stamp_ns, ground_truth(sample.map_from_base))
                continue
            image = images[index]
            data, problem = _checked_bytes(image)
            if problem is not None:
                if strict:
                    raise DataError(f'scene {name!r}: {problem}')
                summary.skipped.append(problem)
            else:
                layout.pose(stamp_ns, image.map_from_base)
                layout.camera_info(image.camera, stamp_ns)
                layout.image(image.camera.name, stamp_ns, data, image_format(data))
                summary.images += 1
            if progress is not None:
                progress(1)
        summary.counts = dict(writer.counts)
    summary.seconds = time.perf_counter() - start
    return summary


def print_summary(summary: SceneSummary) -> None:
    """Print one scene's result: counts per topic and every skipped image."""
    rate = summary.images / summary.seconds if summary.seconds > 0 else 0.0
    print(f'{summary.scene}: {summary.samples} samples, {summary.images} images, '
          f'{len(summary.skipped)} skipped, {summary.seconds:.1f} s ({rate:.1f} images/s) '
          f'-> {summary.bag}')
    for topic, count in sorted(summary.counts.items()):
        print(f'  {count:6d}  {topic}')
    for reason in summary.skipped:
        print(f'  skipped: {reason}')
