"""A single inference worker with a one-slot, latest-wins queue (docs/spec/ros.md section 3).

ROS-free. Subscription callbacks call :meth:`LatestWinsWorker.submit`, which never blocks on
inference: if an item is already waiting, the new one replaces it and the old one is counted as
dropped (as every Autoware camera node does). The handler runs on the worker's own thread.
"""

from __future__ import annotations

import logging
import threading
from collections.abc import Callable
from typing import Generic, TypeVar

T = TypeVar('T')

_LOG = logging.getLogger(__name__)


class LatestWinsWorker(Generic[T]):
    """Runs ``handler(item)`` on one thread for the newest submitted item.

    Args:
        handler: called with each item taken; exceptions it raises are passed to ``on_error``
            and the worker carries on.
        on_error: called with ``(item, exception)`` when the handler raises; logs by default.
        on_drop: called with each item replaced before the handler took it.
        name: thread name.
    """

    def __init__(self, handler: Callable[[T], None],
                 on_error: Callable[[T, BaseException], None] | None = None,
                 on_drop: Callable[[T], None] | None = None,
                 name: str = 'insmapper_worker') -> None:
        self._handler = handler
        self._on_error = on_error
        self._on_drop = on_drop
        self._cond = threading.Condition()
        self._pending: T | None = None
        self._has_pending = False
        self._busy = False
        self._stopping = False
        self.dropped = 0
        self.processed = 0
        self.failed = 0
        self._thread = threading.Thread(target=self._run, name=name, daemon=True)
        self._thread.start()

    def submit(self, item: T) -> bool:
        """Queue ``item``, replacing (and counting as dropped) one still waiting.

        Returns:
            True if a waiting item was replaced.
        """
        with self._cond:
            if self._stopping:
                return False
            replaced = self._has_pending
            old = self._pending
            self._pending, self._has_pending = item, True
            if replaced:
                self.dropped += 1
            self._cond.notify_all()
        if replaced and self._on_drop is not None:
            self._on_drop(old)  # type: ignore[arg-type]
        return replaced

    @property
    def busy(self) -> bool:
        """True while the handler runs or an item waits."""
        with self._cond:
            return self._busy or self._has_pending

    def wait_idle(self, timeout_s: float) -> bool:
        """Block until nothing runs or waits; return False on timeout."""
        with self._cond:
            return self._cond.wait_for(lambda: not (self._busy or self._has_pending), timeout_s)

    def stop(self, timeout_s: float = 5.0) -> bool:
        """Stop taking items, drop a waiting one, and join the thread.

        Returns:
            True if the thread ended within ``timeout_s`` (a running handler is not interrupted).
        """
        with self._cond:
            self._stopping = True
            self._pending, self._has_pending = None, False
            self._cond.notify_all()
        self._thread.join(timeout_s)
        return not self._thread.is_alive()

    def _run(self) -> None:
        while True:
            with self._cond:
                self._cond.wait_for(lambda: self._has_pending or self._stopping)
                if self._stopping:
                    return
                item = self._pending
                self._pending, self._has_pending = None, False
                self._busy = True
            try:
                self._handler(item)  # type: ignore[arg-type]
                self.processed += 1
            except Exception as err:  # noqa: BLE001 - the worker must outlive a bad item
                self.failed += 1
                if self._on_error is not None:
                    self._on_error(item, err)  # type: ignore[arg-type]
                else:
                    _LOG.exception('worker handler failed')
            finally:
                with self._cond:
                    self._busy = False
                    self._cond.notify_all()
