"""The Gymnasium adapter: env_checker, masks, reward terms, plants, sb3-contrib compatibility."""

from __future__ import annotations

import gymnasium as gym
import numpy as np
import pytest
from gymnasium.utils.env_checker import check_env

from agents.env import ENV_ID, StationEnv, observation_size
from desim.trace import Assigned, Decided, LegStart


def test_check_env_passes():
    env = StationEnv("tiny")
    check_env(env, skip_render_check=True)


def test_registered_under_a_versioned_id():
    env = gym.make(ENV_ID, scenario="tiny")
    obs, info = env.reset(seed=0)
    assert obs.shape == env.observation_space.shape and "action_mask" in info


def _play(env, seed, rng):
    obs, info = env.reset(seed=seed)
    steps, rewards, terms = 0, [], []
    while True:
        mask = env.action_masks()
        assert mask.dtype == bool and mask.any()
        d = env.unwrapped.decision
        if d is not None:  # work-conserving: wait exactly when no task is valid (or preemptive)
            tasks_valid = bool(d.mask[: d.n_slots].any())
            assert mask[-1] == (not tasks_valid or d.preemptive or not env.work_conserving)
            if tasks_valid and not d.preemptive and env.work_conserving:
                frac = d.sim.battery_now(d.sim.robots[d.robot]) / d.sim.scenario.robots.battery_wh
                assert mask[d.charge_action] == (d.mask[d.charge_action] and frac < 0.8)
        obs, r, term, trunc, info = env.step(int(rng.choice(np.flatnonzero(mask))))
        assert env.observation_space.contains(obs)
        assert not info["masked_action"]
        rewards.append(r)
        terms.append(info["reward_terms"])
        steps += 1
        if trunc:
            return steps, rewards, terms, info


def test_episode_runs_to_the_horizon_with_reward_terms_in_info():
    env = StationEnv("tiny")
    steps, rewards, terms, info = _play(env, 3, np.random.default_rng(0))
    assert steps > 5 and "metrics" in info
    for r, t in zip(rewards, terms, strict=True):
        assert r == pytest.approx(t["reward_lyapunov"])
        assert t["reward_lyapunov"] == pytest.approx(-(t["drift"] + t["penalty"]) / 10.0)


def test_cost_reward_and_same_seed_same_episode():
    a = _play(StationEnv("tiny", reward="cost"), 5, np.random.default_rng(1))
    b = _play(StationEnv("tiny", reward="cost"), 5, np.random.default_rng(1))
    assert a[1] == b[1]
    for r, t in zip(a[1], a[2], strict=True):
        assert r == pytest.approx(t["reward_cost"])


def test_masked_action_becomes_wait():
    env = StationEnv("tiny")
    env.reset(seed=2)
    decision = env.decision
    assert decision is not None and not decision.preemptive
    mask = env.action_masks()
    bad = int(np.flatnonzero(~mask)[0])
    records: list = []
    env.sim.recorder.listen(records.append)
    _, _, _, _, info = env.step(bad)
    assert info["masked_action"]
    # the plant carried out "wait": the decision was answered with the wait action, the robot
    # was assigned nothing at that instant and holds until the wait ends
    decided = [ev for ev in records if isinstance(ev, Decided)]
    assert decided[0].robot == decision.robot and decided[0].action == decision.wait_action
    assert not any(
        isinstance(ev, Assigned | LegStart) and ev.robot == decision.robot and ev.t == decision.t
        for ev in records
    )
    later = [ev for ev in decided[1:] if ev.robot == decision.robot]
    assert not later or later[0].t > decision.t  # it asks again only once the wait is over


def test_twin_plant_from_a_physical_snapshot():
    phys = StationEnv("tiny", plant="both", horizon_slots=60)
    phys.reset(seed=4)
    for _ in range(5):
        phys.step(int(np.flatnonzero(phys.action_masks())[0]))
    twin = phys.twin_env()
    obs, info = twin.reset(seed=9, options={"snapshot": phys.snapshot()})
    assert twin.sim is not None and not twin.sim.physical
    assert twin.sim.now == phys.sim.now
    assert np.array_equal(info["action_mask"], phys.action_masks())
    assert obs.shape == (observation_size(phys.scenario),)


def test_maskable_ppo_trains_unchanged():
    sb3 = pytest.importorskip("sb3_contrib")
    env = StationEnv("tiny")
    model = sb3.MaskablePPO(
        "MlpPolicy", env, n_steps=128, batch_size=64, n_epochs=1, seed=0, verbose=0
    )
    model.learn(total_timesteps=256)
    obs, _ = env.reset(seed=1)
    action, _ = model.predict(obs, action_masks=env.action_masks(), deterministic=True)
    assert env.action_masks()[int(action)]


def test_work_conserving_off_keeps_the_plants_mask():
    env = StationEnv("tiny", work_conserving=False)
    env.reset(seed=3)
    for _ in range(20):
        assert np.array_equal(env.action_masks(), env.decision.mask)
        _, _, _, trunc, _ = env.step(int(np.flatnonzero(env.action_masks())[0]))
        if trunc:
            break


