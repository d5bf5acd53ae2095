"""The experiments' on-disk cache: one JSON file per finished job, written whole or not at all.

A finished job is one JSON file ``<out>/cache/<key>.json`` (training jobs:
``<out>/cache/train/<key>.json`` beside the folder ``<key>/`` with the trained checkpoint),
written to a temporary file first and moved into place with :func:`os.replace`, so an
interrupted write never leaves a half entry. An entry that does not parse, or whose key or
fields are wrong, is recomputed with a warning on stderr. An interrupted sweep therefore
resumes where it stopped. A cache may also be given a ``valid`` test of a record (the
``generalisation`` command's: every module source the run loaded is unchanged,
:class:`agents.experiments.keys.SourceCheck`); a record that fails it is a miss, kept on disk
until the job is run again and written over it, and counted in :attr:`Cache.stale`.
"""

from __future__ import annotations

import contextlib
import json
import sys
from collections.abc import Callable, Sequence
from pathlib import Path
from typing import Any

from desim.atomic import replacing

__all__ = ["Cache"]


def _warn(message: str) -> None:
    print(f"warning: {message}", file=sys.stderr)


class Cache:
    """One JSON file per finished job under ``root``, written atomically."""

    def __init__(
        self,
        root: Path,
        required: Sequence[str],
        warn: Callable[[str], None] = _warn,
        valid: Callable[[dict[str, Any]], bool] | None = None,
    ):
        self.root = Path(root)
        self.required = tuple(required)
        self.warn = warn
        self.valid = valid
        #: keys whose record was found but failed ``valid`` (made by other code)
        self.stale: set[str] = set()

    def path(self, key: str) -> Path:
        """Where the entry of ``key`` lives."""
        return self.root / f"{key}.json"

    def get(self, key: str) -> dict[str, Any] | None:
        """The record of ``key``, or None (missing; failing ``valid``: counted in
        :attr:`stale`; corrupt: warned about and removed)."""
        path = self.path(key)
        if not path.is_file():
            return None
        try:
            record = json.loads(path.read_text(encoding="utf-8"))
            if not isinstance(record, dict) or record.get("key") != key:
                raise ValueError("wrong key")
            missing = [f for f in self.required if f not in record]
            if missing:
                raise ValueError(f"no field {missing[0]}")
        except (OSError, UnicodeDecodeError, ValueError) as err:
            self.warn(f"{path}: corrupt cache entry ({str(err)[:80]}), recomputing")
            with contextlib.suppress(OSError):
                path.unlink()
            return None
        if self.valid is not None and not self.valid(record):
            self.stale.add(key)
            return None
        self.stale.discard(key)
        return record

    def put(self, key: str, record: dict[str, Any]) -> None:
        """Write ``record`` as ``<key>.json``, whole or not at all (:func:`desim.atomic.replacing`)."""
        self.root.mkdir(parents=True, exist_ok=True)
        with replacing(self.path(key)) as fh:
            fh.write(json.dumps(record, sort_keys=True, indent=1))
            fh.write("\n")
