"""What each experiment runs: its settings, its allocators, their labels (all data, here).

An *experiment* (``table3`` ... ``fig9``) is a list of :class:`Setting` (a scenario and the
overrides that make it: horizon T, task rate chi, robot count M) and a list of allocators. A
plan crosses them with the evaluation seeds (and, with ``--retrain``, the training seeds of
the learned allocators) into :class:`Entry` rows, one per row of ``results.csv``.

Everything that a reader may want to change (which allocators, which points on the figures'
axes, the labels beside the paper's names) is a constant in this module.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

from desim.scenario import Scenario, load_scenario, with_run_options

__all__ = [
    "ABLATION_ALLOCATORS",
    "EXPERIMENT_NAMES",
    "FIGURES",
    "FIGURE_ALLOCATORS",
    "LEARNED",
    "PAPER_BASELINES",
    "PAPER_BLOCK",
    "PAPER_METRICS",
    "REGIMES",
    "REFERENCE_BLOCK",
    "Entry",
    "ExperimentSpec",
    "Options",
    "Setting",
    "experiment_spec",
    "label_of",
    "regime_of",
    "paper_method_of",
]

# ----------------------------------------------------------------------------- allocators
#: block 1 of Tables 3 and 4: the paper's own methods (dqn is the paper's "DRL")
PAPER_BLOCK: tuple[str, ...] = ("pso", "ga", "aco", "dqn", "ddqn", "dtppo")
#: block 2: beyond the paper, references
REFERENCE_BLOCK: tuple[str, ...] = (
    "random",
    "greedy",
    "ly",
    "auction",
    "matching",
    "patrol",
    "routing",
)
#: Table 5, the ablation: RA, Ly, DTPPO without Lyapunov, Ly+DTPPO
ABLATION_ALLOCATORS: tuple[str, ...] = ("random", "ly", "dtppo-noly", "dtppo")
#: one line each on Figs. 8 and 9
FIGURE_ALLOCATORS: tuple[str, ...] = (
    "random",
    "greedy",
    "pso",
    "ga",
    "aco",
    "dqn",
    "ddqn",
    "dtppo",
    "routing",
)
#: the paper's baselines that DTPPO is compared against in the robustness claims
PAPER_BASELINES: tuple[str, ...] = ("pso", "ga", "aco", "dqn", "ddqn")
#: allocators that act from a checkpoint (retrained per setting with ``--retrain``)
LEARNED: tuple[str, ...] = ("dtppo", "dtppo-noly", "drl", "dqn", "ddqn")

#: the paper's five metrics, in its column order
PAPER_METRICS: tuple[str, ...] = (
    "completion_pct",
    "energy_wh",
    "mean_wait_min",
    "cost",
    "distance_m",
)

#: the paper's method name of an allocator (Tables 3, 4 and the figures)
PAPER_METHOD: dict[str, str] = {
    "pso": "PSO",
    "ga": "GA",
    "aco": "ACO",
    "dqn": "DRL",
    "ddqn": "DDQN",
    "dtppo": "DTPPO",
}
#: ... and in Table 5, where the names differ (the paper's "DTPPO" there is ours without Ly)
ABLATION_METHOD: dict[str, str] = {
    "random": "RA",
    "ly": "Ly",
    "dtppo-noly": "DTPPO",
    "dtppo": "Ly+DTPPO",
}
_LABELS: dict[str, str] = {
    "pso": "PSO (pso)",
    "ga": "GA (ga)",
    "aco": "ACO (aco)",
    "dqn": "DRL (dqn)",
    "ddqn": "DDQN (ddqn)",
    "dtppo": "DTPPO (dtppo)",
    "random": "RA (random)",
    "ly": "Ly (ly)",
}
_ABLATION_LABELS: dict[str, str] = {
    "random": "RA (random)",
    "ly": "Ly (ly)",
    "dtppo-noly": "DTPPO (dtppo-noly)",
    "dtppo": "Ly+DTPPO (dtppo)",
}

# ----------------------------------------------------------------------------- settings
TABLE4_HORIZONS: tuple[int, ...] = (100, 200, 300)
TABLE5_HORIZON = 300
FIG8_RATES: tuple[float, ...] = (0.1, 0.2, 0.3, 0.4, 0.5)
FIG9_ROBOTS: tuple[int, ...] = (2, 3, 4, 5, 6)

#: the heavy regime (docs/heavy_regime.md): figure axes around its operating point
HEAVY_FIG8_RATES: tuple[float, ...] = (1.2, 1.5, 1.8, 2.1, 2.4)
HEAVY_QUICK_FIG8_RATES: tuple[float, ...] = (1.2, 1.8, 2.4)
#: allocators that only the heavy regime adds. The look-ahead costs 0.15-0.2 s a decision
#: (about 100 s a run at T = 300, as much as the rest of a table's row together), so the
#: tables carry only the headline ``dtppo-lookahead``; greedy's ``lookahead`` is measured in
#: docs/results/heavy (tools/heavy_table.py) and by benchmarks/allocators.py.
HEAVY_TABLE_EXTRA: tuple[str, ...] = ("nearest", "dtppo-lookahead")
HEAVY_FIGURE_EXTRA: tuple[str, ...] = ("nearest",)
REGIMES: tuple[str, ...] = ("heavy", "default")


@dataclass(frozen=True)
class Regime:
    """Where a regime's experiments run: the scenario of the map table and of the station
    tables and figures, the figure's task rates, and the allocators it adds."""

    map_scenario: str
    station_scenario: str
    fig8_rates: tuple[float, ...]
    quick_fig8_rates: tuple[float, ...]
    table_extra: tuple[str, ...] = ()
    figure_extra: tuple[str, ...] = ()


