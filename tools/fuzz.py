"""Seeded fuzzing of every input the project reads (issue 15).

    python tools/fuzz.py [--kinds scenario,map,trace,snapshot,checkpoint,runs] [--n 100]
                         [--seed 1] [--timeout 10] [--workers 1]

Each kind starts from a valid input and mutates it (fields set to junk, numbers scaled,
lines dropped, duplicated, swapped or cut, bytes flipped), ``--n`` inputs per kind, each drawn
from ``random.Random(f"{seed}:{kind}:{i}")`` so a round repeats exactly. Every input goes
through the path the command line takes, in a worker process with a per-input ``--timeout``
(a worker that overruns is killed and counted as a hang; a worker imports everything and
builds its valid inputs before the clock of its first input starts):

- ``scenario``: a TOML file (written with tomli-w, or its text cut or edited) run by
  ``desim.cli.main([--scenario F --json --horizon-slots K])`` with K slots covering at most one
  simulated hour, so a valid but long run is not taken for a hang;
- ``map``: a MovingAI map (random-32-32-10) edited as text, run as ``station.map`` of a small
  scenario through ``desim.cli.main``;
- ``trace``: a format-2 trace (and its format-1 form) edited line by line, read as
  ``python -m web_viewer --trace F`` reads it (``web_viewer.cli.load_timeline``), then frames;
- ``snapshot``: a snapshot's JSON with leaves replaced, deleted or scaled, through
  ``from_dict`` and ``Simulation.from_snapshot``, run to the horizon when accepted;
- ``checkpoint``: a shipped checkpoint with fields, args and weights changed (or its bytes
  flipped or cut), loaded by ``LearnedPolicy``, which then answers one decision;
- ``runs``: a randomised run of ``tiny`` with faults, preemption and ``drop_late``, checked
  for task conservation and for an identical continuation from a snapshot at a random instant.

The timeout counts the worker's CPU seconds on the input (Linux: ``/proc/PID/stat``; elsewhere
wall seconds), so that a machine shared with other work does not turn a slow input into a
"hang"; ``--wall-timeout`` (default 6 x ``--timeout``) also catches a worker that blocks
without computing.

Outcomes: ``ok`` (accepted and ran), ``refused`` (the one documented error: exit status 2 and
one line ``error: ...`` from a command, or ScenarioError / TraceError / SnapshotError /
CheckpointError), ``traceback`` (anything else), ``hang`` (over the timeout), ``mismatch`` /
``lost`` (runs only). The last line is ``ratio: R (clean / tried)``, R the share handled cleanly (ok or refused).
"""

from __future__ import annotations

import argparse
import contextlib
import copy
import io
import json
import multiprocessing as mp
import os
import random
import sys
import tempfile
import time
import tomllib
import traceback
from collections import Counter
from pathlib import Path
from typing import Any

ROOT = Path(__file__).resolve().parents[1]
if str(ROOT) not in sys.path:
    sys.path.insert(0, str(ROOT))

KINDS = ("scenario", "map", "trace", "snapshot", "checkpoint", "runs")
CLEAN = ("ok", "refused")

from desim.testing import JUNK, mutate_lines, mutate_text, mutate_tree  # noqa: E402, F401


