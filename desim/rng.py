"""One seed in, named RNG streams out (docs/ARCHITECTURE.md habit 4).

Each source of randomness has a fixed index in :data:`STREAMS`; its generator is seeded from
``SeedSequence(seed, spawn_key=(index, *sub))``, so adding a robot (a ``sub`` key of the
``faults`` stream) or a new stream never changes the numbers of the others. No module-level
``random`` or ``np.random`` calls anywhere.
"""

from __future__ import annotations

from typing import Any

import numpy as np

__all__ = ["STREAMS", "generator_state", "restore_generator", "stream"]

STREAMS: dict[str, int] = {
    "routine": 0,
    "emergent": 1,
    "faults": 2,
    "noise": 3,
    "layout": 4,
    "policy": 5,
    "sync": 6,
    # the searches' own streams (agents.metaheuristics)
    "pso": 11,
    "ga": 12,
    "aco": 13,
    # the PPO trainer's per-env action sampling (agents.rollout), sub-streams (kind, env)
    "sampling": 14,
}


def stream(seed: int, name: str, *sub: int) -> np.random.Generator:
    """The generator of stream ``name`` (optionally a sub-stream, e.g. per robot) for ``seed``."""
    key = (STREAMS[name], *sub)
    return np.random.Generator(np.random.PCG64(np.random.SeedSequence(seed, spawn_key=key)))


def generator_state(gen: np.random.Generator) -> dict[str, Any]:
    """The JSON-serializable state of a PCG64 generator."""
    return dict(gen.bit_generator.state)


def restore_generator(state: dict[str, Any]) -> np.random.Generator:
    """A generator that continues exactly from ``state``."""
    bitgen = np.random.PCG64(0)  # seeded: no OS entropy is drawn for a state that is replaced
    bitgen.state = state  # type: ignore[assignment]  # numpy types it as a TypedDict
    return np.random.Generator(bitgen)
