"""The runs of an experiment (`plan_runs`) and the resolved scenario of each (`make_scenario`)."""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass, replace
from pathlib import Path

from hmpcc.contract.scenario import Scenario, load_scenario, with_overrides
from hmpcc_launch.experiments.catalog import CONTROLLERS, EXPERIMENTS, SETS, SNAPSHOT_RUN


@dataclass(frozen=True, slots=True)
class RunSpec:
    """One run of an experiment; `path` is its folder relative to the experiment folder."""

    set: str
    config: str  # n<robots> (sets A, B) or h<humans> (set C)
    controller: str  # a label of CONTROLLERS
    robots: int
    humans: int
    seed: int
    duration: float  # [s]
    record_plans: bool = False

    @property
    def path(self) -> Path:
        return Path(self.set, self.config, self.controller, f"seed{self.seed:02d}")


def plan_runs(
    name: str, runs: int, *, robots: Sequence[int] | None = None, duration: float | None = None
) -> list[RunSpec]:
    """The runs of experiment `name` (a set name or "all"): seeds 0..runs-1 per configuration.

    `robots` replaces the sets' robot counts and `duration` [s] their durations.  Raises
    ValueError for an unknown name, `runs` < 1, or bad counts/durations.
    """
    if name not in EXPERIMENTS:
        raise ValueError(f"unknown experiment {name!r}: choose one of {', '.join(EXPERIMENTS)}")
    if runs < 1:
        raise ValueError(f"--runs must be at least 1, got {runs}")
    if robots is not None and (not robots or min(robots) < 1):
        raise ValueError(f"--robots must be positive counts, got {list(robots)}")
    if duration is not None and not (duration > 0 and math.isfinite(duration)):
        raise ValueError(f"--duration must be a positive number of seconds, got {duration}")
    out = []
    for es in SETS.values() if name == "all" else [SETS[name]]:
        counts = tuple(robots) if robots is not None else es.robots
        for n in counts:
            for h in es.humans:
                config = f"h{h}" if len(es.humans) > 1 else f"n{n}"
                for ctrl in es.controllers:
                    for seed in range(runs):
                        plans = (es.name, h, ctrl, seed) == SNAPSHOT_RUN
                        out.append(
                            RunSpec(
                                es.name,
                                config,
                                ctrl,
                                n,
                                h,
                                seed,
                                duration if duration is not None else es.duration,
                                record_plans=plans,
                            )
                        )
    return out


def make_scenario(spec: RunSpec) -> Scenario:
    """The resolved scenario of a run: the set's built-in scenario with the run's overrides.

    The density and the starts come from the seed alone, so every controller of a configuration
    sees the same map and the same starts.
    """
    es = SETS[spec.set]
    kind, extra = CONTROLLERS[spec.controller]
    s = with_overrides(
        load_scenario(es.scenario),
        seed=spec.seed,
        robots=spec.robots,
        humans=spec.humans,
        duration=spec.duration,
        controller=kind,
        dynamics=es.dynamics,
    )
    if es.alpha is not None:
        extra = {"alpha": es.alpha, **extra}
    if extra:
        s = replace(s, controller=replace(s.controller, **extra))
    return s
