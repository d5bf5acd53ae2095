"""The set observation, the set network, imitation and the look-ahead wrapper."""

from __future__ import annotations

import numpy as np
import pytest
import torch

import agents.registry  # noqa: F401 - registers the allocators
from agents.env import StationEnv, effective_mask
from agents.imitation import ImitationArgs, collect_episode, fit
from agents.lookahead import LookaheadPolicy, ranked_actions
from agents.ly_allocator import LyapunovPolicy
from agents.set_net import SetCritic, SetScorer
from agents.set_obs import SetLayout, SetObserver
from desim.policy import make_policy
from desim.scenario import load_scenario, with_overrides
from desim.sim import Simulation
from desim.trace import Recorder


def _decisions(scenario, seed: int, count: int, policy: str = "greedy", max_robots: int = 24):
    """The first ``count`` decisions of a run (each answered by ``policy`` after it is kept)."""
    sim = Simulation(scenario, seed=seed, recorder=Recorder(keep=False, digest=False))
    pol = make_policy(policy, scenario)
    pol.reset(seed)
    out = []
    while len(out) < count and (d := sim.run_until_decision()) is not None:
        mask = effective_mask(d, True, 0.8)
        obs = SetObserver(SetLayout(max_robots, scenario.tasks.candidates))(d, mask)
        out.append((d, mask, obs))
        sim.answer(d, pol.act(d))
    return out


@pytest.mark.parametrize("robots", [1, 4, 20])
def test_set_observation_shapes_and_presence_for_any_fleet(robots):
    sc = with_overrides(
        load_scenario("gas_station_heavy"),
        **{"robots.count": robots, "horizon.horizon_slots": 40},
    )
    lay = SetLayout(24, sc.tasks.candidates)
    seen_queue = set()
    for d, mask, obs in _decisions(sc, 3, 40):
        assert obs.shape == (lay.size,) and obs.dtype == np.float32
        g, r, t = lay.split(obs[None, :])
        assert int(r[0, :, 0].sum()) == robots  # one present row per robot
        assert r[0, d.robot, 1] == 1.0 and r[0, :, 1].sum() == 1.0  # the decider, once
        n = len(d.candidates)
        seen_queue.add(n)
        assert int(t[0, :, 0].sum()) == n  # one present row per candidate task
        assert np.array_equal(t[0, :n, 1] > 0.5, mask[:n])  # the valid flag is the mask
        assert not t[0, n:].any()  # padding is all zero
        assert np.all(np.abs(obs) <= 10.0)
    assert min(seen_queue) < sc.tasks.candidates  # a short queue was seen


@pytest.mark.slow
def test_set_observation_empty_and_overlong_queues():
    sc = with_overrides(load_scenario("gas_station_heavy"), **{"horizon.horizon_slots": 120})
    lay = SetLayout(24, sc.tasks.candidates)
    sim = Simulation(sc, seed=5, recorder=Recorder(keep=False, digest=False))
    pol = make_policy("greedy", sc)
    pol.reset(5)
    longest = 0
    while (d := sim.run_until_decision()) is not None:
        longest = max(longest, len(sim.queue))
        if len(sim.queue) > sc.tasks.candidates:  # more tasks wait than there are slots
            obs = SetObserver(lay)(d, effective_mask(d, True, 0.8))
            assert int(lay.split(obs[None])[2][0, :, 0].sum()) == sc.tasks.candidates
            break
        sim.answer(d, pol.act(d))
    assert longest > sc.tasks.candidates
    # an empty queue: a robot that may only charge or wait (a preemptive-free decision)
    empty = Simulation(with_overrides(sc, **{"tasks.routine_rate_per_min": 0.0}), seed=1)
    d = empty.build_decision(empty.robots[0])
    obs = SetObserver(lay)(d, d.mask)
    assert not lay.split(obs[None])[2].any()


def test_observer_refuses_a_fleet_larger_than_its_layout():
    sc = with_overrides(load_scenario("gas_station_heavy"), **{"robots.count": 6})
    sim = Simulation(sc, seed=1)
    d = sim.build_decision(sim.robots[0])
    with pytest.raises(ValueError, match="at most 4"):
        SetObserver(SetLayout(4, sc.tasks.candidates))(d, d.mask)


def test_pointer_never_selects_a_masked_slot():
    torch.manual_seed(0)
    sc = with_overrides(load_scenario("gas_station_heavy"), **{"horizon.horizon_slots": 40})
    lay = SetLayout(24, sc.tasks.candidates)
    net = SetScorer(lay).eval()
    for _d, mask, obs in _decisions(sc, 2, 30):
        with torch.no_grad():
            scores = net(torch.as_tensor(obs)[None])[0].numpy()
        # push the masked actions' raw scores up: masking must still win
        scores = np.where(mask, scores, scores + 1e6)
        from agents.actor_critic import masked_logits

        logits = masked_logits(torch.as_tensor(scores)[None], torch.as_tensor(mask)[None])
        dist = torch.distributions.Categorical(logits=logits)
        picks = dist.sample((200,)).numpy().ravel()
        assert mask[picks].all()
        assert mask[int(logits.argmax())]


