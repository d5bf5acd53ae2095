"""Test-suite switches.

Tests marked ``slow`` (large maps, long horizons) run when ``CI`` is set (as in ``.ci/run``) or
``GASTWIN_SLOW=1``; a plain local ``python -m pytest`` skips them to stay within a few minutes
on two cores. ``-m slow`` runs just them.
"""

from __future__ import annotations

import os

import pytest


def _run_slow(config: pytest.Config) -> bool:
    if os.environ.get("CI") or os.environ.get("GASTWIN_SLOW") == "1":
        return True
    return "slow" in (config.getoption("-m") or "")


def pytest_collection_modifyitems(config: pytest.Config, items: list[pytest.Item]) -> None:
    if _run_slow(config):
        return
    skip = pytest.mark.skip(reason="slow: runs in CI, or locally with GASTWIN_SLOW=1")
    for item in items:
        if "slow" in item.keywords:
            item.add_marker(skip)