# ---------------------------------------------------------------------- bases
class Bases:
    """The valid inputs each kind starts from (built once per worker)."""

    def __init__(self, work: Path):
        self.work = work
        from desim.scenario import load_scenario

        self.tiny = load_scenario("tiny")
        self.layout = str(self.tiny.resolve("tiny.txt", "layouts"))
        src = Path(str(self.tiny.base_dir), "tiny.toml")
        data = tomllib.loads(src.read_text())
        data["station"]["layout"] = self.layout
        data["tasks"]["drop_late"] = True
        data["tasks"]["routine_deadline_s"] = 300.0
        data["faults"] = {"mtbf_s": 900.0, "repair_s": 200.0}
        self.scenario_data = data
        self.map_text = (ROOT / "tests" / "data" / "movingai" / "random-32-32-10.map").read_text()
        self._trace: list[str] | None = None
        self._snapshot: tuple[Any, dict] | None = None
        self._checkpoint: dict | None = None

    def warm(self) -> None:
        """Build every base and import every module a case uses, before any input is timed."""
        import tomli_w  # noqa: F401

        import agents.learned_policy  # noqa: F401
        import web_viewer.cli  # noqa: F401

        self.trace_lines()
        self.snapshot()
        self.checkpoint()

    def trace_lines(self) -> list[str]:
        if self._trace is None:
            from desim.cli import main

            path = self.work / "base.jsonl"
            with contextlib.redirect_stdout(io.StringIO()):
                main(
                    ["--scenario", "tiny", "--seed", "3", "--policy", "greedy"]
                    + ["--trace", str(path), "--json"]
                )
            self._trace = path.read_text().splitlines()
        return self._trace

    def snapshot(self) -> tuple[Any, dict]:
        if self._snapshot is None:
            from desim.policy import make_policy
            from desim.scenario import with_overrides
            from desim.sim import Simulation
            from desim.snapshot import to_dict

            sc = with_overrides(
                self.tiny,
                **{
                    "robots.count": 4,
                    "robots.battery_wh": 12.0,
                    "tasks.preempt": True,
                    "tasks.routine_rate_per_min": 1.5,
                    "faults.mtbf_s": 900.0,
                    "faults.repair_s": 200.0,
                    "horizon.horizon_slots": 30,
                },
            )
            sim = Simulation(sc, seed=3)
            sim.advance(900.0, make_policy("greedy", sc))
            self._snapshot = (sc, json.loads(json.dumps(to_dict(sim.snapshot()))))
        return self._snapshot

    def checkpoint(self) -> dict:
        if self._checkpoint is None:
            import torch

            path = ROOT / "agents" / "checkpoints" / "dtppo-gas_station.pt"
            self._checkpoint = torch.load(path, map_location="cpu", weights_only=True)
        return self._checkpoint


# ---------------------------------------------------------------------- one input per kind
def _cli(argv: list[str]) -> str:
    """Run the scenario command in-process as ``python -m desim.scenario`` would."""
    from desim.cli import main

    out, err = io.StringIO(), io.StringIO()
    with contextlib.redirect_stdout(out), contextlib.redirect_stderr(err):
        code = main(argv)
    text = err.getvalue()
    if code == 0:
        json.loads(out.getvalue(), parse_constant=_no_constant)  # strict JSON
        return "ok"
    if code == 2 and text.startswith("error: ") and text.count("\n") == 1 and len(text) < 2000:
        return "refused"
    raise AssertionError(f"exit {code} with {text[:300]!r}")


def _no_constant(name: str) -> Any:
    raise AssertionError(f"--json printed {name}")