#: ``--quick``: 2 seeds, short horizons, three points per figure
QUICK_SEEDS = 2
QUICK_HORIZON = 60
QUICK_TABLE4_HORIZONS: tuple[int, ...] = (20, 40, 60)
QUICK_FIG8_RATES: tuple[float, ...] = (0.1, 0.3, 0.5)
QUICK_FIG9_ROBOTS: tuple[int, ...] = (2, 4, 6)


def regime_of(name: str) -> Regime:
    """The settings of regime ``name`` (heavy: the benchmark; default: the sanity case)."""
    if name == "heavy":
        return Regime(
            "pathfinding_heavy",
            "gas_station_heavy",
            HEAVY_FIG8_RATES,
            HEAVY_QUICK_FIG8_RATES,
            HEAVY_TABLE_EXTRA,
            HEAVY_FIGURE_EXTRA,
        )
    if name == "default":
        return Regime("pathfinding", "gas_station", FIG8_RATES, QUICK_FIG8_RATES)
    raise ValueError(f"regime '{name}': unknown (have: {', '.join(REGIMES)})")


DEFAULT_SEEDS = 10
DEFAULT_SEED_BASE = 100
DEFAULT_TRAIN_SEEDS = 3
#: training seeds are 1..K (seed 1 made the shipped checkpoints); the trainer draws its
#: episode seeds from seed * 1000 upward, apart from the evaluation seeds 100...
FIRST_TRAIN_SEED = 1


@dataclass(frozen=True)
class FigureSpec:
    """One figure: the setting field on its x axis and which end of it is the easy one."""

    x: str  # "rate" or "robots"
    x_label: str
    easiest: str  # "min" or "max": where completion is expected highest
    title: str


FIGURES: dict[str, FigureSpec] = {
    "fig8": FigureSpec("rate", "task quantity chi (routine tasks / min)", "min", "Fig. 8"),
    "fig9": FigureSpec("robots", "robots M", "max", "Fig. 9"),
}

EXPERIMENT_NAMES: tuple[str, ...] = ("table3", "table4", "table5", "fig8", "fig9")


@dataclass(frozen=True)
class Setting:
    """A scenario and the overrides that make one point of an experiment (None: as is)."""

    scenario: str
    horizon_slots: int | None = None
    rate: float | None = None
    robots: int | None = None

    def resolve(self) -> Scenario:
        """The fully resolved scenario of this setting."""
        return with_run_options(
            load_scenario(self.scenario),
            horizon_slots=self.horizon_slots,
            robots=self.robots,
            rate=self.rate,
        )


@dataclass(frozen=True)
class ExperimentSpec:
    """One experiment: its settings (in report order) and allocators (in row order)."""

    name: str
    settings: tuple[Setting, ...]
    allocators: tuple[str, ...]
    title: str

    def label(self, allocator: str) -> str:
        """The row label of ``allocator`` in this experiment."""
        return label_of(self.name, allocator)


