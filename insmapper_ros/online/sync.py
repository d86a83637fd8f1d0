"""Approximate-time synchronisation of the surround cameras (docs/spec/ros.md section 3).

ROS-free: the node feeds it ``(camera, stamp_ns, message, receipt_ns)`` and gets complete sets
back; the replay runs the same class over a bag to know which sets the node will form.

Policy (neither of ``message_filters``' two ApproximateTime algorithms):

- keep the latest ``queue_size`` messages per camera, sorted by stamp;
- after every message, look for complete sets (one message per camera, span
  ``max(stamp) - min(stamp) <= slop``) made only of messages newer than those of the last
  emitted set; emit the one with the newest reference stamp at once (tightest span on ties), so
  a set leaves as soon as its last image arrives and never waits for a "better" one;
- after emitting, every queued message at or before the emitted one of its camera is dropped:
  a set is never emitted twice and set stamps strictly increase;
- a message that arrives at or before its camera's last emitted stamp is *late*: it is dropped,
  counted for that camera and reported as a failure naming it;
- a reference-camera message that leaves the queue without becoming part of a set is a *failed
  set*; the failure names the cameras that had no message within slop of it;
- a message with a zero or negative stamp (an unset header) is a *bad stamp*: dropped, counted
  and reported naming its camera;
- a message *leading* the other cameras by more than ``max_lead_s`` is dropped, counted and
  reported naming its camera (future stamps); so is a queued message that turns out to lead
  once the other cameras are heard from. Without this, four images stamped 100 s ahead fill a
  camera's queue, every new good image is the oldest and is evicted on arrival, and no set
  forms until wall time catches up (issue 14 item 2; ``message_filters``' ApproximateTime has
  the same trap);
- time jumps back (a replay starting over) when a message is more than ``jump_back_s`` before
  the last set *and* the other cameras agree: the queues and the last set are forgotten. One
  camera alone that far behind is only late, so a single bad stamp cannot reset the others.

A message is judged against the other cameras only when it does not follow its own camera's
last judged message consistently (its stamp advanced by no more than the receipt time plus
``max_lead_s``): in a stream that is self-consistent nothing is judged, so a replay faster than
real time or a camera whose images the caller takes late does not make the others "lead".
"The other cameras" at a message's arrival is the lower median, over the other cameras heard
from, of each one's latest stamp advanced by the receipt time elapsed since it arrived (so a
camera that has gone silent does not hold the present back). With two cameras it is the other
camera; with six, a message is judged by the middle of the other five, so up to two bad
cameras cannot move it. For leads the latest stamps include messages dropped as leading (when
every camera jumps forward together, the first half of one set is dropped and the next set
forms) but not late ones (one stamp far in the past must not make the others lead); for jumps
back they include every message.

The set stamp is the stamp of the **reference camera** (the first camera of ``cameras``,
``cam_front`` for the nuScenes rig). The node stamps its outputs with it, so outputs line up
with the reference camera's images during replay.

The class is not thread-safe; the node calls it from its subscription callbacks only.
"""

from __future__ import annotations

import bisect
import dataclasses
import statistics
from collections.abc import Sequence
from dataclasses import dataclass, field
from typing import Any

from insmapper_ros.errors import ConfigError

DEFAULT_SLOP_S = 0.06
# Far above any honest lead (a camera's transport latency over the others' is milliseconds to
# tenths of a second), far below the 100 s of the fault campaign.
DEFAULT_MAX_LEAD_S = 2.0
DEFAULT_JUMP_BACK_S = 1.0


@dataclass(frozen=True)
class SyncConfig:
    """Synchroniser settings.

    Attributes:
        cameras: camera names; the first is the reference camera whose stamp is the set stamp.
        slop_s: largest allowed span of a set in seconds (0.06 s default: a correct nuScenes set
            spans about 42 ms, a mixed-frame set at least 74 ms).
        queue_size: messages kept per camera.
        max_lead_s: a message leading the other cameras by more than this is dropped.
        jump_back_s: a message this far before the last set, with the other cameras agreeing,
            means time jumped back.
    """

    cameras: tuple[str, ...]
    slop_s: float = DEFAULT_SLOP_S
    queue_size: int = 4
    max_lead_s: float = DEFAULT_MAX_LEAD_S
    jump_back_s: float = DEFAULT_JUMP_BACK_S

    def __post_init__(self) -> None:
        """Reject empty or duplicated camera lists, bad durations and a queue under 1."""
        if not self.cameras:
            raise ConfigError('sync: cameras must not be empty')
        if len(set(self.cameras)) != len(self.cameras):
            raise ConfigError(f'sync: duplicated camera names in {list(self.cameras)}')
        if not self.slop_s >= 0.0:
            raise ConfigError(f'sync: slop_s must be >= 0, got {self.slop_s!r}')
        if self.queue_size < 1:
            raise ConfigError(f'sync: queue_size must be >= 1, got {self.queue_size!r}')
        if not self.max_lead_s > self.slop_s:
            raise ConfigError(f'sync: max_lead_s must be > slop_s ({self.slop_s!r}), got '
                              f'{self.max_lead_s!r}')
        if not self.jump_back_s > 0.0:
            raise ConfigError(f'sync: jump_back_s must be > 0, got {self.jump_back_s!r}')


