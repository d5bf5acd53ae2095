"""Registers the allocators of ``agents`` with desim's policy registry.

Loaded through the entry point ``agents`` of group ``gastwin.policies`` (pyproject.toml), so
``desim`` finds these allocators by name without importing ``agents`` itself. Each module
listed here registers its policies with :func:`desim.policy.register_policy` on import.
"""

from __future__ import annotations

import importlib

MODULES: tuple[str, ...] = ("agents.learned",)

for _name in MODULES:
    importlib.import_module(_name)
