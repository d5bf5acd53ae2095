"""Test-suite switches.

Tests marked ``slow`` (large maps, long horizons) run when ``CI`` is set (as in ``.ci/run``) or
``GASTWIN_SLOW=1``; a plain local ``python -m pytest`` skips them to stay within a few minutes
on two cores. ``-m slow`` runs just them.
"""

from __future__ import annotations

import os
import shutil
import tempfile

import pytest

_FIELD_STORE: str | None = None


def pytest_configure(config: pytest.Config) -> None:
    """The distance-field store of the whole run (and of the commands tests start) is a
    temporary directory, never the user's cache (planning/fieldstore.py)."""
    global _FIELD_STORE
    _FIELD_STORE = tempfile.mkdtemp(prefix="gastwin-fields-")
    os.environ["GASTWIN_FIELD_STORE"] = _FIELD_STORE


def pytest_unconfigure(config: pytest.Config) -> None:
    if _FIELD_STORE is not None:
        shutil.rmtree(_FIELD_STORE, ignore_errors=True)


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
