"""The Gymnasium environment: the plant seen at its decision epochs (docs/ARCHITECTURE.md habit 8).

A thin adapter: the :class:`~desim.sim.Simulation` owns the dynamics; ``reset`` runs it to its
first decision and ``step(action)`` answers the pending decision and runs to the next one.
One step is one decision of one robot (MODEL.md section 8); the episode is one horizon,
truncated at T * Delta. The reward is MODEL.md section 7's drift-plus-penalty
(``reward="lyapunov"``) or the cost alone (``reward="cost"``, the DRL / DTPPO ablations); every
term is in ``info["reward_terms"]``. ``action_masks()`` gives the current mask (sb3-contrib's
convention), and ``info["action_mask"]`` carries it too; a masked action is carried out as
"wait" and flagged in ``info["masked_action"]``.

``work_conserving`` (default True) narrows the plant's mask for a learning agent: "wait" is
invalid while some candidate task is valid (outside preemptive decisions, where "wait" means
carry on), and so is "charge" while the battery is at ``charge_below_frac`` (default 0.8) of
its capacity or more. The rule is greedy's own in spirit; without it value-based and
cost-reward agents learned to idle, since the energy of serving a task shows in the step's
reward at once while the backlog it saves shows only later, and one unshaped PPO seed
learned to go charging with a nearly full battery (see docs/results/README.md). The rule lives in
:meth:`desim.decision.Decision.conserving_mask`; ``effective_mask`` applies it or not, here
and in the learned policies at evaluation, as their checkpoint says.

``plant`` selects what is wrapped: ``"physical"`` (noise, faults: the ground truth),
``"twin"`` (the nominal model, no noise) or ``"both"``: the physical plant, plus
:meth:`StationEnv.twin_env` to start twin rollouts from its current state (DTPPO).

``render_mode``: ``"ansi"`` (a text frame of the yard) or ``"rgb_array"`` (a top-down image),
see :mod:`agents.render`. The env is registered as ``gastwin/Station-v0`` when ``agents`` is
imported; ``gym.make("agents:gastwin/Station-v0")`` imports it first (Gymnasium 1.x reads no
plugin entry points).

``obs="set"`` returns the set observation of :mod:`agents.set_obs` instead (every robot and
candidate task, padded to ``max_robots`` robot rows) for the set network; ``randomise`` (a
:class:`agents.variants.ScenarioRange`) draws each episode's task rate, service times and
fleet size (a twin env follows its physical env's fleet size from the snapshot).

Slot observation (``obs="slot"``; float32, fixed length, every entry clipped to [-10, 10]):

- robot: battery fraction, x / width, y / height, distance to the nearest dock / diagonal,
  preemptive flag;
- per candidate slot (``tasks.candidates`` of them): valid, priority / K, emergent, age / 10 min,
  service / 10 min, path distance / diagonal, energy margin / capacity, nearest other free robot
  / diagonal (1 if none), deadline slack / 10 min (1 if none);
- system: Q_k / 10 per level, B / 10, D / (10 E-bar), free robots / M, time / horizon,
  mean battery fraction.
"""

from __future__ import annotations

import math
from typing import Any

import gymnasium as gym
import numpy as np

from agents import ENV_ID
from agents.lyapunov import reward_terms
from agents.networks import ObsLayout
from agents.params import CHARGE_BELOW_FRAC
from agents.set_obs import MAX_ROBOTS, SetLayout, SetObserver
from agents.variants import ScenarioRange
from desim.decision import Decision
from desim.metrics import MetricsFold, RunMetrics
from desim.records import Status
from desim.scenario import Scenario, load_scenario, with_overrides
from desim.sim import Simulation
from desim.snapshot import Snapshot
from desim.station import StationMap, build_station
from desim.trace import Recorder

__all__ = [
    "ENV_ID",
    "StationEnv",
    "effective_mask",
    "observation_layout",
    "observation_size",
    "observe",
]

CANDIDATE_FEATURES = 9
ROBOT_FEATURES = 5
_TEN_MIN = 600.0


def observation_layout(scenario: Scenario) -> ObsLayout:
    """Robot features, candidate slots and their features, system features."""
    return ObsLayout(
        ROBOT_FEATURES, scenario.tasks.candidates, CANDIDATE_FEATURES, scenario.tasks.levels + 5
    )


def observation_size(scenario: Scenario) -> int:
    """Length of the flat slot observation of ``scenario``."""
    return observation_layout(scenario).size


def _finite(value: float, scale: float, default: float) -> float:
    return value / scale if math.isfinite(value) else default


