"""``python -m agents.experiments generalisation``: its conditions, its cache and its report."""

from __future__ import annotations

import math

import pytest

from agents.experiments.__main__ import main
from agents.experiments.generalisation import CONDITIONS, MIN_HEADROOM, share


def test_the_conditions_are_the_issues_acceptance():
    labels = [c.label for c in CONDITIONS]
    for scenario in ("gas_station_heavy", "pathfinding_heavy"):
        for t in (100, 300, 600, 1440):
            assert f"{scenario} T={t}" in labels
    fleets = {c.robots: c.rate for c in CONDITIONS if c.group == "fleet"}
    assert sorted(fleets) == [2, 4, 8, 12, 16]
    # the rate scales with the fleet: the heavy regime's load per robot at every size
    assert all(rate == pytest.approx(1.8 * m / 4) for m, rate in fleets.items())
    stations = [c.resolve() for c in CONDITIONS if c.group == "station"]
    assert {s.name for s in stations} == {"heldout_yard", "heldout_city", "heldout_rooms"}
    assert len({s.station.map for s in stations}) == 3


def test_share_of_the_headroom():
    assert share(95.0, 90.0, 100.0) == pytest.approx(0.5)
    assert share(89.0, 90.0, 100.0) == pytest.approx(-0.1)
    assert math.isnan(share(95.0, 90.0, 90.0 + MIN_HEADROOM / 2))  # no headroom: n/a
    assert math.isnan(share(95.0, 90.0, math.nan))


def test_bad_options_are_one_error_line_naming_the_option(tmp_path, capsys):
    for argv, named in (
        (["--checkpoint", "x"], "--checkpoint"),
        (["--checkpoint", f"a={tmp_path / 'none.pt'}"], "--checkpoint"),
        (["--allocators", "nosuch"], "--allocators"),
        (["--groups", "nosuch"], "--groups"),
        (["--conditions", "nosuch"], "--conditions"),
        (["--oracle-seeds", "0"], "--oracle-seeds"),
        (["--seeds", "x-y"], "--seeds"),
    ):
        assert main(["generalisation", *argv, "--out", str(tmp_path)]) == 2
        err = capsys.readouterr().err.strip().splitlines()
        assert len(err) == 1 and err[0].startswith("error: ") and named in err[0], err


def test_a_small_table_is_cached_and_rewritten_from_the_cache(tmp_path, capsys):
    argv = [
        "generalisation",
        "--conditions", "gas_station_heavy T=100",
        "--allocators", "nearest,greedy",
        "--seeds", "94001-94002",
        "--out", str(tmp_path / "runs"),
        "--report", str(tmp_path / "g.md"),
        "--no-progress",
    ]  # fmt: skip
    assert main(argv) == 0
    assert "4 computed, 0 from the cache" in capsys.readouterr().out
    first = (tmp_path / "g.md").read_text()
    assert "| gas_station_heavy T=100 |" in first and "held out" in first
    assert "greedy" in first.split("## Against nearest")[1]
    assert main([*argv, "--report-only"]) == 0
    assert (tmp_path / "g.md").read_text() == first
    assert main(argv) == 0
    assert "0 computed, 4 from the cache" in capsys.readouterr().out
