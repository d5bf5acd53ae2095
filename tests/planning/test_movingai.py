"""Reading and writing MovingAI files, and every malformed-input case."""

import pytest

from planning import Cell, MapFormatError, parse_map, read_map, read_scen, write_map

GOOD = "type octile\nheight 2\nwidth 3\nmap\n.@T\nGSW\n"


def test_parse_good_map():
    g = parse_map(GOOD, source="x.map")
    assert g.shape == (2, 3) and g.source == "x.map"
    assert g.passable.tolist() == [[True, False, False], [True, True, False]]


def test_read_real_map_counts(data_dir):
    g = read_map(data_dir / "den312d.map")
    assert g.shape == (81, 65) and int(g.passable.sum()) == 2445
    assert g.source.endswith("den312d.map")


def test_write_read_roundtrip(tmp_path):
    g = parse_map(GOOD)
    out = tmp_path / "round.map"
    write_map(g, out)
    assert out.read_text() == "type octile\nheight 2\nwidth 3\nmap\n.@@\n..@\n"
    assert (read_map(out).passable == g.passable).all()


def test_crlf_and_trailing_blank_lines_tolerated():
    g = parse_map(GOOD.replace("\n", "\r\n") + "\r\n\n")
    assert g.shape == (2, 3)


BAD_MAPS = [
    ("kind octile\nheight 2\nwidth 3\nmap\n...\n...\n", 1, "expected 'type octile'"),
    ("type octile\nheigth 2\nwidth 3\nmap\n...\n...\n", 2, "expected 'height <positive integer>'"),
    ("type octile\nheight two\nwidth 3\nmap\n...\n...\n", 2, "expected 'height"),
    ("type octile\nheight 2\nwidth 0\nmap\n...\n...\n", 3, "expected 'width <positive integer>'"),
    ("type octile\nheight 2\nwidth 3\nmop\n...\n...\n", 4, "expected 'map'"),
    ("type octile\nheight 2\nwidth 3\n", 4, "expected 'map'"),
    ("type octile\nheight 3\nwidth 3\nmap\n...\n...\n", 7, "expected 3 map rows, found 2"),
    ("type octile\nheight 1\nwidth 3\nmap\n...\n...\n", 6, "expected 1 map rows"),
    (
        "type octile\nheight 2\nwidth 3\nmap\n...\n....\n",
        6,
        "map row has 4 characters, expected width 3",
    ),
    (
        "type octile\nheight 2\nwidth 3\nmap\n..\n...\n",
        5,
        "map row has 2 characters, expected width 3",
    ),
    ("type octile\nheight 2\nwidth 3\nmap\n...\n.x.\n", 6, "unknown map character 'x' at column 1"),
    ("", 1, "expected 'type octile'"),
]


@pytest.mark.parametrize(("text", "line", "what"), BAD_MAPS)
def test_malformed_map(tmp_path, text, line, what):
    f = tmp_path / "broken.map"
    f.write_text(text)
    with pytest.raises(MapFormatError) as e:
        read_map(f)
    err = e.value
    assert err.line == line and err.path == str(f)
    assert str(err).startswith(f"{f}:{line}: ")
    assert what in str(err)
    assert "\n" not in str(err)


def test_parse_map_names_the_source():
    with pytest.raises(MapFormatError, match=r"^<string>:1: "):
        parse_map("nope")


def test_error_without_line():
    e = MapFormatError("a.map", None, "something")
    assert str(e) == "a.map: something" and isinstance(e, ValueError)


SCEN_HEAD = "version 1\n"
ROW = "0\tx.map\t3\t2\t0\t0\t1\t1\t1.41421356\n"


def _scen(tmp_path, text, name="q.scen"):
    f = tmp_path / name
    f.write_text(text)
    return f


def test_read_scen_fields(tmp_path):
    rows = read_scen(_scen(tmp_path, SCEN_HEAD + ROW + "\n"), parse_map(GOOD))
    assert len(rows) == 1
    r = rows[0]
    assert (r.bucket, r.map_name, r.width, r.height) == (0, "x.map", 3, 2)
    assert r.start == Cell(0, 0) and r.goal == Cell(1, 1) and r.line == 2
    assert r.optimal_length == pytest.approx(1.41421356)


def test_read_real_scen_x_is_column(data_dir):
    g = read_map(data_dir / "den312d.map")
    rows = read_scen(data_dir / "den312d-random-1.scen", g)
    assert len(rows) == 1000 and rows[0].width == 65 and rows[0].height == 81


BAD_SCENS = [
    ("version one\n" + ROW, 1, "expected 'version 1'"),
    ("0\tx.map\t3\t2\t0\t0\t1\t1\t1.4\n", 1, "expected 'version 1'"),
    (SCEN_HEAD + "0\tx.map\t3\t2\t0\t0\t1\t1\n", 2, "expected 9 tab-separated fields"),
    (SCEN_HEAD + ROW + "0\tx.map\t3\t2\ta\t0\t1\t1\t1.0\n", 3, "expected integers"),
    (SCEN_HEAD + "0\tx.map\t3\t2\t0\t0\t1\t1\tlong\n", 2, "expected a number for optimal-length"),
    (SCEN_HEAD + "0\tx.map\t3\t2\t0\t0\t1\t1\t-1\n", 2, "expected optimal-length >= 0"),
]


@pytest.mark.parametrize(("text", "line", "what"), BAD_SCENS)
def test_malformed_scen(tmp_path, text, line, what):
    f = _scen(tmp_path, text, "bad.scen")
    with pytest.raises(MapFormatError) as e:
        read_scen(f)
    assert e.value.line == line and str(e.value).startswith(f"{f}:{line}: ")
    assert what in str(e.value) and "bad.scen" in str(e.value)


GRID_MISMATCH = [
    (
        "0\tx.map\t2\t3\t0\t0\t1\t1\t1.4\n",
        "scenario says width 2 height 3, expected the map's width 3 height 2",
    ),
    ("0\tx.map\t3\t2\t3\t0\t1\t1\t1.4\n", "start x=3 y=0 is outside the 3x2 map"),
    ("0\tx.map\t3\t2\t0\t0\t1\t2\t1.4\n", "goal x=1 y=2 is outside the 3x2 map"),
    ("0\tx.map\t3\t2\t1\t0\t0\t0\t1.0\n", "start x=1 y=0 is a blocked cell"),
    ("0\tx.map\t3\t2\t0\t0\t2\t1\t2.0\n", "goal x=2 y=1 is a blocked cell"),
]


@pytest.mark.parametrize(("row", "what"), GRID_MISMATCH)
def test_scen_checked_against_grid(tmp_path, row, what):
    f = _scen(tmp_path, SCEN_HEAD + ROW + row, "m.scen")
    read_scen(f)  # fine without a grid
    with pytest.raises(MapFormatError) as e:
        read_scen(f, parse_map(GOOD))
    assert str(e.value) == f"{f}:3: {what}" or str(e.value).startswith(f"{f}:3: {what}")