def test_set_network_handles_batches_of_mixed_fleet_sizes():
    lay = SetLayout(8, 6)
    net, critic = SetScorer(lay), SetCritic(lay)
    obs = np.zeros((3, lay.size), dtype=np.float32)
    for b, (robots, tasks) in enumerate([(1, 0), (4, 6), (8, 3)]):
        _g, r, t = lay.split(obs)
        r[b, :robots, 0] = 1.0
        r[b, 0, 1] = 1.0
        t[b, :tasks, 0] = 1.0
    out = net(torch.as_tensor(obs))
    assert out.shape == (3, lay.slots + 2) and torch.isfinite(out).all()
    assert critic(torch.as_tensor(obs)).shape == (3, 1)


def test_imitation_loss_falls_on_a_fixed_teacher_data_set():
    args = ImitationArgs(teacher="greedy", horizon_slots=40, randomise=False, max_robots=8)
    data = collect_episode(args, seed=11, beta=1.0, actor_state=None)
    assert len(data["labels"]) > 20
    torch.manual_seed(0)
    actor = SetScorer(SetLayout(8, load_scenario(args.scenario).tasks.candidates))
    losses = fit(actor, data["obs"], data["masks"], data["labels"], 30, 3e-3, 64, seed=0)
    assert losses[-1] < 0.5 * losses[0]


def test_set_env_observation_space_and_randomised_fleets():
    from agents.variants import ScenarioRange

    env = StationEnv(
        "gas_station_heavy",
        horizon_slots=10,
        obs="set",
        max_robots=8,
        randomise=ScenarioRange(robots=(2, 6)),
    )
    sizes = set()
    for seed in range(6):
        obs, info = env.reset(seed=seed)
        assert env.observation_space.contains(obs)
        sizes.add(env.scenario.robots.count)
    assert sizes == {2, 6}


# ------------------------------------------------------------------ look-ahead
def _trace(scenario, policy, seed: int) -> str:
    sim = Simulation(scenario, seed=seed)
    policy.reset(seed)
    sim.run(policy)
    return sim.recorder.digest()


def test_lookahead_with_k1_is_its_base_policy():
    sc = with_overrides(load_scenario("gas_station_heavy"), **{"horizon.horizon_slots": 30})
    wrapped = LookaheadPolicy(sc, base="greedy", k=1, nearest=False)
    assert _trace(sc, wrapped, 4) == _trace(sc, make_policy("greedy", sc), 4)
    assert wrapped.forks == 0


@pytest.mark.slow
def test_lookahead_is_deterministic_per_seed_and_looks_ahead():
    sc = with_overrides(load_scenario("gas_station_heavy"), **{"horizon.horizon_slots": 20})
    a = LookaheadPolicy(sc, k=2, horizon_s=300.0)
    first = _trace(sc, a, 6)
    assert a.forks > 0
    assert _trace(sc, LookaheadPolicy(sc, k=2, horizon_s=300.0), 6) == first
    assert _trace(sc, make_policy("greedy", sc), 6) != first  # it changed some choices


def test_ranked_actions_puts_the_policy_answer_first():
    sc = with_overrides(load_scenario("gas_station_heavy"), **{"horizon.horizon_slots": 30})
    pol = make_policy("nearest", sc)
    for d, _mask, _obs in _decisions(sc, 8, 15):
        ranked = ranked_actions(pol, d, d.mask)
        assert ranked[0] == pol.act(d)
        assert sorted(ranked) == [int(a) for a in np.flatnonzero(d.mask)]


@pytest.mark.slow
def test_ly_never_charges_beside_valid_work_above_the_charge_threshold():
    sc = with_overrides(
        load_scenario("gas_station_heavy"),
        **{"horizon.horizon_slots": 40, "tasks.routine_rate_per_min": 1.0},
    )
    sim = Simulation(sc, seed=3)
    ly = LyapunovPolicy(sc, lookahead_s=120.0)
    ly.reset(3)
    cap = sc.robots.battery_wh
    checked = 0
    while (d := sim.run_until_decision()) is not None:
        action = ly.act(d)
        full = sim.battery_now(sim.robots[d.robot]) >= 0.8 * cap
        if full and d.mask[: d.n_slots].any() and not d.preemptive:
            assert action != d.charge_action
            checked += 1
        sim.answer(d, action)
    assert checked > 10


def test_the_traced_set_network_gives_the_eager_outputs_on_real_observations(tmp_path):
    from agents.actor_critic import ActorCritic, checkpoint_dict
    from agents.checkpoints import save_checkpoint
    from agents.learned_policy import LearnedPolicy
    from agents.ppo import Args

    sc = with_overrides(load_scenario("gas_station_heavy"), **{"horizon.horizon_slots": 30})
    torch.manual_seed(3)
    lay = SetLayout(8, sc.tasks.candidates)
    model = ActorCritic(lay, sc.tasks.candidates + 2, 64, 32, 2)
    args = Args(scenario=sc.name, net="set", max_robots=8, d_model=32)
    save_checkpoint(tmp_path / "set.pt", checkpoint_dict(model, args, 0, 0))
    policy = LearnedPolicy(tmp_path / "set.pt", sc)
    assert policy._forward is not policy.net
    for _d, _mask, obs in _decisions(sc, 4, 20, max_robots=8):
        x = torch.as_tensor(obs[None, :])
        with torch.no_grad():
            assert torch.allclose(policy._forward(x), policy.net(x), atol=1e-5)
