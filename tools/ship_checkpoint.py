"""Copy a trained checkpoint into agents/checkpoints/ with its stored paths made relative.

    python tools/ship_checkpoint.py RUN/policy.pt agents/checkpoints/dtppo-gas_station_heavy.pt

The training arguments stored in a checkpoint hold the folders it was written to and read
from (``out``, ``init``, ``resume``); a shipped file must not carry the paths of the machine
that trained it, so each becomes ``runs/<last two parts>``. The weights are copied as they are.
"""

from __future__ import annotations

import json
import sys
from pathlib import PurePath

from agents.checkpoints import load_checkpoint, save_checkpoint


def _relative(path: str) -> str:
    parts = PurePath(path).parts
    return str(PurePath("runs", *parts[-2:])) if path else path


def main() -> int:
    src, dst = sys.argv[1], sys.argv[2]
    data = load_checkpoint(src)
    args = json.loads(data.get("args") or "{}")
    for key in ("out", "init", "resume"):
        if isinstance(args.get(key), str) and args[key]:
            args[key] = _relative(args[key])
    data["args"] = json.dumps(args)
    data.pop("optimizer", None)
    data.pop("critic_optimizer", None)
    save_checkpoint(dst, data)
    print(f"{dst}: {json.dumps({k: args.get(k) for k in ('out', 'init')})}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
