"""The shared core of HMPCC: what the world, every robot and the launcher all know.

- `hmpcc.model`: the mathematics both sides share, on plain values (the density, planar
  geometry, quadrature, dynamics, numeric tolerances); it imports nothing else of the core;
- `hmpcc.contract`: the typed scenario (with the model objects it describes,
  `hmpcc.contract.scenario.model`), the messages, their key space and wire format;
- `hmpcc.transport`: the Zenoh sessions and the secure fleet mode's settings;
- `hmpcc.progress`: the progress display of ``run``, ``experiment`` and ``sweep``;
- `hmpcc.profiling`: opt-in cProfile of a process (``HMPCC_PROFILE=DIR``);
- `hmpcc.startup`: the environment every process starts with (imported first).

The core imports neither `world` nor `agents` nor `hmpcc_launch`; the layers are import-linter
contracts in pyproject.toml.  This package's ``__init__`` imports nothing, so that
`hmpcc.startup` runs before numpy loads.
"""
