"""Shared test options: `--runslow` enables the larger validations marked `slow`."""
import os

import pytest


def pytest_addoption(parser):
    parser.addoption("--runslow", action="store_true", default=False, help="run slow validations")


def pytest_collection_modifyitems(config, items):
    if config.getoption("--runslow") or os.environ.get("FORCECHAINS_RUNSLOW"):
        return
    skip = pytest.mark.skip(reason="slow validation: run with --runslow")
    for item in items:
        if "slow" in item.keywords:
            item.add_marker(skip)
