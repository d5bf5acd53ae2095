"""fast_frozen_init: the same objects as the dataclass's own __init__, still frozen."""

from __future__ import annotations

import dataclasses
import pickle

import numpy as np
import pytest

from desim.decision import Candidate, Decision
from desim.frozen import fast_frozen_init
from desim.trace import EVENT_TYPES, LegEnd, RunEnd, RunStart


def test_records_get_their_fields_and_defaults_and_stay_frozen():
    ev = LegEnd(1.5, 2, None, 3.0, 4.0, 5.0, 6.0, True)
    assert (ev.t, ev.robot, ev.task, ev.x, ev.y, ev.distance_m, ev.energy_wh, ev.interrupted) == (
        1.5,
        2,
        None,
        3.0,
        4.0,
        5.0,
        6.0,
        True,
    )
    assert ev == LegEnd(
        t=1.5, robot=2, task=None, x=3.0, y=4.0, distance_m=5.0, energy_wh=6.0, interrupted=True
    )
    with pytest.raises(dataclasses.FrozenInstanceError):
        ev.t = 2.0  # type: ignore[misc]
    assert dataclasses.replace(ev, x=9.0).x == 9.0 and ev.x == 3.0
    assert pickle.loads(pickle.dumps(ev)) == ev
    assert RunEnd(3.0).trace_digest == "" and RunEnd(3.0, "ab").trace_digest == "ab"
    start = RunStart(0.0, "s", 1, 2, 3, 4.0, 5.0, 6.0, 7.0, 8.0, 9.0, 10.0, True)
    assert (start.trace_format, start.allocator, start.scenario_digest) == (2, "", "")
    with pytest.raises(TypeError):
        LegEnd(1.0, 2)  # type: ignore[call-arg]


@pytest.mark.parametrize("cls", [*EVENT_TYPES.values(), Candidate])
def test_every_field_is_set_as_the_generated_init_sets_it(cls):
    fields = dataclasses.fields(cls)
    values = [f"value of {f.name}" for f in fields]
    fast = cls(*values)
    assert [getattr(fast, f.name) for f in fields] == values
    assert dataclasses.asdict(fast) == {f.name: v for f, v in zip(fields, values, strict=True)}


def test_a_dict_dataclass_is_set_through_its_dict():
    d = Decision(1.0, 0, (), np.array([True]), False, 0, None)  # type: ignore[arg-type]
    assert (d.t, d.robot, d.preemptive, d.n_slots, d.sim) == (1.0, 0, False, 0, None)
    with pytest.raises(dataclasses.FrozenInstanceError):
        d.t = 2.0  # type: ignore[misc]


def test_only_plain_frozen_dataclasses_are_accepted():
    @dataclasses.dataclass
    class Plain:
        x: int

    @dataclasses.dataclass(frozen=True)
    class Post:
        x: int

        def __post_init__(self) -> None:
            pass

    @dataclasses.dataclass(frozen=True)
    class Factory:
        x: list = dataclasses.field(default_factory=list)

    for cls in (Plain, Post, Factory, int):
        with pytest.raises(TypeError):
            fast_frozen_init(cls)
