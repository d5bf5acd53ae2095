"""``python -m agents.experiments`` (issue #8): the sweep, its cache, its executors, its report,
the claim checker on hand-made rows, and its command-line errors."""

from __future__ import annotations

import csv
import importlib.util
import os
import subprocess
import sys
from pathlib import Path

import pytest

from agents.experiments.__main__ import main
from agents.experiments.claims import check_claims
from agents.experiments.executors import InlineExecutor, LocalExecutor
from agents.experiments.keys import eval_key, software_version
from agents.experiments.render import report_markdown
from agents.experiments.results import (
    HEAD_COLUMNS,
    ResultRow,
    load_paper,
    load_results,
    read_results,
    write_results_csv,
)
from agents.experiments.runner import planned_keys, run_sweep
from agents.experiments.spec import PAPER_METRICS, Options, plan_entries
from desim.scenario import load_scenario, with_overrides

ROOT = Path(__file__).parents[1]
QUICK_ALLOCATORS = "random,greedy,pso"
PNG_MAGIC = b"\x89PNG\r\n\x1a\n"


def _quick_tiny(out: Path, *extra: str) -> list[str]:
    return [
        "all",
        "--quick",
        "--scenario",
        "tiny",
        "--allocators",
        QUICK_ALLOCATORS,
        "--out",
        str(out),
        "--workers",
        "2",
        "--no-progress",
        "--regime",
        "default",
        *extra,
    ]


# ----------------------------------------------------------------------------- the sweep
def test_quick_sweep_on_tiny_writes_every_output(tmp_path, capsys):
    out = tmp_path / "exp"
    assert main(_quick_tiny(out)) == 0
    printed = capsys.readouterr().out
    options = Options(
        quick=True,
        scenario="tiny",
        regime="default",
        allocators=tuple(QUICK_ALLOCATORS.split(",")),
        seeds=(100, 101),
    )
    entries = plan_entries(options)
    rows = read_results(out / "results.csv")
    assert len(rows) == len(entries)  # one row per (experiment, setting, allocator, seed)
    columns = list(rows[0])
    assert columns[: len(HEAD_COLUMNS)] == list(HEAD_COLUMNS)
    assert columns[len(HEAD_COLUMNS) : len(HEAD_COLUMNS) + 5] == list(PAPER_METRICS)
    assert {"emergent_on_time_pct", "mean_backlog", "completion_pct_by_priority_1"} <= set(columns)
    assert columns[-2:] == ["gastwin_version", "key"]
    assert {r["experiment"] for r in rows} == {"table3", "table4", "table5", "fig8", "fig9"}
    assert {r["seed"] for r in rows} == {"100", "101"}
    assert {r["gastwin_version"] for r in rows} == {software_version()}
    assert all(0.0 <= float(r["completion_pct"]) <= 100.0 for r in rows)
    assert sorted({r["rate"] for r in rows if r["experiment"] == "fig8"}) == ["0.1", "0.3", "0.5"]
    assert sorted({int(r["robots"]) for r in rows if r["experiment"] == "fig9"}) == [2, 4, 6]
    # shared jobs (table4 T = 60, table5, fig8 chi = 0.5 and fig9 M = 2 are one setting) run once
    unique = {r["key"] for r in rows}
    assert len(unique) < len(rows)
    assert (
        f"{len(unique)} distinct evaluation runs, {len(unique)} computed, 0 from the cache"
        in printed
    )
    assert len(list((out / "cache").glob("*.json"))) == len(unique)
    for name in ("table3", "table4", "table5"):
        text = (out / f"{name}.md").read_text()
        assert "± " in text and "| n |" in text and "| PSO (pso) |" in text
    for name in ("fig8", "fig9"):
        assert (out / f"{name}.png").read_bytes()[:8] == PNG_MAGIC
        assert "completion rate" in (out / f"{name}.md").read_text()
    report = (out / "REPORT.md").read_text()
    assert "## Claims" in report and "+1.92" in report and "+5.89" in report
    assert "not run" in report  # no learned allocator in this reduced sweep
    assert "Kendall tau" in report and "fig8.png" in report
    # rows are sorted deterministically: the same bytes on a rerun from the cache
    first = (out / "results.csv").read_bytes()
    assert main(_quick_tiny(out)) == 0
    assert "0 computed" in capsys.readouterr().out
    assert (out / "results.csv").read_bytes() == first


