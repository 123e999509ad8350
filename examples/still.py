"""A user's human predictor: every walker held where it was last seen, its uncertainty growing.

    python launch.py run crowd --set controller.predictor=examples.still:StillPredictor

HMPCC builds one ``StillPredictor(controller, dt)`` per robot (controller: the scenario's
resolved `[controller]` settings, dt [s]), tells it what the robot senses every step
(``observe``) and asks for the predictions of the humans it plans around (``predict``), as
docs/api.md describes.
"""

import numpy as np


class StillPredictor:
    def __init__(self, controller, dt):
        self.horizon = controller.horizon  # T
        self.cov0, self.growth = controller.human_cov0, controller.human_cov_growth  # [m^2]
        self.last = {}  # human id -> (2,) [m], where it was seen at the last step

    def observe(self, step, ids, positions):
        self.last = {int(i): np.asarray(p, float) for i, p in zip(ids, positions, strict=True)}

    def predict(self, ids):
        """Means (H, T, 2) [m] and covariances (H, T, 2, 2) [m^2] for steps j = 1..T."""
        last = np.array([self.last[int(i)] for i in ids]).reshape(-1, 1, 2)
        means = np.repeat(last, self.horizon, axis=1)
        var = self.cov0 + self.growth * np.arange(1, self.horizon + 1)  # [m^2]
        covs = var[None, :, None, None] * np.eye(2) * np.ones((len(means), 1, 1, 1))
        return means, covs
