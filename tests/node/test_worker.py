import threading
import time

from insmapper_ros.online.worker import LatestWinsWorker


def test_worker_processes_items_in_order_when_not_overloaded():
    seen = []
    worker = LatestWinsWorker(seen.append)
    try:
        for i in range(5):
            worker.submit(i)
            assert worker.wait_idle(5.0)
        assert seen == [0, 1, 2, 3, 4]
        assert worker.dropped == 0 and worker.processed == 5
    finally:
        assert worker.stop()


def test_latest_wins_when_overloaded():
    gate = threading.Event()
    seen = []
    dropped = []

    def handler(item):
        if item == 0:
            gate.wait(5.0)
        seen.append(item)

    worker = LatestWinsWorker(handler, on_drop=dropped.append)
    try:
        worker.submit(0)
        deadline = time.monotonic() + 5.0
        while not worker.busy and time.monotonic() < deadline:
            time.sleep(0.001)
        time.sleep(0.05)  # item 0 is now in the handler
        replaced = [worker.submit(i) for i in range(1, 6)]
        assert replaced == [False, True, True, True, True]
        gate.set()
        assert worker.wait_idle(5.0)
        assert seen == [0, 5]
        assert worker.dropped == 4
        assert dropped == [1, 2, 3, 4]
    finally:
        worker.stop()


def test_handler_error_does_not_kill_worker():
    errors = []
    seen = []

    def handler(item):
        if item == 'bad':
            raise RuntimeError('boom')
        seen.append(item)

    worker = LatestWinsWorker(handler, on_error=lambda item, err: errors.append((item, str(err))))
    try:
        worker.submit('bad')
        assert worker.wait_idle(5.0)
        worker.submit('good')
        assert worker.wait_idle(5.0)
        assert errors == [('bad', 'boom')]
        assert seen == ['good']
        assert worker.failed == 1
    finally:
        worker.stop()


def test_stop_refuses_new_items():
    worker = LatestWinsWorker(lambda item: None)
    assert worker.stop()
    assert worker.submit(1) is False
