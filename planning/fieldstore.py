"""Distance fields kept on disk across runs: computed once per map, loaded by later runs.

A :class:`FieldStore` is a directory of files, one a field: the field's descent codes
(:mod:`planning.kernels`, one byte a cell) and its kept rows of distances
(:data:`planning.fields.ROW_EVERY`, float64), both raw, exactly what a
:class:`DistanceCache` keeps in memory, so a loaded field is the same bytes as a computed one and a run's results never
depend on the store (cold, warm or off). Files sit under one folder per map, named by the
*map key*: a SHA-256 of the store format, the kernels' code version, the grid's shape, cell
size, step costs, neighbour masks and free cells. Another map, another cell size or a changed
kernel is another key, so a field is never read for a grid it was not computed on.

A file is ``header | codes | rows | crc32``: the header names the format, the map key, the
goal cell, the shape and the payload's lengths; the CRC-32 covers everything before it. The
codes are not compressed: zlib shrinks them tenfold but inflating 512 x 512 of them costs
0.4-0.6 ms, four times reading them raw and checking their CRC, and a warm run loads a
thousand fields (a 512 x 512 field takes 384 KiB on disk, 1.5 bytes a cell). A file that
is truncated, corrupt or does not match (format, key, goal, shape) is rejected with a warning
naming it and the field is computed again (and written over it); it is never used. Writes go to a temporary file in the same folder and are
moved into place with :func:`os.replace`, so a reader sees a whole file or none, and two
processes may write the same field at once. A store that cannot be written (read-only, full)
warns once and the cache goes on computing.

The store keeps within a byte budget: once its files exceed it, the least recently used go
(a load touches the file's mtime) down to nine tenths of it.

Where: :func:`default_store` reads ``GASTWIN_FIELD_STORE`` (a directory, or ``off``), else
``$XDG_CACHE_HOME/gastwin/fields``, else ``~/.cache/gastwin/fields``; the budget is
``GASTWIN_FIELD_STORE_MIB`` (default 1024). It is used only for grids of at least
:data:`STORE_MIN_CELLS` cells: below that a field costs about what reading its file does.
"""

from __future__ import annotations

import contextlib
import hashlib
import logging
import os
import struct
import tempfile
import time
import zlib
from pathlib import Path

import numpy as np

from . import kernels
from .grid import OccupancyGrid

__all__ = [
    "DEFAULT_STORE_MIB",
    "ENV_BUDGET",
    "ENV_STORE",
    "FORMAT",
    "STORE_MIN_CELLS",
    "FieldStore",
    "StoreFileError",
    "budget_from_env",
    "default_store",
    "default_store_dir",
    "map_key",
]

log = logging.getLogger(__name__)

FORMAT = 1  # the file layout; bump it (and old files are ignored) when it changes
ENV_STORE = "GASTWIN_FIELD_STORE"
ENV_BUDGET = "GASTWIN_FIELD_STORE_MIB"
DEFAULT_STORE_MIB = 1024.0
STORE_MIN_CELLS = 1 << 16  # 256 x 256: a field costs about 2 ms there, its file 0.2 ms
OFF = ("off", "none", "0", "false", "no")

_MAGIC = b"GWFIELD\n"
_HEADER = struct.Struct("<8sI32sIIIIIQQ")  # magic, format, key, row, col, h, w, every, clen, rlen
_CRC = struct.Struct("<I")
_SUFFIX = ".gwf"


class StoreFileError(ValueError):
    """A store file that cannot be used (truncated, corrupt or not for this field)."""


def map_key(grid: OccupancyGrid, row_every: int) -> bytes:
    """SHA-256 of what a field of ``grid`` depends on, with the store's and kernels' versions."""
    from .fields import _kernel_tables  # planning.fields imports this module

    masks, offs, costs = _kernel_tables(grid)
    h = hashlib.sha256()
    h.update(b"gastwin distance field store")
    h.update(
        struct.pack(
            "<IIIIId",
            FORMAT,
            kernels.CODES_VERSION,
            grid.height,
            grid.width,
            row_every,
            grid.cell_m,
        )
    )
    h.update(np.ascontiguousarray(costs, dtype="<f8").tobytes())
    h.update(np.ascontiguousarray(offs, dtype="<i8").tobytes())
    h.update(np.ascontiguousarray(masks, dtype=np.uint8).tobytes())
    h.update(np.packbits(grid.passable.ravel()).tobytes())
    return h.digest()


