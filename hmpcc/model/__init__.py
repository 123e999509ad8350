"""The shared model: pure mathematics on plain values (arrays, numbers), no I/O, no scenario.

- `density`: the density of interest φ, a Gaussian mixture;
- `geometry`: the planar geometry gathered in one namespace, from `polygons` (validity,
  convexity, half-planes, convex decomposition), `convex_set` (distances to convex pieces),
  `regions` (equal-area disks, the free space a robot knows), `environment` (the world's
  ground-truth `Environment`) and `voronoi` (limited-range cells, the Voronoi partition);
- `quadrature`: integrals of φ over polygons (mass, first and second moments);
- `dynamics`: the robots' motion models;
- `tolerances`: the numeric tolerances, each named once with the reason for its size.

The model imports nothing of `hmpcc.contract` (an import-linter contract): the contract builds
model objects from the scenario's config (`hmpcc.contract.scenario.model`).
"""
