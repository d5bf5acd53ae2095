"""The generalist checkpoint: no robot cap, time-free observations, warm-started collection,
and which checkpoint ``--policy dtppo`` runs (issue 24 items 2-3, issue 26's fallbacks)."""

from __future__ import annotations

import json

import numpy as np
import pytest
import torch

import agents.registry  # noqa: F401 - registers the allocators
from agents.actor_critic import ActorCritic
from agents.checkpoints import CheckpointError, save_checkpoint
from agents.generalist import (
    ClusterTeacher,
    GeneralistArgs,
    collect_episode,
    generalist_checkpoint,
    pad_sample,
    sample_variant,
)
from agents.learned_policy import LearnedPolicy
from agents.set_net import SetScorer
from agents.set_obs import SetLayout, SetObserver
from agents.shipped import load_shipped, shipped_checkpoint, shipped_checkpoints
from desim.policy import available_policies, make_policy
from desim.scenario import load_scenario, with_overrides
from desim.sim import Simulation
from desim.trace import Recorder


def _decisions(scenario, seed: int, count: int, time_free: bool = False):
    layout = SetLayout(scenario.robots.count, scenario.tasks.candidates)
    observer = SetObserver(layout, time_free=time_free)
    sim = Simulation(scenario, seed=seed, recorder=Recorder(keep=False, digest=False))
    pol = make_policy("nearest", scenario)
    out = []
    while len(out) < count and (d := sim.run_until_decision()) is not None:
        mask = d.conserving_mask(0.8)
        out.append((d, mask, observer(d, mask)))
        sim.answer(d, pol.act(d))
    return layout, out


def _general_checkpoint(tmp_path, seed: int = 0):
    torch.manual_seed(seed)
    args = GeneralistArgs(d_model=16, out=str(tmp_path))
    pad = SetLayout(args.pad_robots, args.pad_slots)
    model = ActorCritic(pad, pad.slots + 2, 64, args.d_model, args.layers)
    path = tmp_path / "general.pt"
    save_checkpoint(path, generalist_checkpoint(model, args, 0))
    return path, model


def test_padding_rows_within_a_batch_does_not_change_the_scores():
    sc = with_overrides(load_scenario("gas_station_heavy"), **{"robots.count": 5})
    layout, decisions = _decisions(sc, 3, 30)
    pad = SetLayout(12, 24)
    torch.manual_seed(1)
    net = SetScorer(pad, 16, 2).eval()
    own = SetScorer(layout, 16, 2).eval()
    own.load_state_dict(net.state_dict())  # the weights fit any number of rows
    for _d, mask, obs in decisions:
        label = int(np.flatnonzero(mask)[-1])  # charge or wait where valid: the index moves
        x, m, y = pad_sample(obs, mask, label, layout, pad)
        assert m.sum() == mask.sum() and m[y] and (y < layout.slots) == (label < layout.slots)
        with torch.no_grad():
            a = own(torch.as_tensor(obs[None]))[0].numpy()
            b = net(torch.as_tensor(x[None]))[0].numpy()
        n = layout.slots
        np.testing.assert_allclose(a[:n], b[:n], atol=1e-5)
        np.testing.assert_allclose(a[n:], b[pad.slots :], atol=1e-5)


def test_a_time_free_observation_does_not_know_the_time():
    sc = load_scenario("gas_station_heavy")
    _, plain = _decisions(sc, 2, 40)
    _, free = _decisions(sc, 2, 40, time_free=True)
    assert any(o[6] > 0 for *_x, o in plain)
    assert all(o[6] == 0 for *_x, o in free)
    for (*_a, x), (*_b, y) in zip(plain, free, strict=True):
        keep = np.arange(len(x)) != 6
        np.testing.assert_array_equal(x[keep], y[keep])


@pytest.mark.parametrize(("scenario", "robots"), [("tiny", None), ("gas_station_heavy", 20)])
def test_a_general_checkpoint_runs_any_fleet_and_any_candidate_count(tmp_path, scenario, robots):
    path, _ = _general_checkpoint(tmp_path)
    sc = with_overrides(load_scenario(scenario), **{"horizon.horizon_slots": 20})
    if robots:
        sc = with_overrides(sc, **{"robots.count": robots})
    policy = LearnedPolicy(path, sc)
    assert policy.checkpoint_info["general"] and policy._layout.max_robots == sc.robots.count
    policy.reset(1)
    sim = Simulation(sc, seed=1).run(policy)
    assert sim.metrics().decisions > 0


