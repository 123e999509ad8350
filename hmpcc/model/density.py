"""The density of interest φ: a Gaussian mixture over the plane (docs/design.md §7).

φ(q) = Σ_c w_c N(q; m_c, S_c) with the weights normalised to sum 1 and *no* renormalisation over
the environment: mass that falls outside the free space is simply lost.  The robots and the world
evaluate the same object (built from the scenario, or from the map a robot receives).

>>> import numpy as np
>>> d = Density.from_arrays([2.0], [[0.0, 0.0]], [np.eye(2)])
>>> float(d.weights[0])
1.0
>>> round(float(d(np.zeros((1, 2)))[0]), 6)  # 1 / (2 π)
0.159155
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

# Covariances built by arithmetic (rotations, sums) are symmetric only up to rounding.
_SYMMETRY_RTOL = 1e-9
_SYMMETRY_ATOL = 1e-12  # [m^2]


@dataclass(frozen=True, slots=True, eq=False)
class Density:
    """A normalised Gaussian mixture.

    weights: (K,) non-negative, summing to 1
    means:   (K, 2) [m]
    covs:    (K, 2, 2) [m^2], symmetric positive definite

    Use `Density.from_arrays` (or `hmpcc.contract.scenario.model.density_from` for a scenario's
    density); the constructor validates and normalises.
    """

    weights: np.ndarray
    means: np.ndarray
    covs: np.ndarray
    precisions: np.ndarray = field(init=False, repr=False)  # (K, 2, 2) [1/m^2] S_c^-1
    norms: np.ndarray = field(init=False, repr=False)  # (K,) [1/m^2] w_c / (2π √det S_c)
    sigma_min: np.ndarray = field(init=False, repr=False)  # (K,) [m] √(smallest eigenvalue)

    def __post_init__(self):
        """Validate, symmetrise and normalise; precompute the precisions and norms."""
        w = np.array(self.weights, dtype=float).reshape(-1)
        m = np.array(self.means, dtype=float)
        c = np.array(self.covs, dtype=float)
        k = len(w)
        if k == 0:
            raise ValueError("density: at least one component is needed")
        if m.shape != (k, 2):
            raise ValueError(f"density: means must have shape ({k}, 2), got {m.shape}")
        if c.shape != (k, 2, 2):
            raise ValueError(f"density: covs must have shape ({k}, 2, 2), got {c.shape}")
        if not (np.all(np.isfinite(w)) and np.all(np.isfinite(m)) and np.all(np.isfinite(c))):
            raise ValueError("density: weights, means and covs must be finite")
        if np.any(w < 0.0) or w.sum() <= 0.0:
            raise ValueError("density: weights must be non-negative with a positive sum")
        if not np.allclose(c, np.swapaxes(c, 1, 2), rtol=_SYMMETRY_RTOL, atol=_SYMMETRY_ATOL):
            raise ValueError("density: covariances must be symmetric")
        c = 0.5 * (c + np.swapaxes(c, 1, 2))
        eig = np.linalg.eigvalsh(c)  # (K, 2) ascending
        if np.any(eig[:, 0] <= 0.0):
            raise ValueError("density: covariances must be positive definite")
        w = w / w.sum()
        det = c[:, 0, 0] * c[:, 1, 1] - c[:, 0, 1] * c[:, 1, 0]
        for name, value in (
            ("weights", w),
            ("means", m),
            ("covs", c),
            ("precisions", np.linalg.inv(c)),
            ("norms", w / (2.0 * np.pi * np.sqrt(det))),
            ("sigma_min", np.sqrt(eig[:, 0])),
        ):
            value.setflags(write=False)
            object.__setattr__(self, name, value)

    @classmethod
    def from_arrays(cls, weights, means, covs) -> Density:
        """weights (K,), means (K, 2) [m], covs (K, 2, 2) [m^2]; the weights are normalised."""
        return cls(weights, means, covs)

    def __len__(self) -> int:
        """The number of components K."""
        return len(self.weights)

    def components(self, xy: np.ndarray) -> np.ndarray:
        """Weighted component densities w_c N(q; m_c, S_c): xy (N, 2) [m] -> (N, K) [1/m^2]."""
        xy = np.asarray(xy, dtype=float).reshape(-1, 2)
        d = xy[:, None, :] - self.means[None]  # (N, K, 2)
        e = np.einsum("nki,kij->nkj", d, self.precisions)
        q = np.einsum("nkj,nkj->nk", e, d)  # squared Mahalanobis distances
        return self.norms * np.exp(-0.5 * q)

    def __call__(self, xy: np.ndarray) -> np.ndarray:
        """φ at points: xy (N, 2) [m] -> (N,) [1/m^2]."""
        xy = np.asarray(xy, dtype=float).reshape(-1, 2)
        out = np.zeros(len(xy))
        for k in range(len(self.weights)):  # loop over components (few), never over points
            d = xy - self.means[k]
            p = self.precisions[k]
            q = p[0, 0] * d[:, 0] ** 2 + 2.0 * p[0, 1] * d[:, 0] * d[:, 1] + p[1, 1] * d[:, 1] ** 2
            out += self.norms[k] * np.exp(-0.5 * q)
        return out
