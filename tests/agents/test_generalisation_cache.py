"""The cache of ``generalisation``: a record is reused while the modules its run loaded are
unchanged (not while the whole tree is), and a learned allocator is keyed by its file."""

from __future__ import annotations

import importlib.util
import json
import sys
from pathlib import Path

import pytest

from agents.experiments import keys
from agents.experiments.__main__ import main
from agents.experiments.cache import Cache
from agents.experiments.generalisation import CONDITIONS, plan
from agents.experiments.keys import SourceCheck, file_sha256, loaded_sources


def _package(root: Path) -> None:
    (root / "tools").mkdir()
    (root / "tools" / "probe_used.py").write_text("X = 1\n")
    (root / "tools" / "probe_unused.py").write_text("Y = 1\n")


def test_a_record_lists_the_modules_loaded_and_only_those(tmp_path):
    _package(tmp_path)
    name = "gastwin_probe_used_module"
    spec = importlib.util.spec_from_file_location(name, tmp_path / "tools" / "probe_used.py")
    assert spec is not None and spec.loader is not None
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    sys.modules[name] = module
    try:
        listed = loaded_sources(tmp_path)
    finally:
        del sys.modules[name]
    assert listed == {"tools/probe_used.py": file_sha256(tmp_path / "tools" / "probe_used.py")}


def test_a_record_survives_a_change_to_a_module_it_did_not_load(tmp_path):
    _package(tmp_path)
    used = tmp_path / "tools" / "probe_used.py"
    record = {"modules": {"tools/probe_used.py": file_sha256(used)}}
    assert SourceCheck(tmp_path)(record)
    (tmp_path / "tools" / "probe_unused.py").write_text("Y = 2\n")
    assert SourceCheck(tmp_path)(record)  # another module changed: still current
    used.write_text("X = 2\n")
    assert not SourceCheck(tmp_path)(record)  # its own module changed: not current
    used.unlink()
    assert not SourceCheck(tmp_path)(record)  # gone (or renamed): not current
    assert not SourceCheck(tmp_path)({})  # a record of the old format: not current
    assert not SourceCheck(tmp_path)({"modules": {}})


def test_an_old_format_record_is_a_miss_not_a_crash(tmp_path):
    cache = Cache(tmp_path, ("metrics",), valid=SourceCheck())
    cache.put("k", {"key": "k", "metrics": {"completion_pct": 90.0}})  # no "modules"
    assert cache.get("k") is None
    assert cache.stale == {"k"} and cache.path("k").is_file()


def _small(tmp_path: Path) -> list[str]:
    return [
        "generalisation",
        "--conditions", "gas_station_heavy T=100",
        "--allocators", "nearest",
        "--seeds", "94001",
        "--out", str(tmp_path / "runs"),
        "--report", str(tmp_path / "g.md"),
        "--no-progress",
    ]  # fmt: skip


def test_a_cached_run_is_refused_only_after_a_change_to_what_it_loaded(
    tmp_path, capsys, monkeypatch
):
    argv = _small(tmp_path)
    assert main(argv) == 0
    assert "1 computed, 0 from the cache" in capsys.readouterr().out
    (entry,) = (tmp_path / "runs" / "cache").glob("*.json")
    listed = json.loads(entry.read_text())["modules"]
    assert "agents/experiments/timed.py" in listed and "desim/sim.py" in listed
    root = Path(keys.__file__).resolve().parents[2]
    unloaded = next(
        p.relative_to(root).as_posix()
        for p in sorted((root / "agents").rglob("*.py"))
        if p.relative_to(root).as_posix() not in listed
    )
    real = keys.file_sha256

    def changed(target: str):
        def sha(path):
            return "0" * 64 if Path(path).resolve() == root / target else real(path)

        return sha

    monkeypatch.setattr(keys, "file_sha256", changed(unloaded))
    assert main(argv) == 0
    assert "0 computed, 1 from the cache" in capsys.readouterr().out
    monkeypatch.setattr(keys, "file_sha256", changed("desim/sim.py"))
    assert main([*argv, "--report-only"]) == 0
    assert "0 of 1 runs in the cache" in capsys.readouterr().out
    assert main(argv) == 0
    out = capsys.readouterr().out
    assert "1 computed, 0 from the cache (1 cached by other code, run again)" in out
    (tmp_path / "g.md").read_text().index("unchanged")  # the report says how it checks


