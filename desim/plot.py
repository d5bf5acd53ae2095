"""A picture of one run: queue lengths Q per level, B and D; each robot's battery and status;
cumulative completion, over simulated time (``python -m desim.scenario --plot FILE.png``,
``python -m desim.trace plot TRACE``).

The plant is run in slices of ``every_s`` simulated seconds (:meth:`Simulation.advance`,
which leaves the same trace as one :meth:`Simulation.run`) and sampled between them through
its public methods; a recorded trace is pictured by running its scenario, allocator and seed
again and checking that the run's digest is the trace's (one seed, one trace).
"""

from __future__ import annotations

import copy
from dataclasses import dataclass, field
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np

from desim.records import Status
from desim.trace import InspectEnd, TaskArrived

if TYPE_CHECKING:
    from desim.sim import Simulation

__all__ = ["RunSamples", "plot_run", "sample_run"]

#: A robot's status as a row of the status strip (its order is the legend's).
STATUS_ORDER = tuple(s.value for s in Status)


@dataclass
class RunSamples:
    """What a run looked like every ``every_s`` simulated seconds."""

    every_s: float
    t: list[float] = field(default_factory=list)
    queue: list[tuple[int, ...]] = field(default_factory=list)  # Q_1..Q_K waiting
    backlog: list[int] = field(default_factory=list)  # B: tasks in the system
    deficit: list[float] = field(default_factory=list)  # D (Wh)
    battery: list[list[float]] = field(default_factory=list)  # per robot, fraction
    status: list[list[str]] = field(default_factory=list)  # per robot
    completed: list[int] = field(default_factory=list)
    generated: list[int] = field(default_factory=list)

    _completed: int = 0
    _generated: int = 0

    def feed(self, ev: Any) -> None:
        """A trace record of the run (a recorder listener): counts arrivals and completions."""
        if isinstance(ev, TaskArrived):
            self._generated += 1
        elif isinstance(ev, InspectEnd) and ev.completed:
            self._completed += 1

    def take(self, sim: Simulation) -> None:
        """Record the plant's state now: Q per level, backlog, deficit and each robot's battery and status."""
        now = sim.now
        cap = sim.scenario.robots.battery_wh
        self.t.append(now)
        self.queue.append(tuple(sim.queue.lengths()))
        self.backlog.append(len(sim.tasks))
        self.deficit.append(copy.copy(sim.deficit).value(now))  # a copy: no slot is closed
        self.battery.append([sim.battery_now(r) / cap for r in sim.robots])
        self.status.append([r.status.value for r in sim.robots])
        self.completed.append(self._completed)
        self.generated.append(self._generated)


def sample_run(sim: Simulation, policy: Any, every_s: float | None = None) -> RunSamples:
    """Run ``sim`` to its horizon with ``policy`` (already reset), sampled every ``every_s``
    simulated seconds (default: one slot, at least 1/400 of the horizon)."""
    horizon = sim.horizon_s
    step = every_s or max(sim.scenario.horizon.slot_s, horizon / 400.0)
    samples = RunSamples(step)
    sim.recorder.listen(samples.feed)
    samples.take(sim)
    t = 0.0
    while not sim.finished:
        t = min(t + step, horizon)
        sim.advance(t, policy)
        samples.take(sim)
        if t >= horizon:
            break
    if not sim.finished:
        sim.run(policy)
    return samples


