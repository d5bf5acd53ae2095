"""Scenarios and station layouts: loading, validation, one-line errors."""

from __future__ import annotations

import pytest
from pydantic import ValidationError

from desim.errors import ScenarioError
from desim.offered_load import offered_load
from desim.scenario import builtin_names, load_scenario, parse_scenario, with_overrides
from desim.station import build_station, parse_layout
from tests.desim.helpers import run


def test_builtin_scenarios_load_and_build():
    assert {"gas_station", "gas_station_complex", "pathfinding", "tiny"} <= set(builtin_names())
    gs = build_station(load_scenario("gas_station"))
    assert gs.grid.shape == (60, 80) and 30 <= len(gs.points) <= 60 and 3 <= len(gs.docks) <= 4
    kinds = {p.equipment for p in gs.points}
    assert {"filter", "meter", "regulator", "compressor", "odorizer", "valve"} <= kinds
    big = build_station(load_scenario("gas_station_complex"))
    assert big.grid.shape == (120, 160) and load_scenario("gas_station_complex").robots.count == 6


def test_pathfinding_points_come_from_the_scenario_seed():
    sc = load_scenario("pathfinding")
    a, b = build_station(sc), build_station(sc)
    assert [p.cell for p in a.points] == [p.cell for p in b.points] and a.docks == b.docks
    c = build_station(with_overrides(sc, seed=1))
    assert [p.cell for p in c.points] != [p.cell for p in a.points]
    assert len(a.points) == sc.station.n_points and len(a.docks) == sc.station.n_docks


def test_scenarios_are_frozen_and_variants_are_validated():
    sc = load_scenario("tiny")
    with pytest.raises(ValidationError, match="frozen"):
        sc.robots.count = 9  # type: ignore[misc]
    v = with_overrides(sc, **{"robots.count": 5})
    assert v.robots.count == 5 and sc.robots.count == 2
    with pytest.raises(ScenarioError, match="robots.count"):
        with_overrides(sc, **{"robots.count": -1})
    with pytest.raises(ScenarioError, match="override 'robots.colour': unknown field"):
        with_overrides(sc, **{"robots.colour": "red"})


@pytest.mark.parametrize(
    ("patch", "message"),
    [
        ({"robots": {"count": 0}}, "field 'robots.count'"),
        ({"robots": {"speed_mps": -1.0}}, "field 'robots.speed_mps'"),
        ({"robots": {"wheels": 4}}, "field 'robots.wheels': unknown field"),
        ({"lyapunov": {"priority_weights": [1.0, 2.0]}}, "lyapunov.priority_weights: 2 weights"),
        ({"station": {"layout": "tiny.txt", "map": "den312d.map"}}, "exactly one of"),
        ({"noise": {"speed_noise": 0.9}}, "field 'noise.speed_noise'"),
    ],
)
def test_invalid_fields_name_the_field(patch, message):
    data = load_scenario("tiny").model_dump()
    for section, values in patch.items():
        data[section] = {**data[section], **values} if section != "station" else values
    with pytest.raises(ScenarioError, match=message.replace("(", r"\(")):
        parse_scenario(data, "x.toml")


def test_priority_above_levels_is_refused():
    data = load_scenario("tiny").model_dump()
    data["tasks"]["kinds"]["gauge_reading"]["priority"] = 4
    with pytest.raises(ScenarioError, match="tasks.kinds.gauge_reading.priority: 4 is above"):
        parse_scenario(data, "x.toml")


def test_bad_toml_and_missing_layout(tmp_path):
    bad = tmp_path / "bad.toml"
    bad.write_text("name = [unclosed\n")
    with pytest.raises(ScenarioError, match="bad.toml: not valid TOML"):
        load_scenario(str(bad))
    data = load_scenario("tiny").model_dump()
    data["station"] = {"layout": "nowhere.txt"}
    sc = parse_scenario(data, "x.toml", base_dir=str(tmp_path))
    with pytest.raises(ScenarioError, match="station.layout: file 'nowhere.txt' not found"):
        build_station(sc)


@pytest.mark.parametrize(
    ("text", "message"),
    [
        ("#####\n#D.p#\n####\n", r"y.txt:3: row has 4 cells, expected 5"),
        ("#####\n#D?p#\n#####\n", r"y.txt:2: unknown layout character '\?'"),
        ("; c\n", r"y.txt: layout has no grid rows"),
    ],
)
def test_layout_format_errors_name_file_and_line(text, message):
    with pytest.raises(ScenarioError, match=message):
        parse_layout(text, "y.txt")


def _layout_scenario(tmp_path, layout: str):
    (tmp_path / "y.txt").write_text(layout)
    data = load_scenario("tiny").model_dump()
    data["station"] = {"layout": "y.txt"}
    return parse_scenario(data, "x.toml", base_dir=str(tmp_path))


@pytest.mark.parametrize(
    ("layout", "message"),
    [
        ("######\n#D..p#\n######\n", r"y.txt:2: inspection point at column 4 has no equipment"),
        ("######\n#...p#\n####M#\n", r"has no dock"),
        ("######\n#D#.p#\n####M#\n", r"inspection point 0 at row 1 col 4 is unreachable"),
        ("######\n#D#Dp#\n####M#\n", r"dock 1 at row 1 col 3 is unreachable"),
    ],
)
def test_station_semantics_errors(tmp_path, layout, message):
    with pytest.raises(ScenarioError, match=message):
        build_station(_layout_scenario(tmp_path, layout))


@pytest.mark.parametrize("name", ["gas_station", "gas_station_complex", "pathfinding"])
def test_offered_load_is_calibrated_and_matches_a_long_run(name):
    """rho ~ 0.7 at chi = 0.3, > 1 at chi = 0.5; a 48-hour greedy run's utilization agrees."""
    sc = load_scenario(name)
    station = build_station(sc)
    rho = offered_load(sc, station).rho
    assert 0.6 <= rho <= 0.75
    assert (
        offered_load(with_overrides(sc, **{"tasks.routine_rate_per_min": 0.5}), station).rho > 1.0
    )
    long = with_overrides(sc, **{"horizon.horizon_slots": 2880})
    util = run(long, 1).metrics().utilization
    assert util == pytest.approx(rho, abs=0.06)