def test_a_capped_set_checkpoint_names_its_scenario_and_fleet(tmp_path):
    sc = with_overrides(load_scenario("gas_station_heavy"), **{"robots.count": 10})
    with pytest.raises(
        CheckpointError, match=r"made for scenario 'gas_station_heavy' with at most 8"
    ):
        LearnedPolicy(shipped_checkpoint("drl", "gas_station_heavy"), sc)


def test_an_episode_is_a_warm_up_then_record_slots_and_its_labels_fit_the_mask():
    args = GeneralistArgs(warm_slots=40, record_slots=10, pad_robots=12)
    warms = set()
    for seed in range(12, 20):
        sc, _station, about = sample_variant(seed, args)
        assert sc.horizon.horizon_slots == about["warm_slots"] + 10 and about["warm_slots"] <= 40
        assert 2 <= sc.robots.count <= 12
        warms.add(about["warm_slots"])
    assert len(warms) > 1  # random instants, not one
    ep = collect_episode(args, 12, 1.0, None)
    assert len(ep["labels"]) > 0
    rows = np.arange(len(ep["labels"]))
    assert ep["masks"][rows, ep["labels"]].all()
    again = collect_episode(args, 12, 1.0, None)
    np.testing.assert_array_equal(ep["obs"], again["obs"])  # one seed, one data set


def test_the_cluster_teacher_prefers_work_around_a_task():
    sc = load_scenario("gas_station_heavy")
    _, decisions = _decisions(sc, 5, 200)
    teacher, nearest = ClusterTeacher(sc), make_policy("nearest", sc)
    choices = [(teacher.act(d), nearest.act(d), d) for d, _m, _o in decisions]
    assert all(d.mask[a] for a, _n, d in choices)
    assert any(a != n for a, n, _d in choices)  # not nearest under another name
    zero = ClusterTeacher(sc, beta=0.0)
    assert all(zero.act(d) == n for _a, n, d in choices)  # beta 0 is nearest


# -------------------------------------------------------------- which checkpoint runs
def test_dtppo_runs_the_generalist_where_the_scenario_has_none_or_it_does_not_fit():
    assert "general" in shipped_checkpoints("dtppo")
    assert "general" not in shipped_checkpoints("dqn")
    assert shipped_checkpoint("dtppo", "yard512").name == "dtppo-general.pt"
    own, why = load_shipped("dtppo", load_scenario("pathfinding_heavy"))
    assert own.path.name == "dtppo-pathfinding_heavy.pt" and why == ""
    # where it measured better on held-out seeds the generalist runs, and says why
    heavy, why = load_shipped("dtppo", load_scenario("gas_station_heavy"))
    assert heavy.path.name == "dtppo-general.pt" and "measured better" in why
    assert load_shipped("drl", load_scenario("gas_station_heavy"))[0].path.name == (
        "drl-gas_station_heavy.pt"
    )
    m10 = with_overrides(load_scenario("pathfinding_heavy"), **{"robots.count": 10})
    policy, why = load_shipped("dtppo", m10)
    assert policy.path.name == "dtppo-general.pt" and "at most 8 robots" in why


def test_the_run_says_which_checkpoint_it_uses(capsys):
    from desim.cli import main

    argv = ["--scenario", "tiny", "--horizon-slots", "10", "--policy", "dtppo", "--json"]
    assert main(argv) == 0
    out, err = capsys.readouterr()
    note = [line for line in err.splitlines() if "dtppo-general.pt" in line]
    assert len(note) == 1 and "'tiny' has no checkpoint of its own" in note[0]
    ck = json.loads(out)["checkpoint"]
    assert ck["file"] == "dtppo-general.pt" and ck["general"] is True
    assert ck["trained_on"]["robots"] == [2, 12]
    assert main(argv + ["-q"]) == 0
    assert "dtppo-general.pt" not in capsys.readouterr().err


def test_list_names_the_shipped_checkpoints_and_their_scenarios():
    text = available_policies()["dtppo"].description
    assert "gas_station_heavy" in text and "pathfinding" in text and "dtppo-general.pt" in text
    assert "gas_station.pt if its shapes fit" in available_policies()["dqn"].description


def test_evaluate_json_names_the_checkpoint(capsys):
    from agents.evaluate import main

    argv = ["--policy", "dtppo", "--scenario", "tiny", "--seeds", "1", "--horizon-slots", "10"]
    assert main([*argv, "--json"]) == 0
    assert json.loads(capsys.readouterr().out)["checkpoint"]["file"] == "dtppo-general.pt"
    assert main(["--policy", "greedy", *argv[2:], "--json"]) == 0
    assert "checkpoint" not in json.loads(capsys.readouterr().out)
