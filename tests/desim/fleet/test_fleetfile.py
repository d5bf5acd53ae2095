"""The fleet file: validation with one-line errors, and the map-frame transform."""

from __future__ import annotations

import math

import pytest

from desim.fleet.fleetfile import FleetFileError, Frame, load_fleet

GOOD = """
map_id = "yard-north"
operators = ["scada"]
[frame]
origin = [12.5, -3.0]
rotation_deg = 90.0
[[agvs]]
manufacturer = "acme"
serial_number = "A-0042"
name = "north-1"
[[agvs]]
manufacturer = "acme"
serial_number = "A-0043"
version = "3.0.0"
[[plan]]
equipment = "compressor"
interval_h = 4.0
hours = [[6.0, 22.0]]
"""


def _write(tmp_path, text):
    p = tmp_path / "fleet.toml"
    p.write_text(text, encoding="utf-8")
    return p


def test_a_good_file_loads(tmp_path):
    f = load_fleet(_write(tmp_path, GOOD))
    assert f.map_id == "yard-north"
    assert [a.key for a in f.agvs] == [("acme", "A-0042"), ("acme", "A-0043")]
    assert f.agvs[0].label == "north-1" and f.agvs[1].label == "acme/A-0043"
    assert f.find("acme", "A-0043").version == "3.0.0"
    assert f.find("acme", "nope") is None
    assert f.plan[0].equipment == "compressor"


@pytest.mark.parametrize(
    ("text", "needle"),
    [
        ("[[agvs]]\nmanufacturer = 'a/b'\nserial_number = 'x'\n", "agvs.0.manufacturer"),
        ("[[agvs]]\nmanufacturer = 'a'\nserial_number = '+'\n", "agvs.0.serial_number"),
        (
            "[[agvs]]\nmanufacturer = 'a'\nserial_number = 'x'\n" * 2,
            "listed twice",
        ),
        ("map_id = 'm'\n", "at least one AGV"),
        ("colour = 1\n[[agvs]]\nmanufacturer = 'a'\nserial_number = 'x'\n", "unknown field"),
        (
            "[[agvs]]\nmanufacturer = 'a'\nserial_number = 'x'\nversion = '1.1'\n",
            "agvs.0.version",
        ),
        (
            "[[agvs]]\nmanufacturer = 'a'\nserial_number = 'x'\n[[plan]]\ninterval_h = 1\n",
            "exactly one of 'point' and 'equipment'",
        ),
        (
            "[[agvs]]\nmanufacturer = 'a'\nserial_number = 'x'\n"
            "[[plan]]\npoint = 1\ninterval_h = 1\nhours = [[20, 6]]\n",
            "hours",
        ),
        ("map_id = \n", "not valid TOML"),
    ],
)
def test_bad_files_get_one_line_naming_the_field(tmp_path, text, needle):
    p = _write(tmp_path, text)
    with pytest.raises(FleetFileError) as err:
        load_fleet(p)
    msg = str(err.value)
    assert "\n" not in msg and str(p) in msg and needle in msg


def test_a_missing_file_is_named(tmp_path):
    with pytest.raises(FleetFileError, match="fleet file not found"):
        load_fleet(tmp_path / "none.toml")


def test_frame_round_trip_and_rotation():
    f = Frame(origin=(12.5, -3.0), rotation_deg=90.0)
    # the station's x axis points along the AGV frame's y axis
    assert f.to_agv(1.0, 0.0) == pytest.approx((12.5, -2.0))
    for p in [(0.0, 0.0), (3.25, 7.5), (-1.0, 40.0)]:
        assert f.to_station(*f.to_agv(*p)) == pytest.approx(p)
    assert f.theta_to_station(f.theta_to_agv(0.3)) == pytest.approx(0.3)
    assert f.theta_to_agv(0.0) == pytest.approx(math.pi / 2)
    assert Frame().identity and not f.identity
