"""Defect 7 of issue 15: a garbage websocket frame is one counted line, not a traceback; a
viewer served beyond loopback needs the token printed at start (or --insecure)."""

from __future__ import annotations

import argparse
import time
import urllib.error
import urllib.request

import pytest
import viser
from websockets.exceptions import InvalidStatus
from websockets.sync.client import connect

from web_viewer.app import ReplayViewer
from web_viewer.auth import COOKIE, is_loopback
from web_viewer.cli import _token, load_timeline

PROTOCOL = f"viser-v{viser.__version__}"


@pytest.fixture(scope="module")
def timeline(tmp_path_factory):
    from desim.cli import main

    path = tmp_path_factory.mktemp("trace") / "run.jsonl"
    assert main(["--scenario", "tiny", "--seed", "1", "--trace", str(path), "--json"]) == 0
    return load_timeline(str(path), None)


def _viewer(timeline, token=None) -> ReplayViewer:
    return ReplayViewer(timeline, "127.0.0.1", 0, token=token)


def _get(url: str, **headers) -> tuple[int, dict]:
    req = urllib.request.Request(url, headers=headers)
    try:
        with urllib.request.urlopen(req, timeout=10) as resp:
            return resp.status, dict(resp.headers)
    except urllib.error.HTTPError as err:
        return err.code, dict(err.headers)


def test_a_garbage_frame_is_one_counted_line_not_a_traceback(timeline, capfd):
    viewer = _viewer(timeline)
    try:
        port = viewer.server.get_port()
        before = viewer.bad_frames
        for junk in (b"\x00garbage", b"\xc1\xc1\xc1", "text, not bytes"):
            with connect(f"ws://127.0.0.1:{port}/", subprotocols=[PROTOCOL]) as ws:
                ws.send(junk)
                deadline = time.monotonic() + 10
                while viewer.bad_frames == before and time.monotonic() < deadline:
                    time.sleep(0.05)
            before = viewer.bad_frames
        time.sleep(0.2)
        err = capfd.readouterr().err
        assert viewer.bad_frames >= 3
        assert "Traceback" not in err
        assert err.count("malformed websocket message") == 3
        # it keeps serving
        assert _get(f"http://127.0.0.1:{port}/")[0] == 200
    finally:
        viewer.stop()


def test_with_a_token_only_the_token_url_is_served(timeline):
    viewer = _viewer(timeline, token="s3cret-token")
    try:
        port = viewer.server.get_port()
        base = f"http://127.0.0.1:{port}/"
        assert viewer.url == f"{base}?token=s3cret-token"
        assert _get(base)[0] == 403
        assert _get(f"{base}?token=wrong")[0] == 403
        status, headers = _get(viewer.url)
        assert status == 200 and f"{COOKIE}=s3cret-token" in headers.get("Set-Cookie", "")
        assert _get(base, Cookie=f"{COOKIE}=s3cret-token")[0] == 200
        with pytest.raises(InvalidStatus):
            connect(f"ws://127.0.0.1:{port}/", subprotocols=[PROTOCOL]).close()
        with connect(
            f"ws://127.0.0.1:{port}/",
            subprotocols=[PROTOCOL],
            additional_headers={"Cookie": f"{COOKIE}=s3cret-token"},
        ) as ws:
            assert ws.recv(timeout=10)  # the scene starts arriving
    finally:
        viewer.stop()


def test_a_server_without_a_token_is_unchanged(timeline):
    viewer = _viewer(timeline)
    try:
        assert "token" not in viewer.url
        assert _get(viewer.url)[0] == 200
    finally:
        viewer.stop()


@pytest.mark.parametrize(
    ("host", "loop"),
    [
        ("127.0.0.1", True),
        ("127.3.4.5", True),
        ("::1", True),
        ("localhost", True),
        ("0.0.0.0", False),
        ("192.168.1.20", False),
        ("example.org", False),
        ("::", False),
    ],
)
def test_loopback_hosts(host, loop):
    assert is_loopback(host) is loop


def test_the_command_line_asks_a_token_beyond_loopback(capsys):
    assert _token(argparse.Namespace(host="127.0.0.1", insecure=False)) is None
    token = _token(argparse.Namespace(host="0.0.0.0", insecure=False))
    assert token and len(token) >= 24
    assert _token(argparse.Namespace(host="0.0.0.0", insecure=True)) is None
    assert "warning: --insecure" in capsys.readouterr().err