def plot_run(samples: RunSamples, path: str | Path, title: str) -> Path:
    """Write the picture of ``samples`` to ``path`` (PNG): Q per level, B and D; battery per
    robot; status per robot (a strip each); cumulative completion."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    from matplotlib.colors import ListedColormap
    from matplotlib.patches import Patch

    minutes = np.asarray(samples.t) / 60.0
    robots = len(samples.battery[0]) if samples.battery else 0
    fig, axes = plt.subplots(
        4, 1, figsize=(9.0, 9.5), sharex=True,
        gridspec_kw={"height_ratios": [1.2, 1.0, max(0.6, 0.18 * robots), 0.9]},
    )  # fmt: skip
    ax = axes[0]
    queue = np.asarray(samples.queue)
    for k in range(queue.shape[1]):
        ax.step(minutes, queue[:, k], where="post", label=f"Q{k + 1}")
    ax.step(minutes, samples.backlog, where="post", color="k", lw=1.6, label="B (in system)")
    ax.set_ylabel("tasks")
    right = ax.twinx()
    right.plot(minutes, samples.deficit, color="0.5", ls="--", label="D (Wh)")
    right.set_ylabel("D (Wh)")
    lines = ax.get_legend_handles_labels()
    more = right.get_legend_handles_labels()
    ax.legend(lines[0] + more[0], lines[1] + more[1], fontsize=8, ncol=5, loc="upper left",
              bbox_to_anchor=(0.0, 1.22), frameon=False)  # fmt: skip
    ax.grid(alpha=0.3)
    ax = axes[1]
    battery = 100.0 * np.asarray(samples.battery)
    for i in range(robots):
        ax.plot(minutes, battery[:, i], lw=1.2, label=f"r{i}")
    ax.set_ylabel("battery (%)")
    ax.set_ylim(0, 100)
    ax.grid(alpha=0.3)
    if robots <= 12:
        ax.legend(fontsize=7, ncol=min(robots, 6), loc="lower left", frameon=False)
    ax = axes[2]
    # Okabe-Ito, the live view's status colours (web_viewer.frames.ROBOT_COLORS)
    palette = {
        "idle": "#000000", "travelling": "#0072B2", "inspecting": "#009E73",
        "to_dock": "#F0E442", "queued": "#E69F00", "charging": "#56B4E9", "failed": "#D55E00",
    }  # fmt: skip
    codes = np.array([[STATUS_ORDER.index(s) for s in row] for row in samples.status]).T
    cmap = ListedColormap([palette.get(s, "#999999") for s in STATUS_ORDER])
    edges = np.append(minutes, minutes[-1] + samples.every_s / 60.0)
    ax.pcolormesh(edges, np.arange(robots + 1), codes, cmap=cmap, vmin=-0.5,
                  vmax=len(STATUS_ORDER) - 0.5, shading="flat")  # fmt: skip
    ax.set_yticks(np.arange(robots) + 0.5, [f"r{i}" for i in range(robots)], fontsize=7)
    ax.invert_yaxis()
    ax.set_ylabel("status")
    handles = [Patch(color=palette[s], label=s.replace("_", " ")) for s in STATUS_ORDER]
    ax.legend(handles=handles, fontsize=7, ncol=len(handles), loc="upper left",
              bbox_to_anchor=(0.0, -0.02), frameon=False)  # fmt: skip
    ax = axes[3]
    ax.step(minutes, samples.completed, where="post", label="completed")
    ax.step(minutes, samples.generated, where="post", color="0.5", ls="--", label="generated")
    ax.set_ylabel("tasks (cumulative)")
    ax.set_xlabel("simulated time (min)")
    ax.legend(fontsize=8, loc="upper left", frameon=False)
    ax.grid(alpha=0.3)
    fig.suptitle(title, fontsize=10)
    fig.tight_layout()
    out = Path(path)
    out.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(out, dpi=100, metadata={"Software": None})
    plt.close(fig)
    return out


def trace_main(argv: list[str] | None = None) -> int:
    """``python -m desim.trace plot TRACE [--out FILE.png]``: the picture of a recorded run,
    drawn by running its scenario, allocator and seed again (the digest must match)."""
    import hashlib
    import sys

    from desim.errors import PolicyError, ScenarioError
    from desim.options import CommandParser, status
    from desim.policy import make_policy
    from desim.scenario import builtin_names, load_scenario, scenario_digest, with_overrides
    from desim.trace import Recorder, RunStart, read_trace

    p = CommandParser(prog="python -m desim.trace", description="tools for a recorded trace")
    sub = p.add_subparsers(dest="command", required=True)
    plot = sub.add_parser("plot", help="draw a recorded run over time (PNG)")
    plot.add_argument("trace", help="a trace written by python -m desim.scenario --trace")
    plot.add_argument("--out", default=None, help="the PNG to write (default: TRACE with .png)")
    plot.add_argument(
        "--scenario", default=None, help="the scenario file it ran on, if not a built-in one"
    )
    args = p.parse_args(argv)
    out = args.out or str(Path(args.trace).with_suffix(".png"))
    try:
        try:
            data = Path(args.trace).read_bytes()
            start = next(iter(read_trace(args.trace)))
        except OSError as err:
            raise ScenarioError(f"{args.trace}: cannot read it ({err.strerror})") from None
        except (ValueError, StopIteration) as err:
            raise ScenarioError(f"{args.trace}: not a trace ({err})") from None
        if not isinstance(start, RunStart):
            raise ScenarioError(f"{args.trace}: does not start with run_start")
        name = args.scenario or start.scenario
        if args.scenario is None and name not in builtin_names():
            raise ScenarioError(f"--scenario: the trace ran on '{name}'; pass its file")
        scenario = load_scenario(name)
        slots = round(start.horizon_s / start.slot_s) if start.slot_s > 0 else 0
        if slots >= 1 and slots != scenario.horizon.horizon_slots:
            scenario = with_overrides(scenario, **{"horizon.horizon_slots": slots})
        if start.robots != scenario.robots.count:
            scenario = with_overrides(scenario, **{"robots.count": start.robots})
        if start.scenario_digest and start.scenario_digest != scenario_digest(scenario):
            raise ScenarioError(
                f"{args.trace}: ran on a variant of scenario '{name}' (its digest differs); "
                "draw it with python -m desim.scenario ... --plot FILE.png"
            )
        allocator = start.allocator or scenario.policy
        status(f"re-running {name} with {allocator}, seed {start.seed} to draw it ...")
        policy = make_policy(allocator, scenario)
        policy.reset(start.seed)
        from desim.sim import Simulation

        recorder = Recorder(keep=False, allocator=allocator)
        sim = Simulation(scenario, seed=start.seed, recorder=recorder)
        samples = sample_run(sim, policy)
        recorder.close()
        if recorder.digest() != hashlib.sha256(data).hexdigest():
            raise ScenarioError(
                f"{args.trace}: running scenario '{name}' with {allocator}, seed {start.seed} "
                "again gives another trace (a twin run, a snapshot, another version?)"
            )
        title = f"{name}: {allocator}, seed {start.seed}, {scenario.robots.count} robots"
        print(f"wrote {plot_run(samples, out, title)}")
        return 0
    except (ScenarioError, PolicyError) as err:
        print(f"error: {err}", file=sys.stderr)
        return 2