def test_an_interrupted_sweep_resumes_without_recomputing(tmp_path):
    options = Options(
        experiments=("table5", "fig9"),
        quick=True,
        scenario="tiny",
        regime="default",
        allocators=("random", "greedy"),
        seeds=(100, 101),
    )
    out = tmp_path / "exp"

    class Interrupted(InlineExecutor):
        """Stops the sweep after three finished jobs, as Ctrl-C would."""

        def run(self, payloads):
            for i, done in enumerate(super().run(payloads)):
                if i == 3:
                    raise KeyboardInterrupt
                yield done

    with pytest.raises(KeyboardInterrupt):
        run_sweep(options, out, Interrupted(), progress=False)
    assert len(list((out / "cache").glob("*.json"))) == 3
    resumed = run_sweep(options, out, InlineExecutor(), progress=False)
    assert resumed.cached == 3 and resumed.computed == resumed.unique - 3
    write_results_csv(resumed.rows, out / "results.csv")
    # one entry deleted, one corrupted: exactly those two are recomputed, the second warned about
    entries = sorted((out / "cache").glob("*.json"))
    entries[0].unlink()
    entries[1].write_text('{"key": "trunc')
    warnings: list[str] = []
    again = run_sweep(options, out, InlineExecutor(), progress=False, warn=warnings.append)
    assert again.computed == 2 and again.cached == again.unique - 2
    assert len(warnings) == 1 and "corrupt cache entry" in warnings[0]
    write_results_csv(again.rows, out / "again.csv")
    assert (out / "again.csv").read_bytes() == (out / "results.csv").read_bytes()
    assert not list((out / "cache").glob("*.tmp"))


def test_the_local_pool_gives_the_inline_results(tmp_path):
    options = Options(
        experiments=("table5",),
        quick=True,
        scenario="tiny",
        regime="default",
        allocators=("random", "ly"),
        seeds=(7,),
    )
    inline = run_sweep(options, tmp_path / "a", InlineExecutor(), progress=False)
    with LocalExecutor(2) as pool:
        local = run_sweep(options, tmp_path / "b", pool, progress=False)
    write_results_csv(inline.rows, tmp_path / "a.csv")
    write_results_csv(local.rows, tmp_path / "b.csv")
    assert (tmp_path / "a.csv").read_bytes() == (tmp_path / "b.csv").read_bytes()


@pytest.mark.slow
def test_local_and_ray_executors_write_the_same_csv(tmp_path):
    if importlib.util.find_spec("ray") is None:
        if os.environ.get("CI"):
            pytest.fail("ray must be installed in CI (it is in the dev extra)")
        pytest.skip("ray is not installed (pip install 'gastwin[ray]')")
    common = ["table5", "--quick", "--scenario", "tiny", "--allocators", "random,greedy"]
    common += ["--regime", "default"]
    common += ["--seeds", "1", "--workers", "2", "--no-progress"]
    outs = {}
    for executor in ("local", "ray"):
        out = tmp_path / executor
        done = subprocess.run(
            [sys.executable, "-m", "agents.experiments", *common, "--executor", executor]
            + ["--out", str(out)],
            cwd=ROOT,
            capture_output=True,
            text=True,
            timeout=600,
        )
        assert done.returncode == 0, done.stderr[-2000:]
        assert "2 distinct evaluation runs, 2 computed" in done.stdout
        outs[executor] = out
    csv_bytes = [(o / "results.csv").read_bytes() for o in outs.values()]
    assert csv_bytes[0] == csv_bytes[1]
    report = [(o / "REPORT.md").read_bytes() for o in outs.values()]
    assert report[0] == report[1]