@dataclass(frozen=True)
class SyncedSet:
    """One complete camera set.

    Attributes:
        stamp_ns: the set stamp, the reference camera's stamp in ns.
        cameras: camera names in configuration order.
        stamps_ns: each message's stamp in ns, in camera order.
        messages: the messages, in camera order.
        receipts_ns: each message's receipt time in ns (the caller's clock), in camera order.
    """

    stamp_ns: int
    cameras: tuple[str, ...]
    stamps_ns: tuple[int, ...]
    messages: tuple[Any, ...]
    receipts_ns: tuple[int, ...]

    @property
    def last_receipt_ns(self) -> int:
        """Receipt time of the set's last message: when the set became complete."""
        return max(self.receipts_ns)


@dataclass(frozen=True)
class SyncFailure:
    """Why synchronisation lost something: an incomplete set, a late, leading or unstamped message.

    Attributes:
        stamp_ns: the failed set's reference stamp, or the dropped message's stamp, in ns.
        missing: for a failed set, the cameras that had no message within slop of it.
        late: for a late message, its camera (it arrived at or before the stamp of the last
            set that camera was part of, so it can never be used).
        last_set_ns: for a late message, that camera's stamp in the last emitted set.
        leading: for a message dropped as leading the other cameras, its camera.
        lead_ns: for a leading message, by how much it led.
        bad_stamp: for a message with a zero or negative stamp, its camera.
    """

    stamp_ns: int
    missing: tuple[str, ...] = ()
    late: tuple[str, ...] = ()
    last_set_ns: int | None = None
    leading: tuple[str, ...] = ()
    lead_ns: int | None = None
    bad_stamp: tuple[str, ...] = ()

    @property
    def camera_fault(self) -> str | None:
        """The camera whose own stamp is bad (leading or unset), else None."""
        names = self.leading or self.bad_stamp
        return names[0] if names else None

    def reason(self) -> str:
        """Human-readable reason, naming the missing, late, leading or unstamped camera."""
        if self.bad_stamp:
            return (f'{", ".join(self.bad_stamp)} message has bad stamp {self.stamp_ns} ns '
                    '(zero or negative: header stamp not set?); dropped')
        if self.leading:
            return (f'{", ".join(self.leading)} message at {self.stamp_ns} ns leads the other '
                    f'cameras by {(self.lead_ns or 0) / 1e9:.3f} s (future stamp); dropped')
        if self.late:
            behind_ms = ((self.last_set_ns or self.stamp_ns) - self.stamp_ns) / 1e6
            return (f'{", ".join(self.late)} message at {self.stamp_ns} ns is late: its last set '
                    f'already used {self.last_set_ns} ns ({behind_ms:.1f} ms newer); dropped')
        if not self.missing:
            return f'set at {self.stamp_ns} ns superseded by a newer set'
        return f'set at {self.stamp_ns} ns incomplete: no message within slop from ' + ', '.join(
            self.missing)


@dataclass(frozen=True)
class _Entry:
    """A queued message; ``judged`` once it was checked against the other cameras' present."""

    stamp_ns: int
    receipt_ns: int
    message: Any = field(compare=False)
    judged: bool = field(default=True, compare=False)


def _stamp_of(entry: _Entry) -> int:
    return entry.stamp_ns


