"""The master's durable state (desim.fleet.store): refused stores, and kill -9 of the master at
random instants then the same command again, over a real Mosquitto."""

from __future__ import annotations

import json
import os
import re
import signal
import sqlite3
import subprocess
import sys
import threading
import time
from datetime import UTC, datetime, timedelta

import numpy as np
import pytest

from desim.fleet.bus import BrokerAddress, EmulatorNode
from desim.fleet.common import SimClock
from desim.fleet.emulator import FleetEmulator
from desim.fleet.messages import iso_timestamp, parse_timestamp
from desim.policy import make_policy
from desim.scenario import load_scenario, with_run_options
from desim.station import build_station
from tests.desim.fleet.conftest import Recorder
from tests.desim.fleet.test_bus import _env


def _master_cmd(url, store, epoch, slots, speed, seed, *extra):
    return [
        sys.executable,
        "-m",
        "desim.fleet",
        "master",
        "--broker",
        url,
        "--scenario",
        "gas_station",
        "--seed",
        str(seed),
        "--speed",
        str(speed),
        "--epoch",
        epoch,
        "--policy",
        "greedy",
        "--store",
        str(store),
        "--json",
        *(["--horizon-slots", str(slots)] if slots is not None else []),
        *extra,
    ]


def _check_bus(msgs):
    """No orderId carries two different orders; the master's header ids keep increasing per
    AGV and topic; no task is inspected to the end twice."""
    orders: dict[str, tuple] = {}
    last: dict[tuple[str, str], int] = {}
    finished: dict[int, set[str]] = {}
    for t, m in msgs:
        sub = t.rsplit("/", 1)[-1]
        if sub in ("order", "instantActions"):
            key = (m["serialNumber"], sub)
            assert m["headerId"] > last.get(key, -1), (key, m["headerId"], last.get(key))
            last[key] = m["headerId"]
        if sub == "order":
            shape = (
                m["serialNumber"],
                tuple(n["nodeId"] for n in m["nodes"]),
                tuple(a["actionId"] for n in m["nodes"] for a in n["actions"]),
            )
            assert orders.setdefault(m["orderId"], shape) == shape, m["orderId"]
        if sub == "state":
            for a in m["actionStates"]:
                hit = re.search(r"-inspect-t(\d+)$", a["actionId"])
                if hit and a["actionStatus"] == "FINISHED":
                    finished.setdefault(int(hit.group(1)), set()).add(a["actionId"])
    twice = {k: v for k, v in finished.items() if len(v) > 1}
    assert twice == {}, twice
    return orders, finished


def _kill_and_restart(mosquitto, tmp_path, kills: int, slots: int, speed: float, seed: int):
    sc = with_run_options(load_scenario("gas_station"), horizon_slots=slots)
    start = datetime.now(UTC) + timedelta(seconds=4)  # the first master is up by then
    epoch = iso_timestamp(start)
    store = tmp_path / "master.sqlite"
    rec = Recorder(mosquitto.url)
    emu = EmulatorNode(
        FleetEmulator(sc, seed, SimClock(speed, start), station=build_station(sc)),
        BrokerAddress.parse(mosquitto.url),
    )
    horizon = sc.horizon.horizon_s
    t = threading.Thread(target=emu.run, args=(horizon + 3 * speed,), daemon=True)
    t.start()
    rng = np.random.default_rng(seed)
    cmd = _master_cmd(mosquitto.url, store, epoch, slots, speed, seed)
    runs = 0
    try:
        for _ in range(kills):
            before = _stored_now(store)
            proc = subprocess.Popen(cmd, env=_env(), stdout=subprocess.PIPE, stderr=subprocess.PIPE)
            runs += 1
            # a random instant of its run: once it has committed (connected, dispatching)
            end = time.monotonic() + 90
            while _stored_now(store) <= before and time.monotonic() < end:
                assert proc.poll() is None, proc.stderr.read()[-2000:]
                time.sleep(0.05)
            time.sleep(float(rng.uniform(0.0, 2.0)))
            proc.send_signal(signal.SIGKILL)
            proc.wait(10)
            assert proc.returncode == -signal.SIGKILL, proc.stderr.read()[-2000:]
        final = subprocess.run(cmd, env=_env(), capture_output=True, text=True, timeout=600)
    finally:
        emu.stop()
        t.join(15)
        rec.close()
    assert final.returncode == 0, final.stderr[-3000:]
    s = json.loads(final.stdout)
    return s, rec.decoded(), store, runs


def _stored_now(store) -> float:
    """The simulated time the store has committed (-1 before the first commit)."""
    if not store.exists():
        return -1.0
    try:
        with sqlite3.connect(f"file:{store}?mode=ro", uri=True, timeout=5) as db:
            row = db.execute("SELECT data FROM state WHERE key = 'now'").fetchone()
    except sqlite3.OperationalError:
        return -1.0
    return float(row[0]) if row else -1.0


def _check_store(store, s):
    with sqlite3.connect(store) as db:
        rows = dict(db.execute("SELECT id, state FROM tasks"))
    assert sorted(rows) == list(range(s["generated"])), "a task is missing from the store"
    done = sum(1 for v in rows.values() if v == "done")
    dropped = sum(1 for v in rows.values() if v == "dropped")
    assert (done, dropped, len(rows) - done - dropped) == (s["completed"], s["dropped"], s["open"])


@pytest.mark.slow
def test_kill_minus_nine_at_random_instants_loses_nothing(mosquitto, tmp_path):
    s, msgs, store, runs = _kill_and_restart(
        mosquitto, tmp_path, kills=3, slots=20, speed=30, seed=3
    )
    assert s["accounted"], s
    assert s["counts"]["restarts"] == runs and s["counts"]["readopted"] >= 4
    assert s["generated"] >= 3 and s["completed"] >= 1
    _check_bus(msgs)
    _check_store(store, s)