def test_retrain_trains_per_setting_and_evaluates_each_checkpoint(tmp_path, capsys):
    out = tmp_path / "exp"
    args = ["table5", "--quick", "--scenario", "tiny", "--allocators", "random,dtppo"]
    args += ["--regime", "default"]
    args += ["--retrain", "--train-seeds", "2", "--total-steps", "512", "--seeds", "2"]
    args += ["--out", str(out), "--workers", "2", "--no-progress"]
    assert main(args) == 0
    assert "training: 2 trained, 0 from the cache" in capsys.readouterr().out
    rows = read_results(out / "results.csv")
    learned = [r for r in rows if r["allocator"] == "dtppo"]
    assert sorted((r["train_seed"], r["seed"]) for r in learned) == [
        ("1", "100"),
        ("1", "101"),
        ("2", "100"),
        ("2", "101"),
    ]
    assert all((out / r["checkpoint"]).is_file() for r in learned)
    assert len({r["checkpoint"] for r in learned}) == 2
    assert all(
        r["train_seed"] == "" and r["checkpoint"] == "" for r in rows if r["allocator"] == "random"
    )
    assert "4 (2x2)" in (out / "table5.md").read_text()
    assert main(args) == 0  # a rerun neither trains nor evaluates again
    printed = capsys.readouterr().out
    assert "training: 0 trained, 2 from the cache" in printed and "0 computed" in printed


def test_keys_follow_content_not_install_location(tmp_path):
    scenario = with_overrides(load_scenario("tiny"), **{"horizon.horizon_slots": 30})
    key = eval_key(scenario, "greedy", None, 5, "1.0")
    assert key == eval_key(scenario, "greedy", None, 5, "1.0")
    assert key != eval_key(scenario, "greedy", None, 6, "1.0")
    assert key != eval_key(scenario, "random", None, 5, "1.0")
    assert key != eval_key(scenario, "greedy", "ab" * 32, 5, "1.0")
    assert key != eval_key(scenario, "greedy", None, 5, "1.1")
    assert key != eval_key(load_scenario("tiny"), "greedy", None, 5, "1.0")
    assert key == eval_key(scenario, "greedy", None, 5, "1.0", {})  # no parameters: same key
    with_k = eval_key(scenario, "lookahead", None, 5, "1.0", {"k": 2})
    assert with_k != eval_key(scenario, "lookahead", None, 5, "1.0", {"k": 3})
    # the same scenario and layout copied elsewhere (another base_dir, another file name)
    shipped = ROOT / "desim" / "data"
    text = (shipped / "scenarios" / "tiny.toml").read_text()
    (tmp_path / "yard.txt").write_text((shipped / "layouts" / "tiny.txt").read_text())
    (tmp_path / "copy.toml").write_text(text.replace('"tiny.txt"', '"yard.txt"'))
    copy = with_overrides(
        load_scenario(str(tmp_path / "copy.toml")), **{"horizon.horizon_slots": 30}
    )
    assert copy.base_dir != scenario.base_dir and copy.station.layout == "yard.txt"
    assert eval_key(copy, "greedy", None, 5, "1.0") == key
    # ... and a changed layout is another key
    (tmp_path / "yard.txt").write_text((tmp_path / "yard.txt").read_text() + "\n")
    assert eval_key(copy, "greedy", None, 5, "1.0") != key


# ----------------------------------------------------------------------------- claims
def _rows(experiment: str, allocator: str, values: list[float], **setting: object) -> list[dict]:
    base = {"scenario": "gas_station", "horizon_slots": 300, "rate": 0.3, "robots": 4}
    base.update(setting)
    return [
        {"experiment": experiment, "allocator": allocator, "seed": 100 + i, "train_seed": "",
         "completion_pct": v, **base}
        for i, v in enumerate(values)
    ]  # fmt: skip


