"""Test tiers and markers: ``slow`` (left out by ``make test-fast``), ``shared_data`` (fails loudly when
``../shared/data`` is missing; see :mod:`shared`).

The property tests (hypothesis) draw the same examples on every run (profile ``deterministic``): a test run
is reproducible, and CI never fails on a draw no earlier run made. ``HYPOTHESIS_PROFILE=explore`` draws new
examples each run (and keeps failing ones in ``.hypothesis/``), for looking for counterexamples on purpose."""

import os

import pytest
from hypothesis import settings
from shared import SHARED_DATA

settings.register_profile("deterministic", derandomize=True, database=None)
settings.register_profile("explore")
settings.load_profile(os.environ.get("HYPOTHESIS_PROFILE", "deterministic"))


def pytest_runtest_setup(item: pytest.Item) -> None:
    if item.get_closest_marker("shared_data") is None or SHARED_DATA.is_dir():
        return
    message = f"{SHARED_DATA} is missing: this test needs the shared real-data folder beside the checkout"
    if os.environ.get("PTC_ALLOW_MISSING_SHARED") == "1":
        pytest.skip(message)
    pytest.fail(message, pytrace=False)
