"""Shared fixtures: the MovingAI data copied beside the tests."""

from __future__ import annotations

from pathlib import Path as FsPath

import pytest

DATA = FsPath(__file__).resolve().parent.parent / "data" / "movingai"


@pytest.fixture(scope="session")
def data_dir() -> FsPath:
    return DATA
