"""``python -m web_viewer``: watch the plant and its twin live in the browser, or replay a trace.

Live: the physical plant of the scenario runs with its synced twin in scaled real time
(``--speed`` simulated seconds per wall second, changeable in the panel). The twin's link is
lossy unless told otherwise (``--sync-s``, ``--sync-loss``, ``--sync-latency-s``; by default a
sync every 60 s, one in five lost), so that its drift shows as ghosts; "save trace" in the
panel writes into ``--save-dir`` (``runs/live``). Replay (``--trace``):
a trace written by ``python -m desim.scenario --trace FILE`` plays back with a time slider.
Either way the command prints the URL to open and serves until Ctrl+C. Bad input (unknown
scenario or policy, port in use, unreadable trace) prints one line ``error: ...`` and exits 2.
"""

from __future__ import annotations

import argparse
import contextlib
import math
import signal
import sys
import threading
from collections.abc import Sequence

from desim.cli import DEFAULT_SCENARIO, CommandParser, default_policy
from desim.errors import PolicyError, ScenarioError
from desim.options import (
    add_policy_set_option,
    add_scenario_options,
    given_scenario_options,
    policy_sets_from_args,
    scenario_from_args,
    status,
)
from desim.policy import available_policies
from desim.scenario import (
    Scenario,
    builtin_names,
    excerpt,
    load_scenario,
    scenario_digest,
    with_overrides,
)
from desim.station import build_station
from desim.trace import RunStart, TaskArrived, read_trace
from desim.trace_check import TraceCheck
from planning import MapFormatError

from .app import DEFAULT_SAVE_DIR, LiveViewer, PortInUse, ReplayViewer, check_port
from .auth import is_loopback, new_token
from .live import LiveRunner
from .timeline import TraceTimeline

__all__ = ["LIVE_SYNC_LOSS", "LIVE_SYNC_S", "default_policy", "live_link", "main"]

#: The live view's twin link unless told otherwise: a sync every minute, one in five lost.
LIVE_SYNC_S = 60.0
LIVE_SYNC_LOSS = 0.2


def _parser() -> argparse.ArgumentParser:
    p = CommandParser(prog="python -m web_viewer", description=__doc__.splitlines()[0])
    add_scenario_options(
        p,
        scenario_default=None,
        scenario_help=f"built-in name or TOML path (default: {DEFAULT_SCENARIO}; "
        "with --trace: the trace's)",
    )
    p.add_argument(
        "--policy",
        default=None,
        help="allocator name (default: the scenario's own, nearest on the shipped ones)",
    )
    add_policy_set_option(p)
    p.add_argument("--seed", type=int, default=None, help="run seed (default: the scenario's)")
    p.add_argument("--speed", type=float, default=60.0, help="simulated seconds per wall second")
    p.add_argument(
        "--host",
        default="127.0.0.1",
        help="address to serve on (default 127.0.0.1); any other needs the printed token URL",
    )
    p.add_argument(
        "--insecure",
        action="store_true",
        help="serve a non-loopback --host without a token (anyone who reaches it controls it)",
    )
    p.add_argument("--port", type=int, default=8080, help="port to serve on (0: any free one)")
    p.add_argument("--trace", default=None, help="replay this JSONL trace instead of a live run")
    p.add_argument(
        "--broker",
        default=None,
        help="mqtt://HOST:PORT: show the twin of a master control on this broker (desim.fleet)",
    )
    p.add_argument(
        "--sync-s",
        type=float,
        default=None,
        help=f"twin sync period (s; 0: at every decision; default {LIVE_SYNC_S:g} unless the "
        "scenario sets one)",
    )
    p.add_argument(
        "--sync-loss",
        type=float,
        default=None,
        help=f"probability that a sync is lost (default {LIVE_SYNC_LOSS:g} with the default period)",
    )
    p.add_argument(
        "--sync-latency-s", type=float, default=None, help="age of a snapshot when it arrives (s)"
    )
    p.add_argument(
        "--save-dir",
        default=str(DEFAULT_SAVE_DIR),
        help=f"where 'save trace' writes (default {DEFAULT_SAVE_DIR}, under the working directory)",
    )
    p.add_argument(
        "--ghost-threshold",
        type=float,
        default=0.5,
        help="draw the twin's robot beyond this gap (m)",
    )
    return p


