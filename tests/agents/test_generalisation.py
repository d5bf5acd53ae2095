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


# ----------------------------------------------------------------------------- acceptance
def test_the_verdict_against_a_margin():
    from agents.experiments.generalisation import Paired, verdict

    assert verdict(Paired(10, 0.5, 0.2, 0.1, 0.9), -0.5) == "above"
    assert verdict(Paired(10, 0.1, 0.2, -0.2, 0.4), -0.5) == "non-inferior"
    assert verdict(Paired(10, 0.1, 0.2, -0.2, 0.4), -0.1) == "undecided"
    assert verdict(Paired(10, -2.0, 0.2, -2.5, -1.5), -1.0) == "inferior"
    assert verdict(Paired(1, 3.0, math.nan, math.nan, math.nan), -0.5) == "undecided"


def test_the_seeds_non_inferiority_needs():
    from scipy import stats

    from agents.experiments.generalisation import seeds_needed

    def clears(n, mean, sd, margin):
        return mean - stats.t.ppf(0.975, n - 1) * sd / math.sqrt(n) > margin

    for mean, sd, margin in ((0.0, 1.0, -0.5), (0.3, 2.5, -0.5), (-0.4, 0.7, -1.0)):
        n = seeds_needed(mean, sd, margin)
        assert n is not None and clears(n, mean, sd, margin) and not clears(n - 1, mean, sd, margin)
    assert seeds_needed(-0.6, 1.0, -0.5) is None  # the mean is below the margin
    assert seeds_needed(-0.5, 1.0, -0.5) is None
    assert seeds_needed(0.2, 0.0, -0.5) == 2


def _recs(values: dict[tuple[str, str], list[tuple[float, float]]]) -> dict:
    return {
        key: {
            94001 + i: {"metrics": {"completion_pct": c, "charges": ch}}
            for i, (c, ch) in enumerate(rows)
        }
        for key, rows in values.items()
    }


def test_the_acceptance_section_on_small_inputs():
    from agents.experiments.generalisation import acceptance

    short = next(c for c in CONDITIONS if c.label == "gas_station_heavy T=100")
    day = next(c for c in CONDITIONS if c.label == "gas_station_heavy T=1440")
    station = next(c for c in CONDITIONS if c.label == "heldout_city T=300")
    near = [90.0, 91.0, 92.0, 93.0]
    recs = _recs(
        {
            (short.label, "nearest"): [(x, 1.0) for x in near],
            (short.label, "greedy"): [(x + 1.0 + 0.1 * i, 1.0) for i, x in enumerate(near)],
            (short.label, "gen"): [(x + 1.0 + 0.05 * i, 1.0) for i, x in enumerate(near)],
            (day.label, "nearest"): [(x, 24.0) for x in near],
            (day.label, "greedy"): [(x - 5.0, 24.0) for x in near],
            # one seed, nearest's best: a higher mean than nearest's, no gain on that seed
            (day.label, "routing"): [],
            # level with nearest, but twice its charges
            (day.label, "gen"): [
                (x + d, 48.0) for x, d in zip(near, (0.1, -0.1, 0.2, -0.2), strict=True)
            ],
            (station.label, "nearest"): [(x, 5.0) for x in near],
            (station.label, "gen"): [
                (x - 3.0 + d, 5.0) for x, d in zip(near, (0.1, -0.1, 0, 0), strict=True)
            ],
        }
    )
    recs[(day.label, "routing")] = {94004: {"metrics": {"completion_pct": 93.0, "charges": 1.0}}}
    columns = ["nearest", "greedy", "routing", "gen"]
    text = "\n".join(acceptance([short, day, station], columns, recs))
    rows = {line.split(" | ")[0].lstrip("| "): line for line in text.splitlines() if "|" in line}
    assert "| above |" in rows[short.label] and "(shown)" in rows[short.label]
    # greedy is the strongest rule there, significantly above nearest
    assert "greedy (" in rows[short.label] and "above nearest" in rows[short.label]
    assert "nearest (91.50)" in rows[day.label]  # nearest is the strongest rule
    assert "| non-inferior |" in rows[day.label]
    assert "= 2.00 (within 20%: no; gain" in rows[day.label]  # charges twice nearest's
    assert "| -1 |" in rows[station.label] and "| inferior |" in rows[station.label]
    assert "not reachable" in rows[station.label]
    assert "**gen: non-inferior in" in text and "of 3, above in 1 of 3**" in text
    assert "Acceptance" in text and "greedy" not in text.split("### ")[0].split("\n")[0]


def test_a_condition_a_learned_column_fails_on_counts_against_it():
    from agents.experiments.generalisation import acceptance

    cond = next(c for c in CONDITIONS if c.label == "gas_station_heavy M=16 chi=7.2")
    recs = _recs({(cond.label, "nearest"): [(80.0, 5.0), (81.0, 5.0)]})
    recs[(cond.label, "dtppo")] = {94001: {"metrics": {}, "error": "made for 8 robots"}}
    text = "\n".join(acceptance([cond], ["nearest", "dtppo"], recs))
    assert "fails: made for 8 robots" in text
    assert "non-inferior in 0 of 1, above in 0 of 1" in text
