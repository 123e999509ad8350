"""The model objects a scenario's sections describe: the contract reads its config types, the
model (`hmpcc.model`) takes plain values and knows nothing of the scenario.

>>> from hmpcc.contract.scenario import EnvironmentConfig
>>> round(environment_from(EnvironmentConfig()).free.area, 9)  # the default 10 m square
100.0
"""

from __future__ import annotations

from hmpcc.contract.scenario.config import DensityConfig, EnvironmentConfig
from hmpcc.model.density import Density
from hmpcc.model.environment import Environment
from hmpcc.model.regions import QUAD_SEGS


def environment_from(cfg: EnvironmentConfig, quad_segs: int = QUAD_SEGS) -> Environment:
    """The `Environment` of a scenario's ``[environment]``, validated and decomposed once."""
    circles = [(c.center[0], c.center[1], c.radius) for c in cfg.circles]
    return Environment.from_shapes(cfg.boundary, cfg.obstacles, circles, quad_segs)


def density_from(cfg: DensityConfig) -> Density:
    """The mixture of a resolved ``[density]`` (its explicit `components`).

    Random components are drawn when the scenario is resolved, not here: an empty
    `components` raises ValueError.
    """
    if not cfg.components:
        raise ValueError(
            "density.components is empty: resolve the random components of the scenario first"
        )
    return Density.from_arrays(
        [c.weight for c in cfg.components],
        [c.mean for c in cfg.components],
        [c.cov for c in cfg.components],
    )