def _check(args: argparse.Namespace) -> None:
    if not args.speed > 0:
        raise ScenarioError(f"--speed: {args.speed:g} is not positive")
    if not 0 <= args.port <= 65535:
        raise ScenarioError(f"--port: {args.port} is not a port number (0..65535)")
    if args.seed is not None and args.seed < 0:
        raise ScenarioError(f"--seed: {args.seed} is negative, expected 0 or more")
    if args.ghost_threshold < 0:
        raise ScenarioError(f"--ghost-threshold: {args.ghost_threshold:g} is negative")
    variant = given_scenario_options(args)
    if args.trace is not None and variant:
        raise ScenarioError(f"{variant[0]}: not with --trace (a replay shows the run it recorded)")
    if args.sync_s is not None and not (args.sync_s >= 0 and math.isfinite(args.sync_s)):
        raise ScenarioError(f"--sync-s: {args.sync_s:g} is not 0 or a positive period")
    if args.sync_loss is not None and not 0 <= args.sync_loss <= 1:
        raise ScenarioError(f"--sync-loss: {args.sync_loss:g} is not a probability (0..1)")
    if args.sync_latency_s is not None and not (
        args.sync_latency_s >= 0 and math.isfinite(args.sync_latency_s)
    ):
        raise ScenarioError(f"--sync-latency-s: {args.sync_latency_s:g} is negative")


def live_link(
    scenario: Scenario,
    sync_s: float | None = None,
    sync_loss: float | None = None,
    sync_latency_s: float | None = None,
) -> Scenario:
    """``scenario`` with the twin's link of the live view: the options given, else a lossy
    link (every :data:`LIVE_SYNC_S` s, :data:`LIVE_SYNC_LOSS` lost) unless the scenario sets
    its own sync period, so that the twin drifts between syncs and its ghosts show.
    ``sync_s`` 0: at every decision epoch (no drift)."""
    own = scenario.twin.sync_s is not None
    period = sync_s if sync_s is not None else (scenario.twin.sync_s if own else LIVE_SYNC_S)
    if sync_loss is not None:
        loss = sync_loss
    else:
        loss = scenario.twin.sync_loss if own or sync_s is not None else LIVE_SYNC_LOSS
    update: dict[str, object] = {
        "twin.sync_s": None if period == 0 else period,
        "twin.sync_loss": loss,
    }
    if sync_latency_s is not None:
        update["twin.sync_latency_s"] = sync_latency_s
    return with_overrides(scenario, **update)


def _token(args: argparse.Namespace) -> str | None:
    """A fresh token when the viewer is reachable from elsewhere (unless --insecure)."""
    if is_loopback(args.host):
        return None
    if args.insecure:
        print(
            f"warning: --insecure: serving {args.host} without a token; anyone who can reach "
            "the port can switch the allocator and raise alarms",
            file=sys.stderr,
        )
        return None
    return new_token()


def _live_scenario(args: argparse.Namespace):
    """The scenario of a live view: ``--scenario`` with the scenario options applied."""
    return scenario_from_args(args, args.scenario or DEFAULT_SCENARIO)


def _live(args: argparse.Namespace) -> LiveViewer:
    scenario = _live_scenario(args)
    policy = args.policy or default_policy(scenario)
    seed = scenario.seed if args.seed is None else args.seed
    # bad input is one error line: what can be checked at once is, before the status line
    known = available_policies()
    if policy not in known:
        raise PolicyError(f"policy '{policy}': unknown (have: {', '.join(sorted(known))})")
    check_port(args.host, args.port)
    status(
        f"starting the live view of {scenario.name} ({scenario.robots.count} robots, seed "
        f"{seed}): building the station, the allocator '{policy}' and the twin ..."
    )
    scenario = live_link(scenario, args.sync_s, args.sync_loss, args.sync_latency_s)
    runner = LiveRunner(
        scenario,
        policy,
        seed,
        speed=args.speed,
        ghost_threshold_m=args.ghost_threshold,
        policy_params=policy_sets_from_args(args),
    )
    return LiveViewer(runner, args.host, args.port, token=_token(args), save_dir=args.save_dir)


