"""Scenario variants drawn per training episode: training under load (issue: train where
allocation matters, not only at the default point).

A :class:`ScenarioRange` turns a base scenario and a seed into a variant with the routine task
rate chi, the service times (all kinds and alarms scaled by one factor) and the fleet size M
drawn from ranges. With probability ``light_share`` the rate is drawn from ``light_rate``
instead, so the learner also sees the light-load regime where every sane allocator reaches
the completion ceiling (it must not forget how to behave there). Everything else, the
station and the battery included, stays the base scenario's. Draws come from their own
stream (``SeedSequence(seed, spawn_key=(7,))``), apart from the plant's streams of the seed.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from desim.scenario import Scenario, with_overrides

__all__ = ["HEAVY_RANGE", "ScenarioRange"]


@dataclass(frozen=True)
class ScenarioRange:
    """Ranges of the per-episode variants (closed intervals; ``robots``: the choices)."""

    rate_per_min: tuple[float, float] = (1.2, 2.2)
    service_scale: tuple[float, float] = (0.8, 1.25)
    robots: tuple[int, ...] = (3, 4, 5, 6)
    light_share: float = 0.15
    light_rate: tuple[float, float] = (0.3, 0.9)

    def sample(self, base: Scenario, seed: int) -> Scenario:
        """The variant of episode ``seed``."""
        rng = np.random.default_rng(np.random.SeedSequence(seed, spawn_key=(7,)))
        light = rng.random() < self.light_share
        lo, hi = self.light_rate if light else self.rate_per_min
        scale = float(rng.uniform(*self.service_scale))
        updates: dict[str, object] = {
            "tasks.routine_rate_per_min": float(rng.uniform(lo, hi)),
            "robots.count": int(rng.choice(self.robots)),
        }
        kinds = {
            name: {**kind.model_dump(), "service_s": kind.service_s * scale}
            for name, kind in base.tasks.kinds.items()
        }
        updates["tasks.kinds"] = kinds
        updates["tasks.emergent.service_s"] = base.tasks.emergent.service_s * scale
        return with_overrides(base, **updates)


#: the range the shipped heavy-regime checkpoints trained on
HEAVY_RANGE = ScenarioRange()