def default_store_dir() -> Path | None:
    """The store's directory from the environment: ``GASTWIN_FIELD_STORE`` (None if it says
    ``off``), else the user cache directory's ``gastwin/fields`` (None without a home)."""
    env = os.environ.get(ENV_STORE)
    if env is not None and env.strip():
        if env.strip().lower() in OFF:
            return None
        return Path(env).expanduser()
    xdg = os.environ.get("XDG_CACHE_HOME")
    if xdg and xdg.strip():
        return Path(xdg).expanduser() / "gastwin" / "fields"
    try:
        home = Path.home()
    except RuntimeError:  # no home directory to be found: no store
        return None
    return home / ".cache" / "gastwin" / "fields"


def budget_from_env() -> int:
    """The store's byte budget: ``GASTWIN_FIELD_STORE_MIB`` MiB (default 1024); raises
    ValueError naming the variable if it is not a positive number."""
    raw = os.environ.get(ENV_BUDGET)
    if raw is None or not raw.strip():
        return int(DEFAULT_STORE_MIB * 1024 * 1024)
    try:
        mib = float(raw)
    except ValueError:
        mib = -1.0
    if not mib > 0:
        raise ValueError(f"{ENV_BUDGET}={raw!r}: expected a positive number of MiB")
    return int(mib * 1024 * 1024)


def default_store(grid: OccupancyGrid, row_every: int) -> FieldStore | None:
    """The store a cache of ``grid`` uses by default: :func:`default_store_dir` with the
    budget of ``GASTWIN_FIELD_STORE_MIB``; None if it is off or the grid is small."""
    if grid.height * grid.width < STORE_MIN_CELLS:
        return None
    root = default_store_dir()
    if root is None:
        return None
    return FieldStore(root, grid, row_every, budget_bytes=budget_from_env())


