"""Project-wide pytest options: ``--run-slow`` enables tests marked ``slow``."""

import pytest


def pytest_addoption(parser):
    parser.addoption('--run-slow', action='store_true', default=False,
                     help='also run tests marked slow (long training / benchmark-size checks)')


def pytest_collection_modifyitems(config, items):
    if config.getoption('--run-slow'):
        return
    skip = pytest.mark.skip(reason='slow: run with --run-slow (launch_scripts/test.sh --run-slow)')
    for item in items:
        if 'slow' in item.keywords:
            item.add_marker(skip)
