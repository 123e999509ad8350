"""The runs of an experiment (`plan_runs`) and the resolved scenario of each (`make_scenario`)."""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path

from hmpcc.contract.scenario import Scenario, load_scenario, parse_setting, with_overrides
from hmpcc_launch.experiments.catalog import EXPERIMENTS, SETS, SNAPSHOT_RUN, controller_variant


@dataclass(frozen=True, slots=True)
class RunSpec:
    """One run of an experiment; `path` is its folder relative to the experiment folder."""

    set: str
    config: str  # n<robots> (sets A, B) or h<humans> (set C)
    controller: str  # a label of CONTROLLERS, or a user's package.module:Name
    robots: int
    humans: int
    seed: int
    duration: float  # [s]
    record_plans: bool = False
    settings: tuple[tuple[str, object], ...] = ()  # the experiment's --set (key, value) pairs

    @property
    def path(self) -> Path:
        folder = self.controller.replace(":", "-")  # package.module:Name: no colon in paths
        return Path(self.set, self.config, folder, f"seed{self.seed:02d}")


# what every run of an experiment sets itself, so a --set of it would be lost (and the flag to use)
_EXPERIMENT_KEYS = {
    "seed": " (seeds 0..runs-1: use --runs)",
    "duration": " (use --duration)",
    "robots.count": " (use --robots)",
    "humans.count": " (the set's human counts)",
    "robots.dynamics": " (the set's dynamics)",
    "controller.kind": " (use --controllers)",
}


def plan_runs(
    name: str,
    runs: int,
    *,
    robots: Sequence[int] | None = None,
    duration: float | None = None,
    controllers: Sequence[str] | None = None,
    settings: Sequence[tuple[str, object]] = (),
) -> list[RunSpec]:
    """The runs of experiment `name` (a set name or "all"): seeds 0..runs-1 per configuration.

    `robots` replaces the sets' robot counts, `duration` [s] their durations, `controllers`
    their controllers (labels of CONTROLLERS or a user's package.module:Name), and `settings`
    (``--set`` pairs) apply to every run.  Raises ValueError for an unknown name or
    controller, `runs` < 1, or bad counts/durations.
    """
    if name not in EXPERIMENTS:
        raise ValueError(f"unknown experiment {name!r}: choose one of {', '.join(EXPERIMENTS)}")
    if runs < 1:
        raise ValueError(f"--runs must be at least 1, got {runs}")
    if robots is not None and (not robots or min(robots) < 1):
        raise ValueError(f"--robots must be positive counts, got {list(robots)}")
    if duration is not None and not (duration > 0 and math.isfinite(duration)):
        raise ValueError(f"--duration must be a positive number of seconds, got {duration}")
    for key, _ in settings:
        if key in _EXPERIMENT_KEYS:
            raise ValueError(f"--set {key}: an experiment sets it for each run"
                             f"{_EXPERIMENT_KEYS[key]}")
    for label in controllers or ():
        controller_variant(label)
    if controllers is not None and not controllers:
        raise ValueError("--controllers: give at least one controller")
    out = []
    for es in SETS.values() if name == "all" else [SETS[name]]:
        counts = tuple(robots) if robots is not None else es.robots
        for n in counts:
            for h in es.humans:
                config = f"h{h}" if len(es.humans) > 1 else f"n{n}"
                for ctrl in controllers or es.controllers:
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
                                settings=tuple(settings),
                            )
                        )
    return out


def make_scenario(spec: RunSpec) -> Scenario:
    """The resolved scenario of a run: the set's built-in scenario with the run's overrides.

    In order: the set's own settings (its alpha), the controller variant's (``hmpcc-static``:
    ``controller.predictor=static``), the experiment's ``--set``, then the run's seed, counts,
    duration, controller and the set's dynamics.  The density and the starts come from the seed
    alone, so every controller of a configuration sees the same map and the same starts.
    """
    es = SETS[spec.set]
    kind, variant = controller_variant(spec.controller)
    settings = [("controller.alpha", es.alpha)] if es.alpha is not None else []
    settings += [parse_setting(text) for text in variant]
    settings += list(spec.settings)
    return with_overrides(
        load_scenario(es.scenario),
        seed=spec.seed,
        robots=spec.robots,
        humans=spec.humans,
        duration=spec.duration,
        controller=kind,
        dynamics=es.dynamics,
        settings=settings,
    )