class FieldStore:
    """The stored fields of one grid under ``root`` (see the module docstring).

    ``loaded``, ``saved`` and ``rejected`` count files read, written and refused; ``enabled``
    turns False (with one warning) when the store cannot be written."""

    def __init__(
        self,
        root: str | os.PathLike[str],
        grid: OccupancyGrid,
        row_every: int,
        budget_bytes: int = int(DEFAULT_STORE_MIB * 1024 * 1024),
    ) -> None:
        if budget_bytes <= 0:
            raise ValueError(f"budget_bytes must be positive, got {budget_bytes!r}")
        self.root = Path(root)
        self.grid = grid
        self.row_every = int(row_every)
        self.budget_bytes = int(budget_bytes)
        self.key = map_key(grid, self.row_every)
        self.folder = self.root / self.key.hex()[:32]
        self.enabled = True
        self.loaded = 0
        self.saved = 0
        self.rejected = 0
        self._used: int | None = None  # bytes of the store's files, counted on first write

    def path(self, goal: tuple[int, int]) -> Path:
        """The file of the field of ``goal``."""
        return self.folder / f"{int(goal[0])}_{int(goal[1])}{_SUFFIX}"

    # -- reading -------------------------------------------------------------------------------
    def load(self, goal: tuple[int, int]) -> tuple[np.ndarray, np.ndarray] | None:
        """The stored (codes, rows) of ``goal``'s field, or None (no file, or a file refused
        with a warning)."""
        path = self.path(goal)
        try:
            data = path.read_bytes()
        except FileNotFoundError:
            return None
        except OSError as err:
            log.warning("field store: cannot read %s (%s); computing the field", path, err)
            return None
        try:
            found = self.decode(data, goal)
        except StoreFileError as err:
            self.rejected += 1
            log.warning("field store: %s: %s; computing the field again", path, err)
            return None
        self.loaded += 1
        with contextlib.suppress(OSError):
            os.utime(path)  # least recently used goes first
        return found

    def decode(self, data: bytes, goal: tuple[int, int]) -> tuple[np.ndarray, np.ndarray]:
        """(codes, rows) from a file's bytes; raises StoreFileError unless the file is whole
        and is the field of ``goal`` on this grid."""
        h, w = self.grid.height, self.grid.width
        end = len(data) - _CRC.size
        if end < _HEADER.size:
            raise StoreFileError(f"truncated ({len(data)} bytes)")
        magic, fmt, key, row, col, fh, fw, every, clen, rlen = _HEADER.unpack_from(data)
        if magic != _MAGIC:
            raise StoreFileError("not a field store file")
        if fmt != FORMAT:
            raise StoreFileError(f"format {fmt}, expected {FORMAT}")
        if _HEADER.size + clen + rlen != end:
            raise StoreFileError(f"truncated or padded ({len(data)} bytes)")
        if _CRC.unpack_from(data, end)[0] != zlib.crc32(memoryview(data)[:end]):
            raise StoreFileError("checksum mismatch (corrupt)")
        if key != self.key:
            raise StoreFileError("stored for another map, cell size or kernel version")
        if (row, col) != (int(goal[0]), int(goal[1])):
            raise StoreFileError(f"holds the field of cell {(row, col)}, not {tuple(goal)}")
        rows_n = -(-h // self.row_every)
        if (fh, fw, every) != (h, w, self.row_every) or (clen, rlen) != (h * w, rows_n * w * 8):
            raise StoreFileError(f"shape {fh} x {fw} (every {every}), expected {h} x {w}")
        if type(data) is not bytes:  # the arrays below are views: of an immutable copy
            data = bytes(data)
        codes = np.frombuffer(data, dtype=np.uint8, count=clen, offset=_HEADER.size)
        if codes[row * w + col] != kernels.SOURCE:
            raise StoreFileError("the goal cell is not the field's source")
        rows = np.frombuffer(data, dtype="<f8", count=rows_n * w, offset=_HEADER.size + clen)
        # read-only views of ``data``; the rows copied where they are not an aligned native
        # array (they start 80 + h * w bytes in: aligned where h * w is a multiple of 8, as on
        # yard512), the cache keeps them read-only either way
        if not rows.flags.aligned or rows.dtype != np.float64:
            rows = rows.astype(np.float64)
        return codes, rows.reshape(rows_n, w)

    # -- writing -------------------------------------------------------------------------------
    def encode(self, goal: tuple[int, int], codes: np.ndarray, rows: np.ndarray) -> bytes:
        """A file's bytes for the field of ``goal``."""
        h, w = self.grid.height, self.grid.width
        c = np.ascontiguousarray(codes, dtype=np.uint8).tobytes()
        r = np.ascontiguousarray(rows, dtype="<f8").tobytes()
        head = _HEADER.pack(
            _MAGIC,
            FORMAT,
            self.key,
            int(goal[0]),
            int(goal[1]),
            h,
            w,
            self.row_every,
            len(c),
            len(r),
        )
        body = b"".join((head, c, r))
        return body + _CRC.pack(zlib.crc32(body))

    def save(self, goal: tuple[int, int], codes: np.ndarray, rows: np.ndarray) -> None:
        """Write the field of ``goal`` (atomically); on failure warn once and stop writing."""
        if not self.enabled:
            return
        data = self.encode(goal, codes, rows)
        tmp: str | None = None
        try:
            self.folder.mkdir(parents=True, exist_ok=True)
            fd, tmp = tempfile.mkstemp(dir=self.folder, prefix=".tmp-", suffix=_SUFFIX)
            with os.fdopen(fd, "wb") as f:
                f.write(data)
            os.replace(tmp, self.path(goal))
            tmp = None
        except OSError as err:
            self.enabled = False
            log.warning(
                "field store: cannot write under %s (%s); fields are computed, not stored",
                self.root,
                err,
            )
            return
        finally:
            if tmp is not None:
                with contextlib.suppress(OSError):
                    os.unlink(tmp)
        self.saved += 1
        if self._used is None:
            self._used = self._files_bytes()
        else:
            self._used += len(data)
        if self._used > self.budget_bytes:
            self._evict()

    # -- the budget ----------------------------------------------------------------------------
    def _files(self) -> list[tuple[float, str, int]]:
        """(mtime, path, bytes) of the store's field files, and stale temporary files removed
        (a writer that died an hour ago)."""
        out: list[tuple[float, str, int]] = []
        stale = time.time() - 3600.0
        try:
            folders = [e for e in os.scandir(self.root) if _is_map_folder(e)]
        except OSError:
            return out
        for folder in folders:
            try:
                entries = list(os.scandir(folder.path))
            except OSError:
                continue
            for e in entries:
                try:
                    st = e.stat(follow_symlinks=False)
                except OSError:
                    continue
                if e.name.startswith(".tmp-") and e.name.endswith(_SUFFIX):
                    if st.st_mtime < stale:
                        _unlink(e.path)
                elif e.name.endswith(_SUFFIX):
                    out.append((st.st_mtime, e.path, st.st_size))
        return out

    def _files_bytes(self) -> int:
        return sum(size for _, _, size in self._files())

    def _evict(self) -> None:
        files = sorted(self._files())
        used = sum(size for _, _, size in files)
        target = self.budget_bytes * 9 // 10
        for _, name, size in files:
            if used <= target:
                break
            if _unlink(name):
                used -= size
        self._used = used


def _is_map_folder(entry: os.DirEntry[str]) -> bool:
    """A folder the store made (32 hex digits): the budget touches nothing else under its
    root, whatever the root is."""
    name = entry.name
    return (
        len(name) == 32
        and all(ch in "0123456789abcdef" for ch in name)
        and entry.is_dir(follow_symlinks=False)
    )


def _unlink(name: str) -> bool:
    try:
        os.unlink(name)
    except FileNotFoundError:
        return True  # another process took it
    except OSError:
        return False
    return True
