"""Checkpoints of learned allocators: save, load (``weights_only=True``) and validate.

A checkpoint is a plain dictionary of tensors and primitive values (``torch.load`` with
``weights_only=True`` accepts nothing else): ``format``, ``algo``, ``obs_dim``, ``n_actions``,
``hidden``, ``actor`` and ``critic`` state dicts (a Q-network for DQN), the training ``args``,
``global_step``, and optionally the optimizer state for resuming. A file that is not such a
dictionary, or whose shapes do not fit the scenario, raises :class:`CheckpointError` with one
line naming the file and what is wrong, never an error from deep inside torch.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from pathlib import Path as FsPath
from typing import Any

from desim.atomic import replacing
from desim.errors import PolicyError

__all__ = ["FORMAT", "CheckpointError", "load_checkpoint", "save_checkpoint", "trained_for"]

FORMAT = "gastwin-checkpoint-1"
_REQUIRED = ("format", "algo", "obs_dim", "n_actions", "hidden")


class CheckpointError(PolicyError):
    """A checkpoint file that cannot be used (unreadable, corrupt, or for another shape).

    A PolicyError, so the plant's command line reports it in one line with exit status 2."""


def save_checkpoint(path: str | FsPath, data: dict[str, Any]) -> None:
    """Write ``data`` (with ``format`` set) atomically: a crash never leaves half a file."""
    path = FsPath(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    import torch  # here, not at module level: CheckpointError must import without torch

    with replacing(path, "wb") as fh:
        torch.save({**data, "format": FORMAT}, fh)


MAX_FILE_BYTES = 512 * 2**20  # the shipped checkpoints are well under 1 MB
MAX_HIDDEN = 4096
MAX_OBS_DIM = 100_000
MAX_ACTIONS = 1026  # tasks.candidates <= 64 in any scenario; generous for other envs
MAX_PARAMETERS = 50_000_000
_WEIGHTS = ("actor", "critic", "q")


def load_checkpoint(
    path: str | FsPath,
    *,
    obs_dim: int | Callable[[dict[str, Any]], int | None] | None = None,
    n_actions: int | Callable[[dict[str, Any]], int | None] | None = None,
) -> dict[str, Any]:
    """Load and validate a checkpoint; ``obs_dim`` / ``n_actions``: what the scenario needs
    (either may be a function of the checkpoint's fields: the size depends on its net, and a
    ``general`` set net fits any number of robots and candidate slots).

    Everything is checked before any network is built: the fields' types and ranges (sizes
    capped), ``args`` (JSON of an object), the weights' names and shapes against the network
    the fields describe (built on torch's meta device, so nothing is allocated) and that every
    weight is finite. Any failure is one :class:`CheckpointError`."""
    path = FsPath(path)
    if not path.is_file():
        raise CheckpointError(f"{path}: checkpoint file not found")
    if path.stat().st_size > MAX_FILE_BYTES:
        raise CheckpointError(f"{path}: larger than {MAX_FILE_BYTES} bytes, not a checkpoint")
    import torch

    try:
        data = torch.load(path, map_location="cpu", weights_only=True)
    except Exception as err:  # noqa: BLE001 - torch raises anything from a corrupt archive
        raise CheckpointError(
            f"{path}: not a readable checkpoint ({_why_unreadable(err)})"
        ) from None
    if not isinstance(data, dict):
        raise CheckpointError(f"{path}: not a checkpoint dictionary")
    missing = [k for k in _REQUIRED if k not in data]
    if missing:
        raise CheckpointError(f"{path}: missing field '{missing[0]}'")
    if data["format"] != FORMAT:
        raise CheckpointError(f"{path}: format {str(data['format'])[:40]!r}, expected '{FORMAT}'")
    _check_fields(path, data)
    if callable(obs_dim):
        obs_dim = obs_dim(data)
    if obs_dim is not None and data["obs_dim"] != obs_dim:
        raise CheckpointError(
            f"{path}: {trained_for(data)}: made for observations of size {data['obs_dim']}, "
            f"the scenario has {obs_dim}"
        )
    if callable(n_actions):
        n_actions = n_actions(data)
    if n_actions is not None and data["n_actions"] != n_actions:
        raise CheckpointError(
            f"{path}: {trained_for(data)}: made for {data['n_actions']} actions, the scenario "
            f"has {n_actions}"
        )
    _check_weights(path, data)
    return data


def _why_unreadable(err: Exception) -> str:
    """One complete clause for what torch said about a file it could not load (its messages
    run to paragraphs; the first sentence, or only the kind of error when that is long)."""
    import re

    text = re.sub(
        r"^\[[^\]]*\]\s*\.?\s*", "", " ".join(str(err).split())
    )  # "[enforce fail at ...]"
    first = text.split(". ")[0].rstrip(".")
    if len(first) < 12 or len(first) > 100 or not re.search("[a-z]{3}", first):
        return f"torch.load cannot read it: {type(err).__name__}"
    return f"torch.load cannot read it: {first}"


def trained_for(data: dict[str, Any]) -> str:
    """What a checkpoint was trained on, from its fields: ``trained on scenario
    'gas_station' with 4 robots (dtppo)`` (the fleet size from its training options, else the
    scenario's own when it is a built-in one)."""
    import json

    try:
        args = json.loads(data["args"]) if isinstance(data.get("args"), str) else {}
    except ValueError:
        args = {}
    args = args if isinstance(args, dict) else {}
    name = data.get("scenario") if isinstance(data.get("scenario"), str) else args.get("scenario")
    if not isinstance(name, str) or not name:
        return f"a {data.get('algo', 'learned')} checkpoint of unknown training scenario"
    robots = args.get("robots")
    if not isinstance(robots, int) or isinstance(robots, bool):
        try:
            from desim.scenario import builtin_names, load_scenario

            robots = load_scenario(name).robots.count if name in builtin_names() else None
        except Exception:  # noqa: BLE001 - a description must not fail
            robots = None
    fleet = f" with {robots} robots" if robots is not None else ""
    return f"trained on scenario '{name[:60]}'{fleet} ({str(data.get('algo'))[:40]})"


def _int_field(path: FsPath, data: dict[str, Any], name: str, lo: int, hi: int) -> None:
    value = data[name]
    if isinstance(value, bool) or not isinstance(value, int) or not lo <= value <= hi:
        raise CheckpointError(f"{path}: field '{name}' is {str(value)[:40]}, expected {lo}..{hi}")


def _check_fields(path: FsPath, data: dict[str, Any]) -> None:
    if not isinstance(data["algo"], str) or not 0 < len(data["algo"]) <= 64:
        raise CheckpointError(f"{path}: field 'algo' is not a name")
    _int_field(path, data, "obs_dim", 1, MAX_OBS_DIM)
    _int_field(path, data, "n_actions", 2, MAX_ACTIONS)
    _int_field(path, data, "hidden", 1, MAX_HIDDEN)
    net = data.get("net")
    if net not in (None, "slot", "mlp", "set"):
        raise CheckpointError(
            f"{path}: field 'net' is {str(net)[:40]!r}, expected 'slot', 'set' or none"
        )
    if net == "set":
        _check_set_fields(path, data)
    if data.get("general") is not None and (net != "set" or not isinstance(data["general"], bool)):
        raise CheckpointError(f"{path}: field 'general' is only for a set net, true or false")
    if net == "slot":
        layout = data.get("layout")
        if (
            not isinstance(layout, list | tuple)
            or len(layout) != 4
            or any(isinstance(v, bool) or not isinstance(v, int) or v < 0 for v in layout)
            or layout[0] + layout[1] * layout[2] + layout[3] != data["obs_dim"]
            or layout[1] + 2 != data["n_actions"]
        ):
            raise CheckpointError(
                f"{path}: field 'layout' does not describe observations of size "
                f"{data['obs_dim']} and {data['n_actions']} actions"
            )
    args = data.get("args")
    if args is not None:
        import json

        try:
            parsed = json.loads(args) if isinstance(args, str) and len(args) < 2**20 else None
        except ValueError:
            parsed = None
        if not isinstance(parsed, dict):
            raise CheckpointError(f"{path}: field 'args' is not the JSON of an object")
    if not any(k in data for k in ("actor", "q")):
        raise CheckpointError(f"{path}: has neither 'actor' nor 'q' weights")


def _check_set_fields(path: FsPath, data: dict[str, Any]) -> None:
    """The set network's layout [max_robots, slots, robot, task, global features], width and
    depth (agents.set_net): whole numbers in range that describe the observation size."""
    layout = data.get("layout")
    if (
        not isinstance(layout, list | tuple)
        or len(layout) != 5
        or any(isinstance(v, bool) or not isinstance(v, int) or not 0 < v <= 4096 for v in layout)
        or layout[4] + layout[0] * layout[2] + layout[1] * layout[3] != data["obs_dim"]
        or layout[1] + 2 != data["n_actions"]
    ):
        raise CheckpointError(
            f"{path}: field 'layout' does not describe a set observation of size "
            f"{data['obs_dim']} and {data['n_actions']} actions"
        )
    for name in ("d_model", "layers"):
        if name not in data:
            raise CheckpointError(f"{path}: missing field '{name}'")
    _int_field(path, data, "d_model", 4, MAX_HIDDEN)
    _int_field(path, data, "layers", 1, 16)
    if data["d_model"] % 4:
        raise CheckpointError(f"{path}: field 'd_model' is {data['d_model']}, not a multiple of 4")


def _expected_shapes(data: dict[str, Any]) -> dict[str, dict[str, tuple[int, ...]]]:
    """The state-dict shapes of the networks the fields describe (nothing allocated)."""
    import torch

    from agents.networks import ObsLayout, SlotScorer, mlp

    hidden, obs, n = data["hidden"], data["obs_dim"], data["n_actions"]
    if data.get("net") == "set":
        from agents.set_net import SetCritic, SetScorer
        from agents.set_obs import SetLayout

        lay = SetLayout(*data["layout"])
        with torch.device("meta"):
            actor = SetScorer(lay, data["d_model"], data["layers"])
            set_critic = SetCritic(lay, data["d_model"], data["layers"])
        shapes = {k: tuple(v.shape) for k, v in actor.state_dict().items()}
        return {
            "actor": shapes,
            "q": shapes,
            "critic": {k: tuple(v.shape) for k, v in set_critic.state_dict().items()},
        }
    with torch.device("meta"):
        if data.get("net") == "slot":
            scorer: torch.nn.Module = SlotScorer(ObsLayout(*data["layout"]), hidden)
        else:
            scorer = mlp(obs, n, hidden)
        critic = mlp(obs, 1, hidden)
    shapes = {k: tuple(v.shape) for k, v in scorer.state_dict().items()}
    return {
        "actor": shapes,
        "q": shapes,
        "critic": {k: tuple(v.shape) for k, v in critic.state_dict().items()},
    }


def _check_weights(path: FsPath, data: dict[str, Any]) -> None:
    import torch

    expected = _expected_shapes(data)
    if sum(math.prod(s) for s in expected["actor"].values()) > MAX_PARAMETERS:
        raise CheckpointError(f"{path}: a network of more than {MAX_PARAMETERS} parameters")
    for key in _WEIGHTS:
        if key not in data:
            continue
        weights = data[key]
        if not isinstance(weights, dict):
            raise CheckpointError(f"{path}: '{key}' is not a dictionary of weights")
        want = expected[key]
        if set(weights) != set(want):
            odd = sorted(str(k) for k in set(weights) ^ set(want))[0]
            raise CheckpointError(f"{path}: '{key}' weights do not fit (name {odd[:60]!r})")
        for name, shape in want.items():
            tensor = weights[name]
            if not isinstance(tensor, torch.Tensor) or not tensor.is_floating_point():
                raise CheckpointError(f"{path}: '{key}.{name}' is not a float tensor")
            if tuple(tensor.shape) != shape:
                raise CheckpointError(
                    f"{path}: '{key}.{name}' has shape {tuple(tensor.shape)}, expected {shape}"
                )
            if not bool(torch.isfinite(tensor).all()):
                raise CheckpointError(f"{path}: '{key}.{name}' holds NaN or infinite weights")
