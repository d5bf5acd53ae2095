"""Defect 5 of issue 15: checkpoint loading checks args, sizes, shapes and finiteness before
building a network, and every failure is one CheckpointError (weights_only=True kept)."""

from __future__ import annotations

import io
import re
import zipfile
from pathlib import Path

import pytest
import torch

from agents.checkpoints import CheckpointError, load_checkpoint
from agents.evaluate import main as evaluate_main
from agents.learned_policy import LearnedPolicy
from desim.scenario import load_scenario

SHIPPED = Path(__file__).parents[2] / "agents" / "checkpoints" / "dtppo-gas_station.pt"


def _shipped() -> dict:
    return torch.load(SHIPPED, map_location="cpu", weights_only=True)


def _write(tmp_path: Path, data: dict, name: str = "bad.pt") -> Path:
    path = tmp_path / name
    torch.save(data, path)
    return path


@pytest.mark.parametrize("args", [None, 5, [1, 2], "a string", "[1, 2]", "5", "{"])
def test_args_of_any_type_is_a_policy_or_one_checkpoint_error(tmp_path, args):
    data = {**_shipped(), "args": args}
    path = _write(tmp_path, data)
    sc = load_scenario("gas_station")
    if args is None:
        LearnedPolicy(path, sc)  # no args: an older checkpoint, acts with the defaults
        return
    with pytest.raises(CheckpointError, match="'args'"):
        LearnedPolicy(path, sc)


def test_a_zip_of_junk_is_a_checkpoint_error(tmp_path):
    buf = io.BytesIO()
    with zipfile.ZipFile(buf, "w") as zf:
        zf.writestr("archive/data.pkl", b"\x80\x02junk")
        zf.writestr("archive/version", b"3\n")
    path = tmp_path / "junk.pt"
    path.write_bytes(buf.getvalue())
    with pytest.raises(CheckpointError, match="not a readable checkpoint"):
        load_checkpoint(path)
    path.write_bytes(b"PK\x03\x04" + b"\x00" * 100)
    with pytest.raises(CheckpointError, match="not a readable checkpoint"):
        load_checkpoint(path)


@pytest.mark.parametrize(
    "content",
    [b"hello\n", bytes(range(256)) * 12, b"PK\x03\x04" + b"\x00" * 100],
    ids=["text", "noise", "broken-zip"],
)
def test_a_file_that_is_no_checkpoint_gets_one_complete_line(tmp_path, content):
    """Issue 26: not torch's paragraph cut off mid-sentence."""
    path = tmp_path / "x.pt"
    path.write_bytes(content)
    with pytest.raises(CheckpointError) as err:
        load_checkpoint(path)
    text = str(err.value)
    assert "\n" not in text and len(text) < len(str(path)) + 140, text
    assert re.fullmatch(
        r".*x\.pt: not a readable checkpoint \(torch\.load cannot read it: [^()]+\)", text
    )
    assert "Re-running" not in text and "weights_only` argument" not in text


def test_a_checkpoint_for_another_scenario_names_what_it_was_trained_on():
    with pytest.raises(CheckpointError) as err:
        LearnedPolicy(str(SHIPPED), load_scenario("tiny"))
    text = str(err.value)
    assert "trained on scenario 'gas_station' with 4 robots (dtppo)" in text, text
    assert "observations of size" in text


def test_non_finite_weights_are_refused(tmp_path):
    data = _shipped()
    data["actor"] = {k: torch.full_like(v, float("nan")) for k, v in data["actor"].items()}
    with pytest.raises(CheckpointError, match="NaN or infinite"):
        load_checkpoint(_write(tmp_path, data))
    data = _shipped()
    data["critic"]["0.weight"][0, 0] = float("inf")
    with pytest.raises(CheckpointError, match="critic.0.weight"):
        load_checkpoint(_write(tmp_path, data))


def test_sizes_are_capped_before_anything_is_allocated(tmp_path):
    data = {**_shipped(), "hidden": 10**7}
    with pytest.raises(CheckpointError, match="'hidden'"):
        load_checkpoint(_write(tmp_path, data))
    data = {**_shipped(), "hidden": 4000}  # in range, but the weights are not that shape
    with pytest.raises(CheckpointError, match="has shape"):
        load_checkpoint(_write(tmp_path, data))


@pytest.mark.parametrize(
    ("field", "value"),
    [("obs_dim", True), ("obs_dim", -3), ("n_actions", 1.5), ("layout", [1, 2]), ("net", 7)],
)
def test_bad_fields_are_one_checkpoint_error(tmp_path, field, value):
    data = {**_shipped(), field: value}
    with pytest.raises(CheckpointError, match=f"'{field}'"):
        load_checkpoint(_write(tmp_path, data))


def test_wrong_weight_names_shapes_and_types(tmp_path):
    data = _shipped()
    data["actor"]["extra"] = torch.zeros(1)
    with pytest.raises(CheckpointError, match="do not fit"):
        load_checkpoint(_write(tmp_path, data))
    data = _shipped()
    data["actor"]["fixed.bias"] = torch.zeros(3)
    with pytest.raises(CheckpointError, match="has shape"):
        load_checkpoint(_write(tmp_path, data))
    data = _shipped()
    data["actor"]["fixed.bias"] = torch.zeros(2, dtype=torch.int64)
    with pytest.raises(CheckpointError, match="not a float tensor"):
        load_checkpoint(_write(tmp_path, data))
    data = {**_shipped(), "actor": [1, 2]}
    with pytest.raises(CheckpointError, match="not a dictionary"):
        load_checkpoint(_write(tmp_path, data))


def test_the_shipped_checkpoints_still_load():
    for path in sorted(SHIPPED.parent.glob("*.pt")):
        load_checkpoint(path)


def test_evaluate_reports_a_bad_checkpoint_in_one_line(tmp_path, capsys):
    data = {**_shipped(), "args": [1]}
    path = _write(tmp_path, data)
    code = evaluate_main(["--checkpoint", str(path), "--scenario", "gas_station", "--seeds", "1"])
    err = capsys.readouterr().err
    assert code == 2 and err.startswith("error: ") and err.count("\n") == 1, err


def test_a_malicious_pickle_is_still_refused(tmp_path):
    import pickle

    class Evil:
        def __reduce__(self):
            return (print, ("owned",))

    path = tmp_path / "evil.pt"
    with open(path, "wb") as fh:
        pickle.dump(Evil(), fh)
    with pytest.raises(CheckpointError):
        load_checkpoint(path)