def _through_csv(rows: list[dict], path: Path) -> list[ResultRow]:
    columns = sorted({c for r in rows for c in r})
    with open(path, "w", newline="") as fh:
        writer = csv.DictWriter(fh, columns)
        writer.writeheader()
        writer.writerows(rows)
    return load_results(path)


def test_claim_checker_reads_a_hand_made_csv(tmp_path):
    ddqn = [90.0, 91.0, 92.5, 89.0, 90.5]
    offsets = [2.0, 2.4, 1.6, 2.2, 1.8]  # paired gaps: mean 2.0, small spread
    rows = _rows("table4", "ddqn", ddqn) + _rows(
        "table4", "dtppo", [d + o for d, o in zip(ddqn, offsets, strict=True)]
    )
    # a shorter horizon where DDQN is ahead: claim 1a looks at the longest horizon only
    rows += _rows("table4", "ddqn", [95.0] * 5, horizon_slots=100)
    rows += _rows("table4", "dtppo", [80.0, 81.0, 79.0, 80.5, 80.0], horizon_slots=100)
    # table5: Ly+DTPPO below DTPPO-no-Ly on every seed
    rows += _rows("table5", "dtppo-noly", [95.0, 96.0, 94.0, 95.5, 95.0])
    rows += _rows("table5", "dtppo", [90.0, 90.5, 89.0, 91.0, 90.0])
    # table3: a gap whose CI straddles 0
    rows += _rows("table3", "dtppo", [90.0, 95.0, 85.0], scenario="pathfinding")
    rows += _rows("table3", "ddqn", [92.0, 88.0, 90.0], scenario="pathfinding")
    claims = {
        c.number: c for c in check_claims(_through_csv(rows, tmp_path / "r.csv"), load_paper())
    }

    c1 = claims["1a"]
    assert c1.verdict == "supported"
    assert c1.gap is not None and c1.gap.mean == pytest.approx(2.0)
    assert c1.gap.method == "paired by seed" and c1.gap.n == 5
    assert c1.gap.half == pytest.approx(2.776445 * 0.31622777 / 5**0.5, rel=1e-4)
    assert c1.paper_gap == pytest.approx(1.92) and "T = 300" in c1.where
    assert any("is inside our 95% CI" in d for d in c1.details)

    c2 = claims["2"]
    assert c2.verdict == "not supported" and c2.gap.mean == pytest.approx(-5.0)
    assert c2.paper_gap == pytest.approx(5.89)
    assert claims["1b"].verdict == "inconclusive" and claims["1b"].paper_gap == pytest.approx(1.94)
    assert claims["3"].verdict == "not run" and claims["4"].verdict == "not run"


def test_claim_checker_robustness_and_welch(tmp_path):
    rows = []
    for rate, (dt, pso) in {0.1: (99.0, 98.0), 0.3: (95.0, 95.0), 0.5: (90.0, 80.0)}.items():
        rows += _rows("fig8", "dtppo", [dt, dt + 1, dt - 1], rate=rate)
        rows += _rows("fig8", "pso", [pso, pso + 0.5, pso - 0.5], rate=rate)
    for robots, (dt, ga) in {2: (70.0, 80.0), 6: (99.0, 99.0)}.items():
        rows += _rows("fig9", "dtppo", [dt, dt + 1, dt - 1], robots=robots)
        rows += _rows("fig9", "ga", [ga, ga + 1, ga - 1], robots=robots)
    # seeds that do not match: Welch's difference instead of a paired one
    rows += _rows("table5", "dtppo", [94.0, 95.0, 96.0])
    rows += [
        dict(r, seed=r["seed"] + 50) for r in _rows("table5", "dtppo-noly", [88.0, 89.0, 87.0])
    ]
    claims = {
        c.number: c for c in check_claims(_through_csv(rows, tmp_path / "r.csv"), load_paper())
    }
    fig8 = claims["3"]
    # the worst point, chi = 0.3: gap 0.00 [-1.24, +1.24] on 3 seeds; its lower end does not
    # clear the -1 point margin, so non-inferiority is not shown
    assert fig8.verdict == "inconclusive"
    assert fig8.gap.mean == pytest.approx(0.0) and fig8.gap.low < -1.0
    assert fig8.indicative and "indicative only" in fig8.verdict_text()
    assert any("drops less" in d for d in fig8.details)
    assert any("pso: 18.00" in d for d in fig8.details)  # pso's drop from chi 0.1 to 0.5
    fig9 = claims["4"]
    assert fig9.verdict == "not supported" and fig9.gap.mean == pytest.approx(-10.0)
    c2 = claims["2"]
    assert (
        c2.gap.method == "Welch" and c2.gap.mean == pytest.approx(7.0) and c2.verdict == "supported"
    )


