"""The fleet commands' text summary is the project's one table style, labels with units
(issue 26), "n/a" for a rate over nothing."""

from __future__ import annotations

from desim.fleet.cli import _print


def _summary(**changes):
    base = {
        "generated": 10, "completed": 9, "dropped": 0, "open": 1, "accounted": 10,
        "completion_pct": 90.0, "position_err_m_p95": 0.4, "dispatch_latency_ms_p50": 3.0,
        "dispatch_latency_ms_p95": 9.5, "counts": {"orders": 12}, "rejected": {}, "ignored": {},
    }  # fmt: skip
    return {**base, **changes}


def test_the_text_summary_has_labels_and_units(capsys):
    _print(_summary(), as_json=False)
    out = capsys.readouterr().out
    assert "completion rate (%)" in out and "90.00" in out
    assert "dispatch latency, p95 (ms)" in out and "orders=12" in out
    assert "completion_pct" not in out and "dispatch_latency_ms_p95" not in out


def test_a_run_without_tasks_has_no_completion_rate(capsys):
    _print(_summary(generated=0, completed=0, accounted=0, completion_pct=100.0), as_json=False)
    line = next(x for x in capsys.readouterr().out.splitlines() if "completion rate" in x)
    assert "n/a" in line and "100" not in line
