"""Registers the allocators of ``agents`` with desim's policy registry.

Loaded through the entry point ``agents`` of group ``gastwin.policies`` (pyproject.toml), so
``desim`` finds these allocators by name without importing ``agents`` itself. Each module
listed here registers its policies with :func:`desim.policy.register_policy` on import.
"""

from __future__ import annotations

import importlib

MODULES: tuple[str, ...] = (
    "agents.learned",
    "agents.ly",
    "agents.metaheuristics",
    "agents.auction",
    "agents.matching",
    "agents.patrol",
    "agents.routing",
    "agents.lookahead",
    "agents.oracle",
)


def _load(name: str) -> None:
    """Import one module; a broken one is listed as such instead of hiding all the others."""
    try:
        importlib.import_module(name)
    except Exception as err:  # noqa: BLE001 - any import failure of a plugin module
        from desim.errors import PolicyError
        from desim.policy import register_policy

        short = name.rsplit(".", 1)[-1]

        def broken(_scenario, _err=err, _name=name):
            raise PolicyError(f"module '{_name}' failed to load: {_err}")

        register_policy(short, f"(failed to load: {err})")(broken)


for _name in MODULES:
    _load(_name)
