"""The distance-field store: a stored field is the computed one bit for bit, a bad file is
refused (and recomputed, and written over), writes are atomic, the budget holds, and the
store's place comes from the environment. Every store here lives in a tmp directory."""

from __future__ import annotations

import logging
import os
import struct
import zlib
from pathlib import Path

import numpy as np
import pytest

from planning import DistanceCache, OccupancyGrid, fieldstore, kernels
from planning.fields import ROW_EVERY
from planning.fieldstore import FieldStore, StoreFileError, default_store, default_store_dir

pytestmark = pytest.mark.skipif(not kernels.NUMBA, reason="the store keeps descent codes")


def yard(seed: int = 0, side: int = 40, cell_m: float = 1.0) -> OccupancyGrid:
    return OccupancyGrid(np.random.default_rng(seed).random((side, side)) >= 0.3, cell_m=cell_m)


def goals(grid: OccupancyGrid, n: int) -> list[tuple[int, int]]:
    free = np.argwhere(grid.passable)
    return [tuple(map(int, free[i])) for i in range(0, len(free), max(1, len(free) // n))][:n]


def reads(cache: DistanceCache, grid: OccupancyGrid, gs: list[tuple[int, int]]) -> list:
    """Values at every free cell and a path from one cell, for each goal."""
    free = [tuple(map(int, c)) for c in np.argwhere(grid.passable)[::7]]
    out = []
    for g in gs:
        out.append([cache.value(g, c) for c in free])
        path = cache.path(free[0], g)
        out.append(None if path is None else (list(path.cells), path.length_m))
    return out


def test_a_stored_field_is_the_computed_one(tmp_path):
    grid = yard()
    gs = goals(grid, 6)
    plain = DistanceCache(grid)
    cold = DistanceCache(grid, store=FieldStore(tmp_path, grid, ROW_EVERY))
    expected = reads(plain, grid, gs)
    assert reads(cold, grid, gs) == expected
    assert (cold.computed, cold.loaded, cold.store.saved) == (6, 0, 6)
    warm = DistanceCache(grid, store=FieldStore(tmp_path, grid, ROW_EVERY))
    assert reads(warm, grid, gs) == expected
    assert (warm.computed, warm.loaded, warm.store.loaded) == (0, 6, 6)
    for g in gs:  # the same bytes as computed: codes, kept rows and the decoded field
        assert np.array_equal(warm._fields[g], plain._fields[g])
        assert np.array_equal(warm._rows[g], plain._rows[g])
        assert np.array_equal(warm.field(g), plain.field(g))
    assert not [p for p in tmp_path.rglob("*") if p.name.startswith(".tmp-")]


def _rewrite(path: Path, **fields) -> None:
    """Change header fields of a store file and seal it with a fresh CRC (a well-formed file
    that is not for this field)."""
    data = bytearray(path.read_bytes())
    names = ("magic", "fmt", "key", "row", "col", "h", "w", "every", "zlen", "rlen")
    head = dict(zip(names, fieldstore._HEADER.unpack_from(data), strict=True))
    head.update(fields)
    fieldstore._HEADER.pack_into(data, 0, *head.values())
    body = bytes(data[:-4])
    path.write_bytes(body + struct.pack("<I", zlib.crc32(body)))


def _flip(path: Path) -> None:
    data = bytearray(path.read_bytes())
    data[len(data) // 2] ^= 0x5A
    path.write_bytes(bytes(data))


BAD = {
    "flipped byte": _flip,
    "truncated": lambda p: p.write_bytes(p.read_bytes()[:-100]),
    "empty": lambda p: p.write_bytes(b""),
    "garbage": lambda p: p.write_bytes(os.urandom(5000)),
    "other format": lambda p: _rewrite(p, fmt=fieldstore.FORMAT + 1),
    "other map": lambda p: _rewrite(p, key=b"\x00" * 32),
    "other goal": lambda p: _rewrite(p, row=0, col=0),
    "other shape": lambda p: _rewrite(p, h=39),
}


def test_decoded_arrays_are_read_only_and_never_alias_a_callers_buffer(tmp_path):
    """decode() returns views of the bytes it reads (no copies); of a mutable buffer it
    makes an immutable copy first, so a caller changing theirs cannot change a kept field."""
    grid = yard()
    g = goals(grid, 1)[0]
    store = FieldStore(tmp_path, grid, ROW_EVERY)
    reads(DistanceCache(grid, store=store), grid, [g])
    data = store.path(g).read_bytes()
    codes, rows = store.decode(data, g)
    assert not codes.flags.writeable and not rows.flags.writeable
    assert rows.dtype == np.float64 and rows.flags.aligned
    buf = bytearray(data)
    codes_b, rows_b = store.decode(buf, g)
    buf[:] = bytes(len(buf))  # the caller wipes their buffer
    assert np.array_equal(codes_b, codes) and np.array_equal(rows_b, rows)


@pytest.mark.parametrize("damage", sorted(BAD))
def test_a_bad_file_is_refused_recomputed_and_replaced(tmp_path, caplog, damage):
    grid = yard(1)
    gs = goals(grid, 3)
    expected = reads(DistanceCache(grid), grid, gs)
    store = FieldStore(tmp_path, grid, ROW_EVERY)
    reads(DistanceCache(grid, store=store), grid, gs)
    victim = store.path(gs[1])
    BAD[damage](victim)
    with pytest.raises(StoreFileError):
        store.decode(victim.read_bytes(), gs[1])
    again = DistanceCache(grid, store=FieldStore(tmp_path, grid, ROW_EVERY))
    with caplog.at_level(logging.WARNING, logger="planning.fieldstore"):
        assert reads(again, grid, gs) == expected
    assert (again.computed, again.loaded, again.store.rejected) == (1, 2, 1)
    assert str(victim) in caplog.text and "computing the field again" in caplog.text
    store.decode(victim.read_bytes(), gs[1])  # written over with the computed field


def test_a_file_of_another_cell_size_is_never_read(tmp_path):
    a, b = yard(2), yard(2, cell_m=0.5)
    g = goals(a, 1)[0]
    DistanceCache(a, store=FieldStore(tmp_path, a, ROW_EVERY)).value(g, g)
    sb = FieldStore(tmp_path, b, ROW_EVERY)
    assert sb.folder != FieldStore(tmp_path, a, ROW_EVERY).folder
    sb.folder.mkdir(parents=True)
    FieldStore(tmp_path, a, ROW_EVERY).path(g).rename(sb.path(g))  # even under its name
    cache = DistanceCache(b, store=sb)
    assert reads(cache, b, [g]) == reads(DistanceCache(b), b, [g])
    assert (cache.loaded, sb.rejected) == (0, 1)


def test_the_map_key_names_what_a_field_depends_on(monkeypatch):
    grid = yard(3)
    key = fieldstore.map_key(grid, ROW_EVERY)
    blocked = grid.passable.copy()
    blocked[np.argwhere(grid.passable)[5][0], np.argwhere(grid.passable)[5][1]] = False
    assert fieldstore.map_key(OccupancyGrid(blocked), ROW_EVERY) != key
    assert fieldstore.map_key(yard(3, cell_m=2.0), ROW_EVERY) != key
    assert fieldstore.map_key(grid, ROW_EVERY * 2) != key
    assert fieldstore.map_key(yard(3), ROW_EVERY) == key  # content, not identity
    monkeypatch.setattr(kernels, "CODES_VERSION", kernels.CODES_VERSION + 1)
    assert fieldstore.map_key(grid, ROW_EVERY) != key


def test_a_cache_refuses_a_store_of_another_grid(tmp_path):
    with pytest.raises(ValueError, match="another grid"):
        DistanceCache(yard(4), store=FieldStore(tmp_path, yard(5), ROW_EVERY))


def test_an_unwritable_store_warns_once_and_the_cache_computes(tmp_path, caplog):
    root = tmp_path / "a-file"
    root.write_text("not a directory")
    grid = yard(6)
    gs = goals(grid, 3)
    cache = DistanceCache(grid, store=FieldStore(root, grid, ROW_EVERY))
    with caplog.at_level(logging.WARNING, logger="planning.fieldstore"):
        assert reads(cache, grid, gs) == reads(DistanceCache(grid), grid, gs)
    assert not cache.store.enabled and cache.computed == 3
    assert caplog.text.count("cannot write") == 1


def test_a_failed_write_leaves_no_file(tmp_path, monkeypatch):
    grid = yard(7)
    g = goals(grid, 1)[0]
    store = FieldStore(tmp_path, grid, ROW_EVERY)

    def fail(src, dst):
        raise OSError("disk full")

    monkeypatch.setattr(fieldstore.os, "replace", fail)
    DistanceCache(grid, store=store).value(g, g)
    assert not store.enabled and list(store.folder.iterdir()) == []


def test_the_store_keeps_within_its_budget(tmp_path):
    grid = yard(8)
    gs = goals(grid, 10)
    one = len(FieldStore(tmp_path, grid, ROW_EVERY).encode(gs[0], *_kept(grid, gs[0])))
    store = FieldStore(tmp_path, grid, ROW_EVERY, budget_bytes=4 * one)
    cache = DistanceCache(grid, store=store)
    for g in gs:
        cache.value(g, g)
        os.utime(store.path(g), (len(os.listdir(store.folder)),) * 2)  # a clear age order
    kept = sorted(store.folder.iterdir())
    assert sum(p.stat().st_size for p in kept) <= 4 * one
    assert store.path(gs[-1]) in kept and store.path(gs[0]) not in kept
    assert store.saved == 10


def test_the_budget_touches_only_the_stores_own_files(tmp_path):
    grid = yard(10)
    gs = goals(grid, 4)
    mine = tmp_path / "notes"
    mine.mkdir()
    (mine / "a.gwf").write_bytes(b"x" * 10_000)
    (mine / ".tmp-old").write_bytes(b"x")
    os.utime(mine / ".tmp-old", (0, 0))
    (tmp_path / "top.gwf").write_bytes(b"x" * 10_000)
    store = FieldStore(tmp_path, grid, ROW_EVERY, budget_bytes=1)
    cache = DistanceCache(grid, store=store)
    for g in gs:
        cache.value(g, g)
    assert sorted(p.name for p in mine.iterdir()) == [".tmp-old", "a.gwf"]
    assert (tmp_path / "top.gwf").exists()
    assert reads(cache, grid, gs) == reads(DistanceCache(grid), grid, gs)


def _kept(grid: OccupancyGrid, g: tuple[int, int]) -> tuple[np.ndarray, np.ndarray]:
    cache = DistanceCache(grid)
    cache.value(g, g)
    return cache._fields[g], cache._rows[g]


def test_the_store_dir_comes_from_the_environment(tmp_path, monkeypatch):
    monkeypatch.setenv("GASTWIN_FIELD_STORE", str(tmp_path / "mine"))
    assert default_store_dir() == tmp_path / "mine"
    for off in ("off", "OFF", "none", "0"):
        monkeypatch.setenv("GASTWIN_FIELD_STORE", off)
        assert default_store_dir() is None
    monkeypatch.delenv("GASTWIN_FIELD_STORE")
    monkeypatch.setenv("XDG_CACHE_HOME", str(tmp_path / "xdg"))
    assert default_store_dir() == tmp_path / "xdg" / "gastwin" / "fields"
    monkeypatch.delenv("XDG_CACHE_HOME")
    monkeypatch.setenv("HOME", str(tmp_path / "home"))
    assert default_store_dir() == tmp_path / "home" / ".cache" / "gastwin" / "fields"

    def homeless(cls):
        raise RuntimeError("no home")

    monkeypatch.setattr(Path, "home", classmethod(homeless))
    assert default_store_dir() is None


def test_the_default_store_is_for_large_grids_only(tmp_path, monkeypatch):
    monkeypatch.setenv("GASTWIN_FIELD_STORE", str(tmp_path))
    assert default_store(yard(9), ROW_EVERY) is None  # 1,600 cells
    big = OccupancyGrid(np.ones((256, 256), dtype=bool))
    store = default_store(big, ROW_EVERY)
    assert store is not None and store.root == tmp_path
    assert store.budget_bytes == fieldstore.DEFAULT_STORE_MIB * 1024 * 1024
    monkeypatch.setenv("GASTWIN_FIELD_STORE_MIB", "2.5")
    assert default_store(big, ROW_EVERY).budget_bytes == int(2.5 * 1024 * 1024)
    monkeypatch.setenv("GASTWIN_FIELD_STORE_MIB", "lots")
    with pytest.raises(ValueError, match="GASTWIN_FIELD_STORE_MIB"):
        default_store(big, ROW_EVERY)
    monkeypatch.setenv("GASTWIN_FIELD_STORE", "off")
    assert default_store(big, ROW_EVERY) is None


def test_the_test_suite_never_stores_in_the_home_directory():
    root = default_store_dir()
    assert root is not None and Path.home() not in root.resolve().parents