@dataclass(frozen=True)
class Options:
    """What a sweep runs; everything that changes a result, nothing about how it is run."""

    experiments: tuple[str, ...] = EXPERIMENT_NAMES
    seeds: tuple[int, ...] = tuple(range(DEFAULT_SEED_BASE, DEFAULT_SEED_BASE + DEFAULT_SEEDS))
    quick: bool = False
    scenario: str | None = None  # replaces every experiment's scenario
    allocators: tuple[str, ...] | None = None  # replaces every experiment's allocator list
    retrain: bool = False
    train_seeds: int = DEFAULT_TRAIN_SEEDS
    total_steps: int | None = None  # training steps with retrain (None: the trainer's default)
    regime: str = "heavy"  # heavy (the benchmark) or default (the sanity case)

    def train_seed_list(self) -> tuple[int, ...]:
        """The training seeds of ``--retrain``: 1..K."""
        return tuple(range(FIRST_TRAIN_SEED, FIRST_TRAIN_SEED + self.train_seeds))


@dataclass(frozen=True)
class Entry:
    """One row of results.csv before it has its metrics."""

    experiment: str
    order: tuple[int, int]  # (setting index, allocator index) inside the experiment
    setting: Setting
    allocator: str
    train_seed: int | None
    seed: int


def label_of(experiment: str, allocator: str) -> str:
    """The row label: the paper's name with ours in brackets where they differ."""
    if experiment == "table5":
        return _ABLATION_LABELS.get(allocator, _LABELS.get(allocator, allocator))
    return _LABELS.get(allocator, allocator)


def paper_method_of(experiment: str, allocator: str) -> str:
    """The paper's method name for an allocator in an experiment ('' when it has none)."""
    if experiment == "table5":
        return ABLATION_METHOD.get(allocator, "")
    return PAPER_METHOD.get(allocator, "")


def block_of(experiment: str, allocator: str) -> str:
    """'paper' for the paper's own methods, 'reference' for the others."""
    return "paper" if paper_method_of(experiment, allocator) else "reference"


def experiment_spec(name: str, options: Options) -> ExperimentSpec:
    """The settings and allocators of experiment ``name`` under ``options``."""
    quick = options.quick
    regime = regime_of(options.regime)
    tables = PAPER_BLOCK + REFERENCE_BLOCK + regime.table_extra
    figures = FIGURE_ALLOCATORS + regime.figure_extra
    station = options.scenario or regime.station_scenario
    if name == "table3":
        scenario = options.scenario or regime.map_scenario
        settings: Sequence[Setting] = [Setting(scenario, QUICK_HORIZON if quick else None)]
        allocators, title = tables, "Table 3: the MovingAI map (the paper's Pathfinding data set)"
    elif name == "table4":
        horizons = QUICK_TABLE4_HORIZONS if quick else TABLE4_HORIZONS
        settings = [Setting(station, t) for t in horizons]
        allocators = tables
        title = "Table 4: the gas-station map, T = " + ", ".join(map(str, horizons))
    elif name == "table5":
        settings = [Setting(station, QUICK_HORIZON if quick else TABLE5_HORIZON)]
        allocators, title = ABLATION_ALLOCATORS, "Table 5: ablation (RA, Ly, DTPPO, Ly+DTPPO)"
    elif name == "fig8":
        rates = regime.quick_fig8_rates if quick else regime.fig8_rates
        settings = [Setting(station, QUICK_HORIZON if quick else None, rate=r) for r in rates]
        allocators, title = figures, "Fig. 8: completion rate vs task quantity chi"
    elif name == "fig9":
        robots = QUICK_FIG9_ROBOTS if quick else FIG9_ROBOTS
        settings = [Setting(station, QUICK_HORIZON if quick else None, robots=m) for m in robots]
        allocators, title = figures, "Fig. 9: completion rate vs robot count M"
    else:
        raise ValueError(f"experiment '{name}': unknown (have: {', '.join(EXPERIMENT_NAMES)}, all)")
    if options.allocators is not None:
        allocators = options.allocators
    if options.scenario is not None:
        title += f", here on scenario `{options.scenario}`"
    else:
        title += f" ({options.regime} regime)"
    return ExperimentSpec(name, tuple(settings), tuple(allocators), title)


def plan_entries(options: Options) -> list[Entry]:
    """Every row of the sweep, in the order results.csv lists them."""
    entries: list[Entry] = []
    for name in options.experiments:
        spec = experiment_spec(name, options)
        for i, setting in enumerate(spec.settings):
            for j, allocator in enumerate(spec.allocators):
                learned = options.retrain and allocator in LEARNED
                train_seeds: Sequence[int | None] = options.train_seed_list() if learned else [None]
                for train_seed in train_seeds:
                    for seed in options.seeds:
                        entries.append(Entry(name, (i, j), setting, allocator, train_seed, seed))
    return entries