# ----------------------------------------------------------------------------- errors
def test_workers_0_runs_the_jobs_in_this_process_with_the_pools_bytes(tmp_path):
    """Issue 26, one --workers rule: 0 is "in this process", as in agents.train/evaluate."""
    runs = {}
    for workers in ("0", "2"):
        out = tmp_path / f"w{workers}"
        argv = _quick_tiny(out)
        argv[0] = "table5"
        argv[argv.index("--workers") + 1] = workers
        assert main(argv) == 0
        runs[workers] = (out / "results.csv").read_bytes()
    assert runs["0"] == runs["2"]


@pytest.mark.parametrize(
    ("args", "names"),
    [
        (["table7"], "experiment 'table7'"),
        (["table5", "--seeds", "abc"], "--seeds"),
        (["table5", "--seeds", "0"], "--seeds"),
        (["table5", "--allocators", "greedy,nosuch"], "--allocators: allocator 'nosuch'"),
        (["table5", "--workers", "-1"], "--workers"),
        (["table5", "--scenario", "nosuch"], "--scenario"),
        (["table5", "--executor", "dask"], "--executor"),
        (["table5", "--ray-address", "x:1"], "--ray-address"),
    ],
)
def test_bad_input_exits_2_with_one_line(args, names, tmp_path, capsys):
    with pytest.raises(SystemExit) as stop:
        raise SystemExit(main([*args, "--out", str(tmp_path / "o"), "--no-progress"]))
    assert stop.value.code == 2
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1 and err.startswith("error: ") and names in err


def test_ray_missing_is_an_error_naming_the_option(tmp_path, capsys, monkeypatch):
    real = importlib.util.find_spec
    monkeypatch.setattr(
        importlib.util, "find_spec", lambda name, *a: None if name == "ray" else real(name, *a)
    )
    assert main(["table5", "--executor", "ray", "--out", str(tmp_path)]) == 2
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1 and err.startswith(
        "error: --executor ray: ray is not installed"
    )


def test_a_learned_allocator_that_does_not_fit_is_an_error(tmp_path, capsys):
    # dqn has no generalist: on tiny it falls back to dqn-gas_station.pt, made for another
    # observation size (dtppo runs its generalist there, agents.shipped)
    code = main(["table5", "--quick", "--scenario", "tiny", "--allocators", "dqn", "--seeds", "1"]
                + ["--out", str(tmp_path), "--no-progress", "--workers", "1"])  # fmt: skip
    assert code == 2
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1 and "allocator 'dqn' on scenario 'tiny'" in err


def test_the_module_runs_as_a_command():
    done = subprocess.run(
        [sys.executable, "-m", "agents.experiments", "nosuch"],
        cwd=ROOT,
        capture_output=True,
        text=True,
        timeout=120,
    )
    assert done.returncode == 2 and done.stderr.startswith("error: experiment 'nosuch'")


