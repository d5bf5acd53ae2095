"""The README's "Live view" commands run as written (docs/ARCHITECTURE.md habit 14); its picture exists."""

from __future__ import annotations

import re
import shlex
import signal
import subprocess
import sys
import threading
import urllib.request
from pathlib import Path

import pytest

ROOT = Path(__file__).parents[2]
README = (ROOT / "README.md").read_text()


def _section() -> str:
    found = re.search(r"## Live view\n(.*?)(?=\n## )", README, re.S)
    assert found, "README needs a '## Live view' section"
    return found.group(1)


def _serve_and_stop(argv: list[str], cwd: Path) -> None:
    """Run a viewer command on a free port, fetch the URL it prints, stop it with Ctrl+C."""
    proc = subprocess.Popen(
        [*argv, "--port", "0"], cwd=cwd, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True
    )
    try:
        line: list[str] = []
        reader = threading.Thread(target=lambda: line.append(proc.stdout.readline()), daemon=True)
        reader.start()
        reader.join(120)
        assert line and "http://127.0.0.1:" in line[0], (
            line,
            proc.stderr.read() if proc.poll() is not None else "",
        )
        url = line[0].split("open ", 1)[1].split()[0]
        with urllib.request.urlopen(url, timeout=30) as resp:
            assert resp.status == 200
        proc.send_signal(signal.SIGINT)
        assert proc.wait(30) == 0
    finally:
        if proc.poll() is None:
            proc.kill()


def test_the_picture_is_in_docs():
    image = re.search(r"!\[[^\]]*\]\((docs/viewer[^)]*\.png)\)", _section())
    assert image and (ROOT / image.group(1)).is_file()


@pytest.mark.slow
def test_the_live_view_commands_run(tmp_path):
    block = re.search(r"```\n(.*?)```", _section(), re.S)
    assert block, "the Live view section needs a fenced block of commands"
    lines = [line for line in block.group(1).splitlines() if line.strip()]
    assert len(lines) == 2
    for line in lines:
        for command in line.split("&&"):
            argv = shlex.split(command)
            assert argv[:2] == ["python", "-m"]
            argv[0] = sys.executable
            if argv[2] == "web_viewer":
                _serve_and_stop(argv, tmp_path)
            else:
                done = subprocess.run(
                    argv, cwd=tmp_path, capture_output=True, text=True, timeout=300
                )
                assert done.returncode == 0, done.stderr
