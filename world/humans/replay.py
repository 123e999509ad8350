"""Recorded pedestrians (`humans.model = "replay"`): ETH/UCY tracks replayed on the run's clock.

Step k shows who the recording has at time ``start + k·dt·time_scale``, linearly interpolated
between its samples, mapped into the scenario by ``mirror``, ``rotate``, ``offset``, and only
those inside the boundary (docs/design.md §5).  Replayed people do not react to robots.  A
person's id is its track's id in the file (`hmpcc.model.tracks.read_tracks`), so a person who
walks out of the boundary and back keeps one id, and a track split by a gap gets a new one.
"""

from __future__ import annotations

import numpy as np

from hmpcc.contract.scenario import HumansConfig
from hmpcc.contract.scenario.replay import replay_at, replay_tracks
from hmpcc.model.geometry import Environment


class ReplayCrowd:
    """ids: (H,) int; xy: (H, 2) [m]; heading: (H,) [rad] (the recorded direction of motion)."""

    def __init__(self, cfg: HumansConfig, env: Environment):
        self.cfg = cfg
        self.radius = float(cfg.radius)
        self._boundary = env.boundary
        self._tracks = replay_tracks(cfg)
        # [s] recording times of each track's first and last sample, to skip the absent quickly
        self._starts = np.array([tr.start for tr in self._tracks])
        self._ends = np.array([tr.end for tr in self._tracks])
        self._step = 0
        self._show(0.0)

    def _show(self, run_time: float) -> None:
        tau = self.cfg.start + run_time * self.cfg.time_scale
        near = np.flatnonzero((self._starts <= tau + 1.0) & (self._ends >= tau - 1.0))
        self.ids, self.xy, self.heading = replay_at(
            self.cfg, [self._tracks[i] for i in near], self._boundary, run_time)

    def step(self, dt: float, robot_xy: np.ndarray | None = None) -> None:
        """Show the recording one step of dt [s] later (the run's clock: step count × dt, so
        no rounding accumulates)."""
        self._step += 1
        self._show(round(self._step * dt, 9))