def test_jobs_shared_by_experiments_have_one_key():
    """Table 4 at T = 300, Table 5, Fig. 8 at chi = 0.3 and Fig. 9 at M = 4 are one setting."""
    planned = planned_keys(Options(seeds=(100, 101), regime="default"))
    key = {}
    for entry, k in planned:
        s = entry.setting
        key[(entry.experiment, s.horizon_slots, s.rate, s.robots, entry.allocator, entry.seed)] = k
    for allocator in ("random", "dtppo"):
        same = {
            key[("table4", 300, None, None, allocator, 100)],
            key[("table5", 300, None, None, allocator, 100)],
            key[("fig8", None, 0.3, None, allocator, 100)],
            key[("fig9", None, None, 4, allocator, 100)],
        }
        assert len(same) == 1
    assert (
        key[("table4", 300, None, None, "random", 100)]
        != key[("table4", 200, None, None, "random", 100)]
    )
    assert len({k for _, k in planned}) < len(planned)


def test_the_software_version_carries_a_digest_of_the_code():
    from agents.experiments.keys import code_digest

    digest = code_digest()
    assert len(digest) == 12 and set(digest) <= set("0123456789abcdef")
    assert software_version().endswith(f"+code.{digest}")


def test_the_heavy_regime_is_the_headline_and_the_default_regime_the_sanity_case():
    from agents.experiments.spec import Options, experiment_spec

    heavy = Options()
    assert heavy.regime == "heavy"
    t3 = experiment_spec("table3", heavy)
    t4 = experiment_spec("table4", heavy)
    f8 = experiment_spec("fig8", heavy)
    assert {s.scenario for s in t3.settings} == {"pathfinding_heavy"}
    assert {s.scenario for s in t4.settings} == {"gas_station_heavy"}
    assert [s.rate for s in f8.settings] == [1.2, 1.5, 1.8, 2.1, 2.4]
    assert {"nearest", "dtppo-lookahead"} <= set(t4.allocators)
    assert "lookahead" not in t4.allocators  # greedy's look-ahead: too costly for every row
    default = Options(regime="default")
    assert {s.scenario for s in experiment_spec("table4", default).settings} == {"gas_station"}
    assert "nearest" not in experiment_spec("table4", default).allocators
    assert [s.rate for s in experiment_spec("fig8", default).settings] == [0.1, 0.2, 0.3, 0.4, 0.5]


def test_retrain_in_the_heavy_regime_is_refused_with_the_option_named(capsys):
    assert main(["table5", "--retrain"]) == 2
    assert "--retrain" in capsys.readouterr().err


def test_robustness_is_non_inferiority_and_a_wide_interval_supports_nothing(tmp_path):
    # issue #16's case, from `--quick`: 2 seeds, gap -4.17 [-57.11, +48.78]; the old rule
    # ("no baseline significantly above") called it supported
    rows = _rows("fig8", "pso", [90.0, 92.0], rate=0.3)
    rows += _rows("fig8", "dtppo", [90.0 - 8.3349, 92.0 - 0.0011], rate=0.3)
    claim = check_claims(_through_csv(rows, tmp_path / "r.csv"), load_paper())[3]
    assert claim.ours() == "-4.17 [-57.11, +48.78] (paired by seed, n = 2)"
    assert claim.verdict == "inconclusive"
    assert claim.verdict_text() == "inconclusive (indicative only: 2 < 5 seeds)"
    report = report_markdown(
        _through_csv(rows, tmp_path / "r.csv"), load_paper(), [claim], "python -m x"
    )
    assert "**inconclusive (indicative only: 2 < 5 seeds)**" in report
    assert "**supported" not in report


