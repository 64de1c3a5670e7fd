"""Test configuration: the ``slow`` marker is skipped unless ``--run-slow`` is given."""

from pathlib import Path

import pytest

SHARED = Path(__file__).resolve().parents[2] / "shared"
KILLIFISH = SHARED / "data" / "killifish"


def pytest_addoption(parser):
    parser.addoption("--run-slow", action="store_true", default=False,
                     help="also run tests marked slow")


def pytest_collection_modifyitems(config, items):
    if config.getoption("--run-slow"):
        return
    skip = pytest.mark.skip(reason="slow: use --run-slow")
    for item in items:
        if "slow" in item.keywords:
            item.add_marker(skip)
