"""The layers of docs/ARCHITECTURE.md hold: nothing imports upward, and no module outside
``desim`` touches a private attribute of the plant."""

from __future__ import annotations

import ast
from pathlib import Path

import pytest
import simpy

ROOT = Path(__file__).parents[1]
#: what each package may import of ours (planning <- desim <- agents; web_viewer on desim)
ALLOWED = {
    "planning": {"planning"},
    "desim": {"planning", "desim"},
    "agents": {"planning", "desim", "agents"},
    "web_viewer": {"planning", "desim", "web_viewer"},
}
OURS = set(ALLOWED)
OUTSIDE = ("agents", "web_viewer", "planning", "benchmarks", "tools")
#: receivers that name a plant object (the plant, its twin, a fork, a decision, a record...)
PLANT_RECEIVERS = {
    "sim", "plant", "physical", "twin", "ahead", "fork", "simulation", "decision", "recorder",
    "station", "queue", "robot", "r", "task",
}  # fmt: skip
#: SimPy's own attributes (benchmarks/plant.py counts SimPy's events on a bare environment
#: and on the plant's alike; they are SimPy's, not the plant's)
SIMPY_PRIVATE = {k for k in vars(simpy.Environment()) if k.startswith("_")}


def _modules(package: str) -> list[Path]:
    return sorted((ROOT / package).rglob("*.py"))


def _private(name: str) -> bool:
    return name.startswith("_") and not name.startswith("__")


def _imports(path: Path) -> set[str]:
    tree = ast.parse(path.read_text(encoding="utf-8"))
    out: set[str] = set()
    for node in ast.walk(tree):
        if isinstance(node, ast.Import):
            out.update(alias.name.split(".")[0] for alias in node.names)
        elif isinstance(node, ast.ImportFrom) and node.module and node.level == 0:
            out.add(node.module.split(".")[0])
    return out & OURS


@pytest.mark.parametrize("package", sorted(ALLOWED))
def test_nothing_imports_upward(package):
    for path in _modules(package):
        upward = _imports(path) - ALLOWED[package]
        assert not upward, f"{path.relative_to(ROOT)} imports {sorted(upward)}"


def _desim_private_names() -> set[str]:
    """Every private method and ``self._x`` attribute defined in desim."""
    names: set[str] = set()
    for path in _modules("desim"):
        for node in ast.walk(ast.parse(path.read_text(encoding="utf-8"))):
            if isinstance(node, ast.FunctionDef | ast.AsyncFunctionDef) and _private(node.name):
                names.add(node.name)
            elif (
                isinstance(node, ast.Attribute)
                and isinstance(node.value, ast.Name)
                and node.value.id == "self"
                and _private(node.attr)
            ):
                names.add(node.attr)
    return names - SIMPY_PRIVATE


def private_accesses(source: str, plant_names: set[str]) -> list[tuple[int, str]]:
    """``x._name`` in ``source`` where ``_name`` is private to the plant (defined in desim) or
    ``x`` names a plant object; ``self._name`` and ``cls._name`` are the module's own."""
    found = []
    for node in ast.walk(ast.parse(source)):
        if not (isinstance(node, ast.Attribute) and _private(node.attr)):
            continue
        if node.attr in SIMPY_PRIVATE:
            continue
        value = node.value
        if isinstance(value, ast.Name) and value.id in ("self", "cls"):
            continue
        receiver = (
            value.id
            if isinstance(value, ast.Name)
            else value.attr
            if isinstance(value, ast.Attribute)
            else ""
        )
        if node.attr in plant_names or receiver in PLANT_RECEIVERS:
            found.append((node.lineno, ast.unparse(node)))
    return found


def test_the_check_finds_what_it_looks_for():
    names = _desim_private_names()
    assert {"_interarrival", "_start_processes", "_backlog_min"} <= names
    code = "sim._interarrival('routine', 0.3)\nx = decision.sim._x\nself._own = 1\n"
    assert sorted(private_accesses(code, names)) == [
        (1, "sim._interarrival"),
        (2, "decision.sim._x"),
    ]


