"""Allocators that learn or search: DTPPO and its baselines, the paper's experiments.

Importing ``agents`` registers the Gymnasium environment ``gastwin/Station-v0``
(:class:`agents.env.StationEnv`, loaded only when it is made), so that
``gym.make("agents:gastwin/Station-v0")`` works in a fresh interpreter: Gymnasium imports the
module named before the colon, then makes the id. (Gymnasium 1.x no longer loads plugins from
the ``gymnasium.envs`` entry-point group, so an entry point alone would not register it.)
Without gymnasium (an install without the ``learning`` extra) nothing is registered, and the
classical allocators work as ever.
"""

ENV_ID = "gastwin/Station-v0"


def register_envs() -> None:
    """Register ``gastwin/Station-v0`` with Gymnasium (once; a lazy entry point)."""
    import gymnasium as gym

    if ENV_ID not in gym.registry:
        gym.register(id=ENV_ID, entry_point="agents.env:StationEnv")


try:
    register_envs()
except ModuleNotFoundError as _err:  # gymnasium comes with the learning extra
    if _err.name != "gymnasium":
        raise