def test_conserving_mask_drops_wait_only_beside_valid_work_and_keeps_preemptive_waits():
    from desim.sim import Simulation
    from tests.desim.helpers import tiny

    sc = tiny(**{"tasks.preempt": True, "tasks.emergent.rate_per_min": 0.2})
    sim = Simulation(sc, seed=5)
    seen = {"dropped": 0, "kept_preemptive": 0, "kept_idle": 0}
    while (d := sim.run_until_decision()) is not None:
        m = d.conserving_mask()
        assert np.array_equal(m[: d.wait_action], d.mask[: d.wait_action])  # only wait changes
        no_charge = d.conserving_mask(charge_below_frac=0.0)  # any battery is "full enough"
        assert np.array_equal(no_charge[: d.charge_action], m[: d.charge_action])
        if not d.preemptive and d.mask[: d.n_slots].any():
            assert not no_charge[d.charge_action]
        else:
            assert no_charge[d.charge_action] == d.mask[d.charge_action]
        if d.preemptive:
            assert m[d.wait_action] == d.mask[d.wait_action]
            seen["kept_preemptive"] += 1
        elif d.mask[: d.n_slots].any():
            assert not m[d.wait_action]
            seen["dropped"] += 1
        else:
            assert m[d.wait_action]
            seen["kept_idle"] += 1
        sim.answer(d, int(np.flatnonzero(m)[0]))
    assert seen["dropped"] > 0 and seen["kept_preemptive"] > 0


# ---------------------------------------------------------------- issue 16: registration, render


def test_gym_make_works_in_a_fresh_interpreter_without_importing_agents_env():
    import subprocess
    import sys
    from pathlib import Path

    code = (
        "import sys, gymnasium as gym\n"
        "env = gym.make('agents:gastwin/Station-v0', scenario='tiny')\n"
        "env.reset(seed=0)\n"
        "assert 'agents.env' in sys.modules\n"  # imported when made, not before
        "env2 = gym.make('gastwin/Station-v0', scenario='tiny')\n"
        "print(env.spec.id, env2.spec.id)\n"
    )
    done = subprocess.run(
        [sys.executable, "-c", code],
        capture_output=True,
        text=True,
        cwd=Path(__file__).parents[2],
        timeout=300,
    )
    assert done.returncode == 0, done.stderr
    assert done.stdout.split() == ["gastwin/Station-v0", "gastwin/Station-v0"]


def test_importing_agents_registers_the_env_lazily():
    import subprocess
    import sys
    from pathlib import Path

    code = (
        "import sys, agents, gymnasium as gym\n"
        "assert 'agents.env' not in sys.modules and 'gastwin/Station-v0' in gym.registry\n"
    )
    done = subprocess.run(
        [sys.executable, "-c", code], capture_output=True, text=True, cwd=Path(__file__).parents[2]
    )
    assert done.returncode == 0, done.stderr


def _stepped(render_mode, steps=8):
    env = StationEnv("tiny", render_mode=render_mode)
    obs, info = env.reset(seed=2)
    frames, observations = [], [obs]
    for _ in range(steps):
        obs, _, _, trunc, info = env.step(int(np.flatnonzero(info["action_mask"])[0]))
        observations.append(obs)
        if render_mode is not None:
            frames.append(env.render())  # the plant as it stands now
        if trunc:
            break
    return env, frames, observations


def test_render_ansi_is_a_text_frame_of_the_yard():
    env, frames, _ = _stepped("ansi")
    frame = frames[-1]
    assert isinstance(frame, str)
    lines = frame.splitlines()
    legend = env.station.legend
    assert lines[0].startswith("t = ") and "Q_1..Q_K" in lines[0]
    yard = lines[1 : 1 + len(legend)]
    assert [len(r) for r in yard] == [len(r) for r in legend]
    snap = env.sim.snapshot()
    cell_m = env.station.grid.cell_m
    for i, robot in enumerate(snap.robots):
        row, col = int(robot.y_now / cell_m), int(robot.x_now / cell_m)
        assert yard[row][col] == str(i)
        assert lines[1 + len(legend) + i].startswith(f"{i}: {robot.status}")
    # away from robots and tasks the map is the legend itself
    for r, (drawn, legend_row) in enumerate(zip(yard, legend, strict=True)):
        for c, ch in enumerate(drawn):
            if ch not in "0123456789*!":
                assert ch == legend_row[c], (r, c)


def test_render_rgb_array_is_a_top_down_image():
    from agents.render import ROBOT_COLOURS

    env, frames, _ = _stepped("rgb_array")
    image = frames[-1]
    grid = env.station.grid
    assert image.dtype == np.uint8 and image.shape == (grid.height * 6, grid.width * 6, 3)
    snap = env.sim.snapshot()
    for i, robot in enumerate(snap.robots):
        row, col = int(robot.y_now / grid.cell_m), int(robot.x_now / grid.cell_m)
        assert (image[row * 6, col * 6] == ROBOT_COLOURS[i]).all()
    assert not (image[0, 0] == image[grid.height * 3, grid.width * 3]).all()  # fence vs yard


def test_render_changes_nothing_and_checks_its_mode():
    _, _, plain = _stepped(None)
    _, _, rendered = _stepped("ansi")
    assert all((a == b).all() for a, b in zip(plain, rendered, strict=True))
    assert StationEnv("tiny").render() is None
    with pytest.raises(ValueError, match="render_mode"):
        StationEnv("tiny", render_mode="human")
    for mode in StationEnv.metadata["render_modes"]:
        check_env(gym.make(ENV_ID, scenario="tiny", render_mode=mode).unwrapped)