def _digests(scenario, start: RunStart) -> set[str]:
    """The digests a trace of ``scenario`` may carry: its own, and with the trace's horizon
    (a run with another ``--horizon-slots`` is the same scenario, its horizon in the trace)."""
    digests = {scenario_digest(scenario)}
    if start.slot_s > 0:
        slots = round(start.horizon_s / start.slot_s)
        if slots >= 1 and slots != scenario.horizon.horizon_slots:
            with contextlib.suppress(ScenarioError):
                digests.add(
                    scenario_digest(with_overrides(scenario, **{"horizon.horizon_slots": slots}))
                )
    return digests


def load_timeline(
    trace: str, scenario_name: str | None, notes: list[str] | None = None
) -> TraceTimeline:
    """Read and check ``trace`` and the scenario it ran on (its own, unless one is given).

    Every record is validated (:mod:`desim.trace_check`); a trace that fails is one
    ScenarioError naming its line. What the check could not verify (a trace of format 1, a run
    without ``run_end``, a scenario whose digest differs) is appended to ``notes``."""
    check = TraceCheck(trace)
    try:
        events = list(read_trace(trace, check))
    except OSError as err:
        raise ScenarioError(f"--trace: cannot read {excerpt(trace)} ({err.strerror})") from None
    except UnicodeDecodeError:
        raise ScenarioError(f"--trace: {excerpt(trace)} is not a text file") from None
    except ValueError as err:  # TraceError
        raise ScenarioError(f"--trace: {err}") from None
    start = events[0]
    assert isinstance(start, RunStart)
    name = scenario_name or start.scenario
    if scenario_name is None and name not in builtin_names():
        raise ScenarioError(
            f"--trace: the trace ran on scenario {excerpt(name)}, not a built-in one; "
            "pass --scenario PATH"
        )
    scenario = load_scenario(name)
    station = build_station(scenario)
    points = max((ev.point for ev in events if isinstance(ev, TaskArrived)), default=-1)
    if points >= len(station.points):
        raise ScenarioError(
            f"--trace: '{trace}' names inspection point {points}, but scenario '{scenario.name}' "
            f"has {len(station.points)}; pass the --scenario it ran on"
        )
    found = list(check.notes)
    if start.scenario_digest and start.scenario_digest not in _digests(scenario, start):
        found.append(
            f"the trace ran on a variant of scenario '{scenario.name}' (its digest differs): "
            "drawn on that scenario's station"
        )
    try:
        timeline = TraceTimeline(events, station, scenario)
        timeline.frame_at(timeline.t_start)
        timeline.frame_at(timeline.t_end)
    except (ArithmeticError, IndexError, KeyError, ValueError) as err:
        raise ScenarioError(f"--trace: {excerpt(trace)} cannot be replayed ({err})") from None
    if notes is not None:
        notes.extend(found)
    return timeline


def main(argv: Sequence[str] | None = None) -> int:
    """Run ``python -m web_viewer`` on ``argv`` (default: the process's); the exit status."""
    args = _parser().parse_args(argv)
    try:
        _check(args)
        if args.trace is not None:
            notes: list[str] = []
            timeline = load_timeline(args.trace, args.scenario, notes)
            for note in notes:
                print(f"note: {note}", file=sys.stderr)
            viewer: LiveViewer | ReplayViewer = ReplayViewer(
                timeline, args.host, args.port, speed=args.speed, token=_token(args)
            )
            what = f"replay of {args.trace}"
        elif args.broker is not None:
            from .bus import BusRunner

            runner = BusRunner(_live_scenario(args), args.broker)
            viewer = LiveViewer(runner, args.host, args.port)  # type: ignore[arg-type]
            what = f"live view of the fleet bus at {args.broker}"
        else:
            viewer = _live(args)
            what = "live view"
    except (ScenarioError, PolicyError, MapFormatError, PortInUse, ValueError) as err:
        print(f"error: {err}", file=sys.stderr)
        return 2
    stop = threading.Event()
    for sig in (signal.SIGINT, signal.SIGTERM):
        signal.signal(sig, lambda *_: stop.set())
    viewer.start()
    print(f"gastwin {what}: open {viewer.url}  (Ctrl+C to stop)", flush=True)
    try:
        while not stop.wait(3600):
            pass
    finally:
        viewer.stop()
    return 0