@pytest.mark.slow
def test_kill_minus_nine_at_twenty_random_instants(mosquitto, tmp_path):
    s, msgs, store, runs = _kill_and_restart(
        mosquitto, tmp_path, kills=20, slots=80, speed=20, seed=5
    )
    assert s["accounted"] and s["counts"]["restarts"] == runs == 20, s
    _check_bus(msgs)
    _check_store(store, s)


# ---------------------------------------------------------------------- refused stores
def _run_master(store, *extra, scenario="gas_station", seed=1):
    cmd = [
        sys.executable,
        "-m",
        "desim.fleet",
        "master",
        "--broker",
        "mqtt://127.0.0.1:1",
        "--connect-timeout-s",
        "1",
        "--scenario",
        scenario,
        "--seed",
        str(seed),
        "--store",
        str(store),
        "--horizon-slots",
        "2",
        *extra,
    ]
    return subprocess.run(cmd, env=_env(), capture_output=True, text=True, timeout=120)


def _one_error(r, *words):
    lines = [ln for ln in r.stderr.splitlines() if ln.startswith("error:")]
    assert r.returncode == 2 and len(lines) == 1 and "Traceback" not in r.stderr, r.stderr[-2000:]
    for w in words:
        assert w in lines[0], lines[0]
    return lines[0]


def test_a_store_of_another_run_or_damaged_is_refused_never_replaced(tmp_path):
    store = tmp_path / "m.sqlite"
    r = _run_master(store)  # no broker: the store is made, then the connection fails
    _one_error(r, "could not connect")
    assert store.exists()
    before = store.read_bytes()
    _one_error(_run_master(store, seed=2), "--store", "seed")
    _one_error(_run_master(store, scenario="gas_station_heavy"), "--store", "scenario")
    _one_error(_run_master(store, "--robots", "2"), "--store")
    _one_error(_run_master(store, "--speed", "3"), "--speed")
    assert store.read_bytes() == before  # refused, not touched
    garbage = tmp_path / "g.sqlite"
    garbage.write_bytes(os.urandom(4096))
    _one_error(_run_master(garbage), "--store", "g.sqlite")
    assert garbage.stat().st_size == 4096
    empty = tmp_path / "e.sqlite"
    empty.write_bytes(b"")
    _one_error(_run_master(empty), "--store", "empty")
    truncated = tmp_path / "t.sqlite"
    truncated.write_bytes(before[: len(before) // 2])
    _one_error(_run_master(truncated), "--store")
    with sqlite3.connect(store) as db:
        db.execute("UPDATE meta SET value = json_set(value, '$.format', 99) WHERE key = 'identity'")
    _one_error(_run_master(store), "--store", "format 99")


def test_without_horizon_it_runs_until_sigterm_then_commits_and_prints_its_summary(
    mosquitto, tmp_path
):
    epoch = iso_timestamp(datetime.now(UTC))
    cmd = _master_cmd(mosquitto.url, tmp_path / "s.sqlite", epoch, None, 30, 1)
    rec = Recorder(mosquitto.url, topics=("gastwin/v1/summary",))
    proc = subprocess.Popen(
        cmd, env=_env(), stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True
    )
    end = time.monotonic() + 90
    while _stored_now(tmp_path / "s.sqlite") < 30.0 and time.monotonic() < end:
        assert proc.poll() is None, proc.stderr.read()[-2000:]  # a service: no horizon
        time.sleep(0.1)
    assert proc.poll() is None
    proc.send_signal(signal.SIGTERM)
    out, err = proc.communicate(timeout=30)
    rec.close()
    assert proc.returncode == 0, err[-2000:]
    s = json.loads(out)
    assert s["accounted"] and s["t_s"] > 30
    assert [m for _, m in rec.decoded()] and rec.decoded()[-1][1]["generated"] == s["generated"]
    with sqlite3.connect(tmp_path / "s.sqlite") as db:
        now = json.loads(db.execute("SELECT data FROM state WHERE key = 'now'").fetchone()[0])
    assert now == pytest.approx(s["t_s"], abs=1e-3)
    assert parse_timestamp(epoch)  # the same epoch resumes


def test_a_restore_after_commits_that_were_not_full_accounts_for_every_task(tmp_path):
    """Counters are written only by a full commit; the tasks and the id counter by every one.
    A crash after commits that were not full must still account for every task: the count of
    tasks generated is the ids given out (it was a stale counter, and the summary then said
    the tasks were not accounted for)."""
    from desim.fleet.common import agv_serials
    from desim.fleet.loopback import Loopback
    from desim.fleet.master import MasterCore
    from desim.fleet.store import MasterStore, identity_of, restore

    sc = with_run_options(load_scenario("gas_station"), horizon_slots=30)
    loop = Loopback(sc, "greedy", 3)
    store = MasterStore(tmp_path / "m.sqlite", identity_of(sc, 3, "greedy", agv_serials(4)))
    loop.step(30.0)
    store.commit(loop.master, full=True)
    for _ in range(40):  # tasks arrive and are served; only the small commits are written
        loop.step(30.0)
        store.commit(loop.master, full=False)
    assert loop.master.next_task_id > 0
    fresh = MasterCore(sc, make_policy("greedy", sc), 3, loop.clock, station=build_station(sc))
    restore(fresh, store.load())
    store.close()
    s = fresh.summary()
    assert s["generated"] == loop.master.next_task_id and s["accounted"], s
