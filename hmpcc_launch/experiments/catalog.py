"""The paper's experiment sets, the controllers they compare, and the paper's own numbers."""

from __future__ import annotations

from dataclasses import dataclass

from hmpcc.contract.scenario import is_reference


@dataclass(frozen=True, slots=True)
class ExperimentSet:
    """One of the paper's experiment sets (docs/design.md §9)."""

    name: str  # convex | maze | crowd: the CLI name and the folder
    paper: str  # A | B | C
    scenario: str  # built-in scenario
    dynamics: str
    robots: tuple[int, ...]  # robot counts
    humans: tuple[int, ...]  # human counts
    duration: float  # [s]
    controllers: tuple[str, ...]  # labels of CONTROLLERS
    alpha: float | None = None  # chance-constraint risk level, if the set fixes it


SETS: dict[str, ExperimentSet] = {
    "convex": ExperimentSet(
        "convex", "A", "convex", "double_integrator", (6,), (0,), 10.0, ("hmpcc", "baseline")
    ),
    "maze": ExperimentSet(
        "maze", "B", "maze", "single_integrator", (4, 6, 8, 10), (0,), 15.0, ("hmpcc", "baseline")
    ),
    "crowd": ExperimentSet(
        "crowd",
        "C",
        "crowd",
        "unicycle",
        (6,),
        (3, 6, 9),
        15.0,
        ("hmpcc", "baseline", "hmpcc-static"),
        alpha=0.1,
    ),
}
EXPERIMENTS = (*SETS, "all")

# controller label -> (controller.kind, the variant's `--set KEY=VALUE` settings)
CONTROLLERS: dict[str, tuple[str, tuple[str, ...]]] = {
    "hmpcc": ("hmpcc", ()),
    "baseline": ("baseline", ()),
    # the ablation: no human prediction (= `run … --set controller.predictor=static`)
    "hmpcc-static": ("hmpcc", ("controller.predictor=static",)),
}


def controller_variant(label: str) -> tuple[str, tuple[str, ...]]:
    """(controller.kind, --set settings) of a controller label: one of CONTROLLERS, or a
    user's ``package.module:Name``, run as it is.  ValueError for anything else."""
    if label in CONTROLLERS:
        return CONTROLLERS[label]
    if is_reference(label):
        return label, ()
    raise ValueError(f"--controllers: unknown controller {label!r}: choose from "
                     f"{', '.join(CONTROLLERS)} or give your own package.module:Name")

# The run whose plans are recorded for the Fig. 5 snapshots: (set, humans, controller, seed).
SNAPSHOT_RUN = ("crowd", 3, "hmpcc", 0)

# Paper Table I (set C, docs/design.md §9) by human count: E, H of HMPCC; success of baseline,
# HMPCC.
PAPER_TABLE_I = {
    3: {"E": 0.952, "H": -1.110, "baseline": 0.6, "hmpcc": 1.0},
    6: {"E": 0.942, "H": -1.613, "baseline": 0.2, "hmpcc": 1.0},
    9: {"E": 0.875, "H": -1.993, "baseline": 0.4, "hmpcc": 0.8},
}
# The authors' own code run here on set C (docs/design.md §9): HMPCC E and episodes; baseline E
# and collision-free episodes out of 10 (their flag: closer than D_s to a human or obstacle).
AUTHORS_CODE = {
    3: {"E": 0.958, "episodes": 5, "baseline_E": 0.889, "baseline_ok": 3},
    6: {"E": 0.930, "episodes": 4, "baseline_E": 0.856, "baseline_ok": 2},
    9: {"E": 0.718, "episodes": 4, "baseline_E": 0.835, "baseline_ok": 3},
}
