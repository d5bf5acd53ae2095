"""Defect 6 of issue 15: an error about a map or scenario file quotes at most a short,
escaped excerpt of the offending line, never the file's content."""

from __future__ import annotations

import pytest

from desim.errors import ScenarioError
from desim.station import build_station
from planning import MapFormatError
from planning.movingai import parse_map, read_map, read_scen
from tests.desim.helpers import tiny

SECRET = "password=" + "s3cr3t" * 40 + "\x1b[2J"


def _check(msg: str) -> None:
    assert "s3cr3t" * 8 not in msg
    assert "\x1b" not in msg and "\n" not in msg
    assert len(msg) < 300


@pytest.mark.parametrize(
    "text",
    [
        SECRET + "\nheight 1\nwidth 1\nmap\n.\n",
        "type octile\n" + SECRET + "\nwidth 1\nmap\n.\n",
        "type octile\nheight 1\nwidth 1\n" + SECRET + "\n.\n",
    ],
)
def test_map_errors_quote_a_short_escaped_excerpt(text):
    with pytest.raises(MapFormatError) as err:
        parse_map(text, "f.map")
    _check(str(err.value))


def test_scen_errors_quote_a_short_escaped_excerpt(tmp_path):
    path = tmp_path / "f.scen"
    path.write_text(SECRET + "\n")
    with pytest.raises(MapFormatError) as err:
        read_scen(path)
    _check(str(err.value))
    path.write_text("version 1\n" + "\t".join(["0", "m", "1", "1", "0", "0", "0", "0", SECRET]))
    with pytest.raises(MapFormatError) as err:
        read_scen(path)
    _check(str(err.value))


def test_a_scenario_naming_any_readable_file_as_its_map_does_not_echo_it(tmp_path):
    (tmp_path / "notes.txt").write_text(SECRET + "\nmore secrets\n")
    sc = tiny(**{"station.layout": None, "station.map": str(tmp_path / "notes.txt")})
    with pytest.raises(ScenarioError) as err:
        build_station(sc)
    _check(str(err.value))


def test_a_huge_file_is_refused_without_reading_it_whole(tmp_path, monkeypatch):
    import planning.movingai as movingai

    monkeypatch.setattr(movingai, "MAX_FILE_BYTES", 100)
    path = tmp_path / "big.map"
    path.write_text("type octile\nheight 1\nwidth 1\nmap\n" + "." * 200 + "\n")
    with pytest.raises(MapFormatError, match="larger than"):
        read_map(path)