def observe(decision: Decision) -> np.ndarray:
    """The observation vector of a decision (pure function of the decision and its plant)."""
    sim = decision.sim
    sc = sim.scenario
    grid = sim.station.grid
    width, height = grid.width * grid.cell_m, grid.height * grid.cell_m
    diag = math.hypot(width, height)
    cap = sc.robots.battery_wh
    r = sim.robots[decision.robot]
    x, y = sim.position_now(r)
    dock_m, _ = sim.station.dock_distance(sim.position_cell(r))
    out = [
        sim.battery_now(r) / cap,
        x / width,
        y / height,
        _finite(dock_m, diag, 1.0),
        float(decision.preemptive),
    ]
    levels = sc.tasks.levels
    for i in range(decision.n_slots):
        if i < len(decision.candidates):
            c = decision.candidates[i]
            out += [
                float(decision.mask[i]),
                c.priority / levels,
                float(c.emergent),
                c.age_s / _TEN_MIN,
                c.service_s / _TEN_MIN,
                _finite(c.distance_m, diag, 1.0),
                c.energy_margin_wh / cap,
                _finite(c.nearest_other_free_m, diag, 1.0),
                _finite(c.deadline_slack_s, _TEN_MIN, 1.0),
            ]
        else:
            out += [0.0] * CANDIDATE_FEATURES
    qs = sim.queue_state()
    budget = max(sc.energy.budget_wh_per_slot, 1e-6)
    free = sum(1 for o in sim.robots if o.status is Status.IDLE)
    out += [q / 10.0 for q in qs.q]
    out += [
        qs.backlog / 10.0,
        qs.energy_deficit / (10.0 * budget),
        free / len(sim.robots),
        sim.now / sim.horizon_s,
        sum(sim.battery_now(o) for o in sim.robots) / (cap * len(sim.robots)),
    ]
    return np.clip(np.asarray(out, dtype=np.float32), -10.0, 10.0)


def effective_mask(
    decision: Decision, work_conserving: bool, charge_below_frac: float | None = None
) -> np.ndarray:
    """The decision's mask, without "wait" (and "charge" at ``charge_below_frac`` of a full
    battery or more) while a task is valid if ``work_conserving``."""
    if not work_conserving:
        return decision.mask.copy()
    return decision.conserving_mask(charge_below_frac)


