"""Files written whole or not at all: one helper for every writer of the project that replaces
a file (CSV tables, the experiment cache and results, checkpoints).

:func:`replacing` opens a temporary file in the target's folder; when the ``with`` block ends
without an error the file is moved over the target with :func:`os.replace` (atomic on one file
system), so a reader sees the old file or the new one, never half of one; on an error the
temporary file is removed and the target is left as it was. The new file gets the permissions
``open()`` would give it (``0o666`` less the umask; ``mkstemp``'s own ``0o600`` would hide a
table from the other users of a shared machine).

Two writers keep their own variant because they differ in what they do on placing:
``planning.fieldstore`` (below ``desim`` in the layers, and a failed write there is a warning,
not an error) and ``web_viewer.console.save_trace`` (never over an existing file: it links the
temporary file to the first free name).
"""

from __future__ import annotations

import os
import tempfile
from collections.abc import Iterator
from contextlib import contextmanager
from pathlib import Path
from typing import IO, Any

__all__ = ["replacing"]


def _umask() -> int:
    mask = os.umask(0)
    os.umask(mask)
    return mask


@contextmanager
def replacing(
    path: str | Path,
    mode: str = "w",
    *,
    encoding: str | None = "utf-8",
    newline: str | None = None,
    fsync: bool = False,
) -> Iterator[IO[Any]]:
    """A file (opened with ``mode``, ``"w"`` or ``"wb"``) that replaces ``path`` when the block
    ends without an error; ``fsync`` flushes it to the disk before it is moved into place."""
    target = Path(path)
    fd, tmp = tempfile.mkstemp(prefix=f".{target.name}.", suffix=".tmp", dir=target.parent)
    try:
        binary = "b" in mode
        with os.fdopen(
            fd, mode, encoding=None if binary else encoding, newline=None if binary else newline
        ) as fh:
            yield fh
            if fsync:
                fh.flush()
                os.fsync(fh.fileno())
        os.chmod(tmp, 0o666 & ~_umask())
        os.replace(tmp, target)
    except BaseException:
        Path(tmp).unlink(missing_ok=True)
        raise