@pytest.mark.parametrize(
    ("offsets", "margin", "verdict"),
    [
        ([-0.2, 0.1, -0.1, 0.2, 0.0, -0.3], -1.0, "supported"),  # CI about [-0.25, +0.17]
        ([-0.2, 0.1, -0.1, 0.2, 0.0, -0.3], -0.1, "inconclusive"),  # a stricter margin
        ([-3.0, -2.5, -3.5, -2.8, -3.2, -3.0], -1.0, "not supported"),  # wholly below -1
        ([-1.5, 0.5, -2.0, 1.0, -0.5, 0.0], -1.0, "inconclusive"),  # straddles the margin
    ],
)
def test_robustness_verdict_against_the_margin(tmp_path, offsets, margin, verdict):
    base = [90.0, 91.0, 89.5, 92.0, 90.5, 91.5]
    rows = []
    for rate in (0.1, 0.5):
        rows += _rows("fig8", "ga", base, rate=rate)
        rows += _rows(
            "fig8", "dtppo", [b + o for b, o in zip(base, offsets, strict=True)], rate=rate
        )
    claims = check_claims(_through_csv(rows, tmp_path / "r.csv"), load_paper(), margin=margin)
    claim = claims[3]
    assert claim.verdict == verdict
    assert not claim.indicative and claim.seeds == 6
    assert f"{margin:+g} point" in claim.statement


def test_robustness_is_judged_against_every_allocator_and_names_the_strongest(tmp_path):
    # issue 24: nearest above dtppo by 3 points at rate 0.5, the paper's baseline below it:
    # judged against the paper's baselines only this was "supported"
    base = [90.0, 91.0, 89.5, 92.0, 90.5, 91.5]
    noise = [0.1, -0.1, 0.2, -0.2, 0.0, 0.1]
    rows = []
    for rate, lead in ((0.1, 0.0), (0.5, 3.0)):
        rows += _rows("fig8", "dtppo", base, rate=rate)
        rows += _rows(
            "fig8", "pso", [b - 2.0 + n for b, n in zip(base, noise, strict=True)], rate=rate
        )
        rows += _rows(
            "fig8", "nearest", [b + lead + n for b, n in zip(base, noise, strict=True)], rate=rate
        )
    claim = check_claims(_through_csv(rows, tmp_path / "r.csv"), load_paper())[3]
    assert claim.verdict == "not supported"
    assert "nearest" in claim.statement and "pso" in claim.statement
    assert claim.gap is not None and claim.gap.mean == pytest.approx(-3.0, abs=0.05)
    assert any(d.strip().startswith("rate = 0.5: nearest (") for d in claim.details)
    assert any("paper's baselines only (pso)" in d and "2 of 2" in d for d in claim.details)


def test_a_claim_over_training_seeds_carries_their_spread(tmp_path):
    # issue 24's claim 2: per training seed the gaps are +1.0, +2.1 and -0.2 points; an
    # interval over evaluation seeds of seed-averaged runs is well above 0, one that carries
    # the training seeds' spread is not
    evals = [89.0, 91.0, 90.5, 92.0, 88.5, 90.0, 91.5, 89.5, 90.0, 92.5]
    wiggle = [0.1, -0.1, 0.05, -0.05, 0.0, 0.1, -0.1, 0.0, 0.05, -0.05]
    rows = []
    for train, lift in ((1, 1.0), (2, 2.1), (3, -0.2)):
        noly = _rows("table5", "dtppo-noly", evals)
        ly = _rows("table5", "dtppo", [e + lift + w for e, w in zip(evals, wiggle, strict=True)])
        rows += [dict(r, train_seed=train) for r in noly + ly]
    claim = check_claims(_through_csv(rows, tmp_path / "r.csv"), load_paper())[2]
    assert claim.gap is not None and claim.gap.method.startswith("hierarchical bootstrap")
    assert claim.gap.mean == pytest.approx(0.9667, abs=0.01)
    assert claim.gap.low < 0 < claim.gap.high
    assert claim.verdict == "inconclusive"
    only_evals = [d for d in claim.details if d.startswith("over evaluation seeds only")]
    assert only_evals and "paired by seed" in only_evals[0]
    # the same call again: the bootstrap is seeded
    again = check_claims(_through_csv(rows, tmp_path / "r2.csv"), load_paper())[2]
    assert again.gap == claim.gap