def _run_scenario_file(path: Path) -> str:
    from desim.errors import ScenarioError
    from desim.scenario import load_scenario

    try:
        sc = load_scenario(str(path))
    except ScenarioError:
        return _cli(["--scenario", str(path), "--json"])  # must refuse the same way
    slots = max(1, min(sc.horizon.horizon_slots, int(3600 // sc.horizon.slot_s)))
    return _cli(["--scenario", str(path), "--json", "--horizon-slots", str(slots)])


def case_scenario(b: Bases, rng: random.Random, path: Path) -> str:
    import tomli_w

    data = mutate_tree(b.scenario_data, rng, [j for j in JUNK if j != {}])
    try:
        text = tomli_w.dumps(data)
    except (TypeError, ValueError):
        text = tomli_w.dumps(b.scenario_data)
    if rng.random() < 0.2:
        text = mutate_text(text, rng, "=[]\"'.#\n 0123456789abcdefxyz-+")
    path.write_text(text)
    return _run_scenario_file(path)


def case_map(b: Bases, rng: random.Random, path: Path) -> str:
    import tomli_w

    if rng.random() < 0.5:  # cells changed to other map characters: the shape holds
        lines = b.map_text.split("\n")
        for _ in range(rng.choice([1, 5, 50, 500])):
            r = rng.randrange(4, 4 + 32)
            c = rng.randrange(32)
            lines[r] = lines[r][:c] + rng.choice("..@@TGSW") + lines[r][c + 1 :]
        text = "\n".join(lines)
    else:
        text = mutate_text(b.map_text, rng, ".@TGSW O\n\r\t9x\x00\x7f\u00e9")
    path.write_text(text)
    data = copy.deepcopy(b.scenario_data)
    data["station"] = {"map": str(path), "n_points": 10, "n_docks": 2}
    data["tasks"]["kinds"] = {"gauge_reading": {"service_s": 60.0, "inspect_wh": 1.0}}
    toml = path.with_suffix(".toml")
    toml.write_text(tomli_w.dumps(data))
    return _run_scenario_file(toml)


def case_trace(b: Bases, rng: random.Random, path: Path) -> str:
    from desim.errors import ScenarioError
    from web_viewer.cli import load_timeline

    lines = b.trace_lines()
    if rng.random() < 0.5:  # the same trace as format 1 wrote it
        lines = [_v1_line(line) for line in lines]
    path.write_text("".join(line + "\n" for line in mutate_lines(lines, rng)))
    try:
        timeline = load_timeline(str(path), None)
    except ScenarioError as err:
        assert "\n" not in str(err)
        return "refused"
    for k in range(5):
        timeline.frame_at(timeline.t_start + (timeline.t_end - timeline.t_start) * k / 4)
    timeline.history(samples=10)
    return "ok"


def _v1_line(line: str) -> str:
    obj = json.loads(line)
    for key in ("trace_format", "allocator", "scenario_digest", "trace_digest"):
        obj.pop(key, None)
    return json.dumps(obj, sort_keys=True, separators=(",", ":"))


def case_snapshot(b: Bases, rng: random.Random, path: Path) -> str:
    from desim.errors import SnapshotError
    from desim.policy import make_policy
    from desim.sim import Simulation
    from desim.snapshot import from_dict

    sc, data = b.snapshot()
    junk = [*JUNK, {"float": "inf"}, {"float": "nan"}, [0, 0], [[0, 0]]]
    try:
        sim = Simulation.from_snapshot(from_dict(mutate_tree(data, rng, junk)), sc)
    except SnapshotError as err:
        assert "\n" not in str(err)
        return "refused"
    sim.run(make_policy("greedy", sc))
    assert sim.finished
    return "ok"


def case_checkpoint(b: Bases, rng: random.Random, path: Path) -> str:
    import torch

    from agents.checkpoints import CheckpointError
    from agents.learned_policy import LearnedPolicy
    from desim.scenario import load_scenario
    from desim.sim import Simulation

    data = copy.deepcopy(b.checkpoint())
    op = rng.randrange(4)
    if op == 0:  # a field
        key = rng.choice(sorted(data))
        data[key] = copy.deepcopy(rng.choice([*JUNK, None, 10**7, "{}", "[1]", '{"a": 1}']))
    elif op == 1:  # a weight tensor
        net = rng.choice([k for k in ("actor", "critic") if k in data])
        name = rng.choice(sorted(data[net]))
        t = data[net][name]
        data[net][name] = rng.choice(
            [
                torch.full_like(t, float("nan")),
                torch.full_like(t, float("inf")),
                torch.zeros(tuple(s + 1 for s in t.shape)),
                t.to(torch.int64),
                t.flatten(),
                "not a tensor",
            ]
        )
    elif op == 2:  # a key removed
        del data[rng.choice(sorted(data))]
    torch.save(data, path)
    if op == 3:  # the file's bytes
        raw = bytearray(path.read_bytes())
        for _ in range(rng.randint(1, 8)):
            raw[rng.randrange(len(raw))] = rng.randrange(256)
        if rng.random() < 0.5:
            raw = raw[: rng.randrange(len(raw))]
        path.write_bytes(bytes(raw))
    sc = load_scenario("gas_station")
    try:
        policy = LearnedPolicy(path, sc)
    except CheckpointError as err:
        assert "\n" not in str(err)
        return "refused"
    sim = Simulation(sc, seed=1)
    decision = sim.run_until_decision()
    assert decision is not None
    action = policy.act(decision)
    assert decision.mask[action]
    return "ok"


def case_runs(b: Bases, rng: random.Random, path: Path) -> str:
    """A randomised run (faults, preemption, drop_late): tasks conserved, and a snapshot at a
    random instant continues exactly like the original."""
    import dataclasses

    from desim.policy import make_policy
    from desim.scenario import with_overrides
    from desim.sim import Simulation
    from desim.trace import canonical_line

    sc = with_overrides(
        b.tiny,
        **{
            "robots.count": rng.randint(1, 5),
            "robots.battery_wh": rng.choice([12.0, 30.0, 60.0]),
            "tasks.preempt": rng.random() < 0.7,
            "tasks.drop_late": rng.random() < 0.7,
            "tasks.routine_deadline_s": rng.choice([None, 60.0, 300.0]),
            "tasks.routine_rate_per_min": rng.choice([0.5, 1.5, 3.0]),
            "faults.mtbf_s": rng.choice([None, 300.0, 900.0]),
            "faults.repair_s": rng.choice([60.0, 200.0]),
            "horizon.horizon_slots": rng.randint(5, 40),
        },
    )
    seed = rng.randrange(10**6)
    policy_name = rng.choice(["greedy", "random"])
    sim = Simulation(sc, seed=seed)
    pol = make_policy(policy_name, sc)
    pol.reset(seed)
    sim.advance(rng.uniform(0, sc.horizon.horizon_s), pol)
    restored = Simulation.from_snapshot(sim.snapshot(), sc, station=sim.station)
    pol2 = copy.deepcopy(pol)
    header = ("run_start", "task_carried")

    def rest(s: Simulation, p: Any) -> list[str]:
        n0 = len(s.recorder.events)
        s.run(p)
        return [
            canonical_line(dataclasses.replace(e, trace_digest="") if e.kind == "run_end" else e)
            for e in s.recorder.events[n0:]
            if e.kind not in header
        ]

    if rest(sim, pol) != rest(restored, pol2):
        return "mismatch"
    m = sim.metrics()
    open_tasks = len(sim.tasks)
    if m.generated != m.completed + m.dropped + open_tasks or sim.generated != (
        sim.completed + m.dropped + open_tasks
    ):
        return "lost"
    return "ok"


CASES = {
    "scenario": case_scenario,
    "map": case_map,
    "trace": case_trace,
    "snapshot": case_snapshot,
    "checkpoint": case_checkpoint,
    "runs": case_runs,
}


# ---------------------------------------------------------------------- workers
def _worker(conn: Any, seed: int) -> None:
    import warnings

    warnings.simplefilter("ignore")
    work = Path(tempfile.mkdtemp(prefix="gastwin-fuzz-"))
    bases = Bases(work)
    bases.warm()
    conn.send("ready")  # the per-input clock starts only now (imports and bases are slow)
    while True:
        job = conn.recv()
        if job is None:
            return
        kind, i = job
        rng = random.Random(f"{seed}:{kind}:{i}")
        try:
            outcome = CASES[kind](bases, rng, work / f"{kind}-{i}.in")
            detail = ""
        except Exception:  # noqa: BLE001 - what the fuzz is looking for
            outcome = "traceback"
            detail = traceback.format_exc(limit=6)
        conn.send((outcome, detail))


def cpu_seconds(pid: int) -> float | None:
    """CPU seconds (user + system) that process ``pid`` has used, or None where unknown."""
    try:
        fields = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()
    except (OSError, IndexError):
        return None
    return (int(fields[11]) + int(fields[12])) / _CLK_TCK


_CLK_TCK = float(os.sysconf("SC_CLK_TCK")) if hasattr(os, "sysconf") else 100.0


class Pool:
    """Worker processes with a per-input timeout: an overrunning worker is killed."""

    def __init__(self, workers: int, seed: int):
        self.seed = seed
        self.ctx = mp.get_context("spawn")
        self.slots = [self._spawn() for _ in range(workers)]

    def _spawn(self, ready_timeout: float = 600.0) -> tuple[Any, Any]:
        parent, child = self.ctx.Pipe()
        proc = self.ctx.Process(target=_worker, args=(child, self.seed), daemon=True)
        proc.start()
        if not parent.poll(ready_timeout) or parent.recv() != "ready":
            proc.kill()
            raise RuntimeError("a fuzz worker did not start")
        return proc, parent

    def run(self, jobs: list[tuple[str, int]], timeout: float, report, wall: float) -> None:
        """Run ``jobs``; one over ``timeout`` CPU seconds (or ``wall`` seconds) is a hang."""
        pending = list(reversed(jobs))
        busy: dict[int, tuple[tuple[str, int], float, float | None]] = {}
        while pending or busy:
            for k, (proc, conn) in enumerate(self.slots):
                if k not in busy and pending:
                    job = pending.pop()
                    conn.send(job)
                    busy[k] = (job, time.monotonic(), cpu_seconds(proc.pid))
            time.sleep(0.002)
            for k in list(busy):
                proc, conn = self.slots[k]
                job, t0, cpu0 = busy[k]
                if conn.poll():
                    outcome, detail = conn.recv()
                    report(job, outcome, detail)
                    del busy[k]
                    continue
                spent = time.monotonic() - t0
                cpu = cpu_seconds(proc.pid)
                used = cpu - cpu0 if cpu is not None and cpu0 is not None else spent
                if used > timeout or spent > wall or not proc.is_alive():
                    hung = proc.is_alive()
                    proc.kill()
                    proc.join()
                    why = f"{used:.1f} s CPU, {spent:.1f} s wall" if hung else "worker died"
                    report(job, "hang" if hung else "traceback", why)
                    self.slots[k] = self._spawn()
                    del busy[k]

    def close(self) -> None:
        for proc, conn in self.slots:
            with contextlib.suppress(OSError):
                conn.send(None)
            proc.join(5)
            if proc.is_alive():
                proc.kill()


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--kinds", default=",".join(KINDS), help=f"comma list of {', '.join(KINDS)}")
    p.add_argument("--n", type=int, default=100, help="inputs per kind")
    p.add_argument("--start", type=int, default=0, help="index of the first input")
    p.add_argument("--seed", type=int, default=1)
    p.add_argument("--timeout", type=float, default=10.0, help="CPU seconds per input (10)")
    p.add_argument(
        "--wall-timeout", type=float, default=None, help="wall seconds per input (6 x --timeout)"
    )
    p.add_argument("--workers", type=int, default=1)
    p.add_argument("--show", type=int, default=3, help="failures printed in full per kind")
    args = p.parse_args(argv)
    kinds = [k.strip() for k in args.kinds.split(",") if k.strip()]
    unknown = [k for k in kinds if k not in CASES]
    if unknown or args.n < 0 or args.timeout <= 0 or args.workers < 1:
        print(f"error: bad arguments ({unknown or 'n, timeout or workers'})", file=sys.stderr)
        return 2
    counts: dict[str, Counter] = {k: Counter() for k in kinds}
    shown: Counter = Counter()

    def report(job: tuple[str, int], outcome: str, detail: str) -> None:
        kind, i = job
        counts[kind][outcome] += 1
        if outcome not in CLEAN and shown[kind] < args.show:
            shown[kind] += 1
            print(f"--- {kind} #{i}: {outcome}\n{detail}", file=sys.stderr, flush=True)

    jobs = [(k, i) for i in range(args.start, args.start + args.n) for k in kinds]
    t0 = time.monotonic()
    pool = Pool(args.workers, args.seed)
    try:
        pool.run(jobs, args.timeout, report, args.wall_timeout or 6.0 * args.timeout)
    finally:
        pool.close()
    tried = sum(sum(c.values()) for c in counts.values())
    clean = sum(c[o] for c in counts.values() for o in CLEAN)
    print(
        f"seed {args.seed}, inputs {args.start}..{args.start + args.n - 1} per kind, "
        f"timeout {args.timeout:g} s CPU, {time.monotonic() - t0:.0f} s"
    )
    for kind in kinds:
        parts = ", ".join(f"{o} {n}" for o, n in sorted(counts[kind].items()))
        print(f"{kind}: {parts}")
    print(f"ratio: {clean / tried if tried else 1.0:.4f} ({clean} / {tried})")
    return 0 if clean == tried else 1


if __name__ == "__main__":
    raise SystemExit(main())
