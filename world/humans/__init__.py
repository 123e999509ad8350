"""The humans of the simulation: three models behind one interface (docs/design.md §5).

`make_humans` builds the scenario's model; every model has ``ids``, ``xy``, ``heading`` and
``step(dt, robot_xy)`` (`world.humans.base.HumanModel`) and draws from its own random stream,
so a lockstep run reproduces the in-process run exactly whichever model runs.
"""

from __future__ import annotations

from hmpcc.contract.scenario import STREAM_HUMANS, Scenario, rng_for
from hmpcc.contract.scenario.config import STREAM_SOCIAL_FORCE
from hmpcc.model.geometry import Environment
from world.humans.base import HumanModel, walkable_space
from world.humans.replay import ReplayCrowd
from world.humans.social_force import SocialForceCrowd
from world.humans.walkers import HumanCrowd

__all__ = ["HumanCrowd", "HumanModel", "ReplayCrowd", "SocialForceCrowd", "make_humans",
           "walkable_space"]


def make_humans(scenario: Scenario, env: Environment) -> HumanModel:
    """The human model `scenario.humans.model` names (`scenario` resolved), at step 0."""
    h = scenario.humans
    if h.model == "replay":
        return ReplayCrowd(h, env)
    if h.model == "social_force":
        return SocialForceCrowd(h, env, rng_for(scenario.seed, STREAM_SOCIAL_FORCE))
    return HumanCrowd(h, env, rng_for(scenario.seed, STREAM_HUMANS))