class Synchronizer:
    """Forms complete camera sets from per-camera message streams; see the module docstring.

    Args:
        config: cameras, slop and queue size.
    """

    def __init__(self, config: SyncConfig) -> None:
        self._config = config
        self._slop_ns = round(config.slop_s * 1e9)
        self._ref = config.cameras[0]
        self._queues: dict[str, list[_Entry]] = {c: [] for c in config.cameras}
        self._last_emitted: dict[str, int | None] = {c: None for c in config.cameras}
        self._failures: list[SyncFailure] = []
        self.sets_emitted = 0
        self.failed_sets = 0
        self._max_lead_ns = round(config.max_lead_s * 1e9)
        self._jump_back_ns = round(config.jump_back_s * 1e9)
        # Per camera (stamp_ns, receipt_ns) of its latest message that was not late (leading
        # ones included), against which leads are judged; and of its latest with any valid
        # stamp, against which a jump back is judged.
        self._latest: dict[str, tuple[int, int]] = {}
        self._latest_any: dict[str, tuple[int, int]] = {}
        # Per camera (stamp_ns, receipt_ns) of its latest judged, accepted message: a message
        # that follows it consistently needs no judging against the other cameras.
        self._reference: dict[str, tuple[int, int]] = {}
        self.late: dict[str, int] = {c: 0 for c in config.cameras}
        self.leading: dict[str, int] = {c: 0 for c in config.cameras}
        self.bad_stamps: dict[str, int] = {c: 0 for c in config.cameras}
        self.time_jumps = 0
        self.received: dict[str, int] = {c: 0 for c in config.cameras}

    @property
    def cameras(self) -> tuple[str, ...]:
        """Camera names in set order."""
        return self._config.cameras

    @property
    def last_set_stamp_ns(self) -> int | None:
        """Stamp of the last emitted set, or None before the first."""
        return self._last_emitted[self._ref]

    def reset(self) -> None:
        """Forget queued messages, latest stamps and the last set (e.g. after /clock jumped back).

        Counters are kept.
        """
        self._forget_sets()
        self._latest.clear()
        self._latest_any.clear()

    def _forget_sets(self) -> None:
        for cam in self.cameras:
            self._queues[cam].clear()
            self._last_emitted[cam] = None
        self._reference.clear()

    def add(self, camera: str, stamp_ns: int, message: Any, receipt_ns: int) -> SyncedSet | None:
        """Add one message; return the set it completes, or None.

        Args:
            camera: camera name, one of ``cameras``.
            stamp_ns: the message's header stamp in ns.
            message: the message, carried through untouched.
            receipt_ns: when it was received, in ns on any monotonic clock of the caller's.

        Returns:
            The newest complete set if this message made one, else None.

        Raises:
            KeyError: for an unknown camera, naming it.
        """
        if camera not in self._queues:
            raise KeyError(f'sync: unknown camera {camera!r}; known: {list(self.cameras)}')
        self.received[camera] += 1
        if stamp_ns <= 0:
            self.bad_stamps[camera] += 1
            self._failures.append(SyncFailure(stamp_ns, bad_stamp=(camera,)))
            return None
        self._latest_any[camera] = (stamp_ns, receipt_ns)
        reference = self._reference.get(camera)
        consistent = reference is not None and (
            (stamp_ns - reference[0]) - (receipt_ns - reference[1]) <= self._max_lead_ns)
        present = None if consistent else self._present_ns(self._latest, camera, receipt_ns)
        if present is not None and stamp_ns - present > self._max_lead_ns:
            self._latest[camera] = (stamp_ns, receipt_ns)
            self._drop_leading(camera, stamp_ns, stamp_ns - present)
            return None
        last = self._last_emitted[camera]
        if last is not None and stamp_ns < last - self._jump_back_ns:
            others = self._present_ns(self._latest_any, camera, receipt_ns)
            if others is not None and others < last - self._jump_back_ns:
                self.time_jumps += 1
                self._forget_sets()
                self._latest = dict(self._latest_any)
                last = None
        if last is not None and stamp_ns <= last:
            self.late[camera] += 1
            self._failures.append(SyncFailure(stamp_ns, late=(camera,), last_set_ns=last))
            return None
        self._latest[camera] = (stamp_ns, receipt_ns)
        judged = consistent or present is not None
        if judged:
            self._reference[camera] = (stamp_ns, receipt_ns)
        entry = _Entry(stamp_ns, receipt_ns, message, judged)
        queue = self._queues[camera]
        stamps = [e.stamp_ns for e in queue]
        if stamp_ns in stamps:  # a duplicate stamp replaces the queued message
            queue[stamps.index(stamp_ns)] = entry
        else:
            bisect.insort(queue, entry, key=_stamp_of)
        # Leading messages go first, so a full queue never evicts a good one in their place.
        self._drop_queued_leading(receipt_ns)
        while len(queue) > self._config.queue_size:
            dropped = queue.pop(0)
            if camera == self._ref:
                self._fail(dropped.stamp_ns)
        found = self._find_set()
        if found is None:
            return None
        return self._emit(found)

    def holds(self, camera: str, message: Any) -> bool:
        """True while ``message`` is queued for ``camera`` (it may still become part of a set)."""
        return any(entry.message is message for entry in self._queues[camera])

    def pop_failures(self) -> list[SyncFailure]:
        """Failures recorded since the last call, oldest first."""
        failures, self._failures = self._failures, []
        return failures

    def waiting_for(self) -> tuple[str, ...]:
        """Cameras holding up the newest pending reference message, in camera order.

        Empty when nothing is pending. A camera with no message within slop of the newest queued
        reference message is named; if the reference camera itself has nothing queued, it is
        named when any other camera has something queued.
        """
        ref_queue = self._queues[self._ref]
        if not ref_queue:
            others = any(self._queues[c] for c in self.cameras if c != self._ref)
            return (self._ref,) if others else ()
        return self._missing_near(ref_queue[-1].stamp_ns)

    def _missing_near(self, stamp_ns: int) -> tuple[str, ...]:
        """Non-reference cameras with no queued message within slop of ``stamp_ns``."""
        return tuple(
            cam for cam in self.cameras[1:]
            if not any(abs(e.stamp_ns - stamp_ns) <= self._slop_ns for e in self._queues[cam]))

    @staticmethod
    def _present_ns(latest: dict[str, tuple[int, int]], camera: str,
                    receipt_ns: int) -> int | None:
        """The other cameras' present at ``receipt_ns``, or None before any was heard from.

        The lower median over the cameras of ``latest`` but ``camera`` of their latest stamp
        plus the receipt time elapsed since it arrived (see the module docstring).
        """
        others = [stamp + (receipt_ns - receipt) for cam, (stamp, receipt) in latest.items()
                  if cam != camera]
        return statistics.median_low(others) if others else None

    def _drop_leading(self, camera: str, stamp_ns: int, lead_ns: int) -> None:
        self.leading[camera] += 1
        self._failures.append(SyncFailure(stamp_ns, leading=(camera,), lead_ns=lead_ns))

    def _drop_queued_leading(self, receipt_ns: int) -> None:
        """Judge the messages queued before any other camera was heard; drop those leading."""
        for cam, queue in self._queues.items():
            if all(e.judged for e in queue):
                continue
            present = self._present_ns(self._latest, cam, receipt_ns)
            if present is None:
                continue
            for entry in [e for e in queue if not e.judged]:
                queue.remove(entry)
                if entry.stamp_ns - present > self._max_lead_ns:
                    self._drop_leading(cam, entry.stamp_ns, entry.stamp_ns - present)
                else:
                    bisect.insort(queue, dataclasses.replace(entry, judged=True), key=_stamp_of)

    def _fail(self, stamp_ns: int) -> None:
        self.failed_sets += 1
        self._failures.append(SyncFailure(stamp_ns, self._missing_near(stamp_ns)))

    def _find_set(self) -> dict[str, _Entry] | None:
        """Newest complete set within slop, tightest on ties; None if there is none."""
        if any(not q for q in self._queues.values()):
            return None
        best: dict[str, _Entry] | None = None
        best_key: tuple[int, int] | None = None
        for ref in reversed(self._queues[self._ref]):
            if best_key is not None and ref.stamp_ns < best_key[0]:
                break
            # The window [lo, lo + slop] must contain ref; lo is the oldest stamp of the set.
            lows = sorted({e.stamp_ns for q in self._queues.values() for e in q
                           if ref.stamp_ns - self._slop_ns <= e.stamp_ns <= ref.stamp_ns})
            for lo in lows:
                chosen = self._fill_window(ref, lo, lo + self._slop_ns)
                if chosen is None:
                    continue
                span = (max(e.stamp_ns for e in chosen.values())
                        - min(e.stamp_ns for e in chosen.values()))
                key = (ref.stamp_ns, -span)
                if best_key is None or key > best_key:
                    best, best_key = chosen, key
        return best

    def _fill_window(self, ref: _Entry, lo: int, hi: int) -> dict[str, _Entry] | None:
        """Per camera the message in [lo, hi] closest to the reference stamp, or None."""
        chosen = {self._ref: ref}
        for cam in self.cameras[1:]:
            inside = [e for e in self._queues[cam] if lo <= e.stamp_ns <= hi]
            if not inside:
                return None
            chosen[cam] = min(inside, key=lambda e: (abs(e.stamp_ns - ref.stamp_ns), -e.stamp_ns))
        return chosen

    def _emit(self, chosen: dict[str, _Entry]) -> SyncedSet:
        ref_stamp = chosen[self._ref].stamp_ns
        for e in self._queues[self._ref]:
            if e.stamp_ns < ref_stamp:
                self._fail(e.stamp_ns)
        for cam, entry in chosen.items():
            self._last_emitted[cam] = entry.stamp_ns
            self._queues[cam] = [e for e in self._queues[cam] if e.stamp_ns > entry.stamp_ns]
        self.sets_emitted += 1
        order: Sequence[str] = self.cameras
        return SyncedSet(
            stamp_ns=ref_stamp,
            cameras=tuple(order),
            stamps_ns=tuple(chosen[c].stamp_ns for c in order),
            messages=tuple(chosen[c].message for c in order),
            receipts_ns=tuple(chosen[c].receipt_ns for c in order),
        )