class StationEnv(gym.Env):
    """The plant as a Gymnasium environment (see the module docstring)."""

    metadata = {"render_modes": ["ansi", "rgb_array"], "render_fps": 4}

    def __init__(
        self,
        scenario: str | Scenario = "gas_station",
        plant: str = "physical",
        reward: str = "lyapunov",
        horizon_slots: int | None = None,
        station: StationMap | None = None,
        work_conserving: bool = True,
        charge_below_frac: float | None = CHARGE_BELOW_FRAC,
        obs: str = "slot",
        max_robots: int = MAX_ROBOTS,
        randomise: ScenarioRange | None = None,
        render_mode: str | None = None,
    ):
        if render_mode is not None and render_mode not in self.metadata["render_modes"]:
            modes = ", ".join(self.metadata["render_modes"])
            raise ValueError(f"render_mode: '{render_mode}' is not one of {modes} (or None)")
        self.render_mode = render_mode
        if obs not in ("slot", "set"):
            raise ValueError(f"obs: '{obs}' is not one of slot, set")
        if plant not in ("physical", "twin", "both"):
            raise ValueError(f"plant: '{plant}' is not one of physical, twin, both")
        if reward not in ("lyapunov", "cost"):
            raise ValueError(f"reward: '{reward}' is not one of lyapunov, cost")
        sc = load_scenario(scenario) if isinstance(scenario, str) else scenario
        if horizon_slots is not None:
            sc = with_overrides(sc, **{"horizon.horizon_slots": horizon_slots})
        self.scenario = sc
        self.base_scenario = sc  # what ``randomise`` draws variants of
        self.randomise = randomise
        self.obs_kind = obs
        self.max_robots = max_robots
        self.plant = plant
        self.reward_kind = reward
        self.work_conserving = work_conserving
        self.charge_below_frac = charge_below_frac
        self.station = station if station is not None else build_station(sc)
        n = sc.tasks.candidates + 2
        self.action_space: gym.spaces.Discrete = gym.spaces.Discrete(n)
        if obs == "set":
            self.set_layout: SetLayout | None = SetLayout(max_robots, sc.tasks.candidates)
            self._set_observer = SetObserver(self.set_layout)
            size = self.set_layout.size
        else:
            self.set_layout = None
            size = observation_size(sc)
        self.observation_space = gym.spaces.Box(-10.0, 10.0, shape=(size,), dtype=np.float32)
        self.sim: Simulation | None = None
        self.decision: Decision | None = None
        self._last_obs = np.zeros(size, dtype=np.float32)

    # ------------------------------------------------------------------ gymnasium API
    def reset(self, *, seed: int | None = None, options: dict[str, Any] | None = None):
        """Start an episode (Gymnasium API): the first decision's observation and info."""
        super().reset(seed=seed)
        options = options or {}
        if seed is None:
            seed = int(self.np_random.integers(2**31 - 1))
        snapshot: Snapshot | None = options.get("snapshot")
        physical = self.plant != "twin"
        if snapshot is not None:
            # a twin keeps its nominal model but follows the plant's fleet size
            self.scenario = self.base_scenario
            if len(snapshot.robots) != self.scenario.robots.count:
                self.scenario = with_overrides(
                    self.base_scenario, **{"robots.count": len(snapshot.robots)}
                )
        elif self.randomise is not None:
            self.scenario = self.randomise.sample(self.base_scenario, seed)
        # training needs the metrics, not the records: an online fold, no kept trace, no digest
        self._fold = MetricsFold()
        recorder = Recorder(keep=False, digest=False)
        recorder.listen(self._fold.feed)
        if snapshot is not None:
            # a twin rollout from a synced state: the state is the plant's, the future
            # arrivals are sampled from this reset's seed (the twin cannot know them)
            self.sim = Simulation.from_snapshot(
                snapshot,
                self.scenario,
                physical=physical,
                station=self.station,
                arrivals=False,
                faults=physical,
                recorder=recorder,
            )
            self.sim.resample_arrivals(seed)
        else:
            self.sim = Simulation(
                self.scenario, seed=seed, physical=physical, station=self.station, recorder=recorder
            )
        self.decision = self.sim.run_until_decision()
        if self.decision is None:  # a horizon without any decision: nothing to learn
            return self._last_obs.copy(), {"action_mask": self._dead_mask()}
        return self._obs(), {"action_mask": self.action_masks()}

    def step(self, action: int):
        """Answer the pending decision with ``action`` and run to the next (Gymnasium API)."""
        if self.sim is None:
            raise RuntimeError("step() before reset()")
        if self.decision is None:  # reset landed on a plant with no decision left
            info: dict[str, Any] = {
                "metrics": self.metrics().as_row(),
                "action_mask": self._dead_mask(),
                "masked_action": False,
                "reward_terms": {},
            }
            return self._last_obs.copy(), 0.0, False, True, info
        before = self.sim.queue_state()
        action = int(action)
        valid = self.action_masks()
        masked = not (0 <= action < self.decision.n_actions and valid[action])
        if masked:  # an agent that ignores the mask gets "wait", and is told so in info
            action = self.decision.wait_action
        self.sim.answer(self.decision, action)
        self.decision = self.sim.run_until_decision()
        after = self.sim.queue_state()
        terms = reward_terms(before, after, self.scenario.lyapunov)
        reward = terms.reward_lyapunov if self.reward_kind == "lyapunov" else terms.reward_cost
        truncated = self.decision is None
        info = {"reward_terms": terms.as_info(), "masked_action": masked}
        if truncated:
            info["metrics"] = self.metrics().as_row()
            info["action_mask"] = self._dead_mask()
            obs = self._last_obs.copy()
        else:
            info["action_mask"] = self.action_masks()
            obs = self._obs()
        return obs, float(reward), False, truncated, info

    def render(self) -> str | np.ndarray | None:
        """The current plant as ``render_mode`` asks: ``"ansi"``, a text frame of the yard;
        ``"rgb_array"``, a top-down image (uint8, H x W x 3); None without a render mode
        (:mod:`agents.render`)."""
        if self.render_mode is None:
            return None
        if self.sim is None:
            raise RuntimeError("render() before reset()")
        from agents.render import ansi_frame, rgb_frame

        snap = self.sim.snapshot()
        if self.render_mode == "ansi":
            return ansi_frame(snap, self.station, self.scenario.robots.battery_wh)
        return rgb_frame(snap, self.station, self.scenario.robots.battery_wh)

    def metrics(self) -> RunMetrics:
        """Metrics of the current episode so far (MODEL.md section 6); ``info["metrics"]`` at
        the end of an episode is their plain row (:meth:`RunMetrics.as_row`)."""
        if self.sim is None:
            raise RuntimeError("no running plant: call reset() first")
        return self._fold.result(end_t=self.sim.now)

    def action_masks(self) -> np.ndarray:
        """The valid actions of the pending decision (all-False but 'wait' when none)."""
        if self.decision is None:
            return self._dead_mask()
        return effective_mask(self.decision, self.work_conserving, self.charge_below_frac)

    # ------------------------------------------------------------------ DTPPO helpers
    def twin_env(self) -> StationEnv:
        """A twin environment whose next reset starts from this plant's current state."""
        env = StationEnv(
            self.scenario,
            plant="twin",
            reward=self.reward_kind,
            station=self.station,
            work_conserving=self.work_conserving,
            charge_below_frac=self.charge_below_frac,
            obs=self.obs_kind,
            max_robots=self.max_robots,
        )
        return env

    @property
    def now(self) -> float:
        """The running plant's clock (s)."""
        if self.sim is None:
            raise RuntimeError("no running plant: call reset() first")
        return self.sim.now

    def snapshot(self) -> Snapshot:
        """The running plant's state (:meth:`desim.sim.Simulation.snapshot`)."""
        if self.sim is None:
            raise RuntimeError("no running plant: call reset() first")
        return self.sim.snapshot()

    # ------------------------------------------------------------------ internals
    def _obs(self) -> np.ndarray:
        assert self.decision is not None
        if self.obs_kind == "set":
            self._last_obs = self._set_observer(self.decision, self.action_masks())
        else:
            self._last_obs = observe(self.decision)
        return self._last_obs

    def _dead_mask(self) -> np.ndarray:
        mask = np.zeros(self.action_space.n, dtype=bool)
        mask[-1] = True
        return mask


def _register() -> None:
    from agents import register_envs

    register_envs()


_register()