def test_no_module_outside_desim_reads_a_private_attribute_of_the_plant():
    names = _desim_private_names()
    offences = [
        f"{path.relative_to(ROOT)}:{line}: {text}"
        for package in OUTSIDE
        for path in _modules(package)
        for line, text in private_accesses(path.read_text(encoding="utf-8"), names)
    ]
    assert not offences, "\n".join(offences)


#: names that hold a plant or a view of one outside desim (a decision's ``sim``, the viewer's
#: ``plant``, a fork, the twin's plant, its records)
PLANT_HOLDERS = {
    "sim", "plant", "physical", "ahead", "fork", "simulation", "decision",
}  # fmt: skip


def _chain(node: ast.expr) -> list[str]:
    """The names along ``a.b[c].d``'s base: ['a', 'b'] (the last attribute left out)."""
    names: list[str] = []
    node = node.value if isinstance(node, ast.Attribute | ast.Subscript) else node
    while True:
        if isinstance(node, ast.Attribute):
            names.append(node.attr)
            node = node.value
        elif isinstance(node, ast.Subscript):
            node = node.value
        elif isinstance(node, ast.Call):
            node = node.func
        else:
            if isinstance(node, ast.Name):
                names.append(node.id)
            return names[::-1]


def plant_writes(source: str) -> list[tuple[int, str]]:
    """Assignments, augmented assignments and deletions through a plant object (``sim.x = 1``,
    ``decision.sim.robots[0].battery_wh -= 1``, ``plant.env.now = t``), and ``setattr`` on
    one: outside desim a plant changes only through its public methods (``answer``,
    ``add_task``, ...). ``self.sim = ...`` rebinds the caller's own attribute: not a write."""
    found = []
    for node in ast.walk(ast.parse(source)):
        targets: list[ast.expr] = []
        if isinstance(node, ast.Assign):
            targets = list(node.targets)
        elif isinstance(node, ast.AugAssign | ast.AnnAssign):
            targets = [node.target]
        elif isinstance(node, ast.Delete):
            targets = list(node.targets)
        elif (
            isinstance(node, ast.Call)
            and isinstance(node.func, ast.Name)
            and node.func.id in ("setattr", "delattr")
            and node.args
        ):
            targets = [ast.Attribute(value=node.args[0], attr="?", ctx=ast.Store())]
        for target in targets:
            for one in target.elts if isinstance(target, ast.Tuple | ast.List) else [target]:
                if not isinstance(one, ast.Attribute | ast.Subscript):
                    continue
                chain = _chain(one)
                if chain[:1] in (["self"], ["cls"]) and len(chain) == 1:
                    continue  # self.plant = ...: the module's own attribute
                if PLANT_HOLDERS & set(chain):
                    found.append((node.lineno, ast.unparse(one)))
    return found


def test_the_write_check_finds_what_it_looks_for():
    code = (
        "sim.finished = True\n"
        "decision.sim.robots[0].battery_wh -= 1.0\n"
        "self.plant.env.now = t\n"
        "setattr(plant, 'seed', 3)\n"
        "self.plant = replace(self.plant, now=t)\n"
        "self.sim = Simulation(sc)\n"
        "frame.t = 1\n"
    )
    assert [line for line, _ in plant_writes(code)] == [1, 2, 3, 4]


def test_no_module_outside_desim_writes_to_the_plant():
    offences = [
        f"{path.relative_to(ROOT)}:{line}: {text}"
        for package in OUTSIDE
        for path in _modules(package)
        for line, text in plant_writes(path.read_text(encoding="utf-8"))
    ]
    assert not offences, "\n".join(offences)


def test_a_plant_view_cannot_be_written_to():
    from desim.sim import Simulation
    from tests.desim.helpers import tiny

    sim = Simulation(tiny(), seed=1)
    view = sim.view
    with pytest.raises(AttributeError):
        view.now = 5.0  # type: ignore[misc]
    with pytest.raises(AttributeError):
        view._sim = None  # type: ignore[misc]
    with pytest.raises(TypeError):
        view.tasks[99] = None  # type: ignore[index]
    assert not hasattr(view, "env") and not hasattr(view, "answer")
    assert view.now == sim.now == sim.env.now and view.robots == tuple(sim.robots)
