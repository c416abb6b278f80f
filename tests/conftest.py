"""Test tiers and markers: ``slow`` (left out by ``make test-fast``), ``shared_data`` (fails loudly when
``../shared/data`` is missing; see :mod:`shared`)."""

import os

import pytest
from shared import SHARED_DATA


def pytest_runtest_setup(item: pytest.Item) -> None:
    if item.get_closest_marker("shared_data") is None or SHARED_DATA.is_dir():
        return
    message = f"{SHARED_DATA} is missing: this test needs the shared real-data folder beside the checkout"
    if os.environ.get("PTC_ALLOW_MISSING_SHARED") == "1":
        pytest.skip(message)
    pytest.fail(message, pytrace=False)