def test_progress_goes_to_a_log_file(tmp_path, capsys):
    assert main(_small(tmp_path)) == 0
    lines = (tmp_path / "runs" / "progress.log").read_text().splitlines()
    assert len(lines) == 1
    assert "1/1 gas_station_heavy T=100 | nearest | 94001 | completion " in lines[0]


def _cond(label: str):
    return next(c for c in CONDITIONS if c.label == label)


def test_a_registered_learned_allocator_and_its_checkpoint_file_are_one_run():
    from agents.shipped import shipped_checkpoint

    general = shipped_checkpoint("dtppo", "gas_station_heavy")  # the generalist is preferred
    assert general.name == "dtppo-general.pt"
    conds = [_cond("gas_station_heavy T=100"), _cond("pathfinding_heavy T=100")]
    jobs = plan(conds, ["dtppo"], {"gen": general}, [1, 2])
    key = {(j.condition.label, j.allocator, j.seed): j.key for j in jobs}
    for seed in (1, 2):
        assert (
            key[("gas_station_heavy T=100", "dtppo", seed)]
            == key[("gas_station_heavy T=100", "gen", seed)]
        )
        # pathfinding_heavy's dtppo loads its own file: another run
        assert (
            key[("pathfinding_heavy T=100", "dtppo", seed)]
            != key[("pathfinding_heavy T=100", "gen", seed)]
        )


def test_seed_counts_per_allocator_and_the_job_order():
    conds = [_cond("gas_station_heavy T=100"), _cond("pathfinding_heavy T=100")]
    seeds = [1, 2, 3, 4]
    jobs = plan(conds, ["oracle", "routing", "nearest"], {}, seeds, {"oracle": 1, "routing": 3})
    count = {a: sum(j.allocator == a for j in jobs) for a in ("nearest", "routing", "oracle")}
    assert count == {"nearest": 2 * 4, "routing": 2 * 3, "oracle": 2 * 1}
    assert {j.seed for j in jobs if j.allocator == "routing"} == {1, 2, 3}
    order = [j.allocator for j in jobs]
    # the cheap first, the oracle last; each seed over every condition before the next
    assert order == ["nearest"] * 8 + ["routing"] * 6 + ["oracle"] * 2
    assert [j.seed for j in jobs[:4]] == [1, 1, 2, 2]


@pytest.mark.parametrize("bad", ["oracle", "oracle=0", "oracle=x", "nosuch=2", "=2"])
def test_bad_seeds_for_is_one_error_line(tmp_path, capsys, bad):
    argv = ["generalisation", "--seeds-for", bad, "--out", str(tmp_path)]
    assert main(argv) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and err[0].startswith("error: --seeds-for"), err


def test_the_default_allocator_benchmark_refuses_a_run_of_other_code(tmp_path, monkeypatch):
    """benchmarks/default_allocator.py shares these keys (package version, no code digest):
    it must check the modules a record lists too, or it reports results of older code."""
    root = Path(keys.__file__).resolve().parents[2]
    spec = importlib.util.spec_from_file_location(
        "default_allocator_bench", root / "benchmarks" / "default_allocator.py"
    )
    assert spec is not None and spec.loader is not None
    bench = importlib.util.module_from_spec(spec)
    monkeypatch.syspath_prepend(str(root / "benchmarks"))
    spec.loader.exec_module(bench)
    argv = [
        "--seeds", "94001", "--allocators", "nearest",
        "--conditions", "gas_station T=100",
        "--out", str(tmp_path / "runs"), "--report", str(tmp_path / "d.md"),
    ]  # fmt: skip
    assert bench.main(argv) == 0
    row = next(
        ln for ln in (tmp_path / "d.md").read_text().splitlines() if "gas_station T=100" in ln
    )
    assert "—" not in row.split("|")[2]  # nearest's cell is filled
    real = keys.file_sha256
    monkeypatch.setattr(
        keys,
        "file_sha256",
        lambda p: "0" * 64 if Path(p).resolve() == root / "desim" / "sim.py" else real(p),
    )
    assert bench.main([*argv, "--report-only"]) == 0
    row = next(
        ln for ln in (tmp_path / "d.md").read_text().splitlines() if "gas_station T=100" in ln
    )
    assert row.split("|")[2].strip() == "—"  # the stale run is not reported
