"""Registers the allocators of ``agents`` with desim's policy registry, without importing them.

Loaded through the entry point ``agents`` of group ``gastwin.policies`` (pyproject.toml), so
``desim`` finds these allocators by name without importing ``agents`` itself. Each allocator
is named here with its description, where its class lives and its parameters' defaults
(:mod:`agents.params`); its module (and torch or OR-Tools with it) loads when it is first
built (:func:`desim.policy.register_lazy`), so listing the allocators or running a classical
one imports neither.
"""

from __future__ import annotations

from typing import Any

from agents.params import (
    AntColonyParams,
    AuctionParams,
    GeneticParams,
    LookaheadParams,
    LyapunovParams,
    MatchingParams,
    OracleParams,
    RoutingParams,
    SpatialRuleParams,
    SwarmParams,
    TwinRolloutParams,
)
from agents.shipped import describe, learned_factory
from desim.policy import register_lazy, register_policy

#: (name, description, "module:class", parameters with this name's defaults or None)
ALLOCATORS: tuple[tuple[str, str, str, Any], ...] = (
    (
        "routing",
        "rolling-horizon VRP (OR-Tools, guided local search, solution limit)",
        "agents.routing:RoutingPolicy",
        RoutingParams(),
    ),
    (
        "pso",
        "random-key particle swarm over the fleet plan; decider takes its first task",
        "agents.metaheuristics:SwarmPolicy",
        SwarmParams(),
    ),
    (
        "ga",
        "genetic algorithm (order crossover, swap mutation) over the fleet plan",
        "agents.metaheuristics:GeneticPolicy",
        GeneticParams(),
    ),
    (
        "aco",
        "ant colony (pheromone on position x task, evaporation) over the fleet plan",
        "agents.metaheuristics:AntColonyPolicy",
        AntColonyParams(),
    ),
    (
        "auction",
        "sequential single-item auction, marginal-cost bids, idle robots first",
        "agents.auction:AuctionPolicy",
        AuctionParams(),
    ),
    (
        "matching",
        "min-cost matching of free robots to tasks (travel + service, priority)",
        "agents.matching:MatchingPolicy",
        MatchingParams(),
    ),
    (
        "patrol",
        "fixed patrol tours: each robot serves its slice of one TSP tour, alarms first",
        "agents.patrol:PatrolPolicy",
        None,
    ),
    (
        "ly",
        "Ly: one-step drift-plus-penalty minimization on forks of the twin",
        "agents.ly_allocator:LyapunovPolicy",
        LyapunovParams(),
    ),
    (
        "lookahead",
        "greedy's top 2 actions and the nearest task, scored by 10-min drift-plus-penalty "
        "rollouts in 3 sampled twin futures",
        "agents.lookahead:LookaheadPolicy",
        LookaheadParams(base="greedy", nearest=True),
    ),
    (
        "dtppo-lookahead",
        "the shipped dtppo's top 2 actions scored by 10-min rollouts of dtppo in 3 sampled twin "
        "futures",
        "agents.lookahead:LookaheadPolicy",
        LookaheadParams(base="dtppo"),
    ),
    (
        "oracle",
        "clairvoyant reference (not online): nearest's top 2 actions scored by 3-hour rollouts "
        "of nearest in forks of the true plant (its real future)",
        "agents.oracle:OraclePolicy",
        OracleParams(),
    ),
    (
        "twin-rollout",
        "online long-horizon look-ahead: nearest's top 2 actions scored by 3-hour rollouts of "
        "nearest in 8 futures sampled by the twin (the oracle without its clairvoyance); the "
        "alternative only when 2 standard errors better",
        "agents.teacher:TwinRolloutPolicy",
        TwinRolloutParams(),
    ),
)

_SPATIAL = (
    (
        "spatial",
        "nearest (alarms first) with a one-step look-ahead in space: least distance + 0.3 x "
        "the distance to the task's nearest other candidate (the generalist's cluster teacher)",
        "agents.rules:SpatialRule",
        SpatialRuleParams(),
    ),
    (
        "cluster-charge",
        "the spatial rule (cluster look-ahead, beta 0.3) that also charges beside routine work "
        "below 20 % battery (the teacher chosen on tuning seeds, docs/results/teacher.md)",
        "agents.rules:SpatialRule",
        SpatialRuleParams(charge_frac=0.2),
    ),
)
ALLOCATORS = ALLOCATORS + _SPATIAL

#: the shipped checkpoints (agents/checkpoints/<algo>-<scenario>.pt) as allocators
LEARNED: tuple[tuple[str, str], ...] = (
    (
        "dtppo",
        "Ly+DTPPO: twin-assisted PPO with the Lyapunov drift-plus-penalty reward (shipped checkpoint)",
    ),
    (
        "dtppo-noly",
        "DTPPO without Lyapunov shaping: twin-assisted PPO on the cost reward (ablation)",
    ),
    (
        "drl",
        "PPO on the physical plant only, cost reward: our ablation without the twin, not the "
        "paper's DRL baseline (that is --policy dqn)",
    ),
    (
        "dqn",
        "DQN: value-based deep RL baseline (the paper's DRL), masked greedy (shipped checkpoint)",
    ),
    ("ddqn", "DDQN: Double DQN baseline, masked greedy (shipped checkpoint)"),
)


#: the install extra an allocator's libraries come with, where the core install lacks them
EXTRAS = {"routing": "routing", "dtppo-lookahead": "learning"}

for _name, _text, _target, _params in ALLOCATORS:
    register_lazy(_name, _text, _target, _params, EXTRAS.get(_name))
for _algo, _text in LEARNED:
    register_policy(_algo, describe(_algo, _text))(learned_factory(_algo))
