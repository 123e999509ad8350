"""The shared core of HMPCC: what the world, every robot and the launcher all know.

- `hmpcc.model`: the mathematics both sides share (density, geometry, quadrature, dynamics);
- `hmpcc.contract`: the typed scenario and the messages with their wire format;
- `hmpcc.transport`: the Zenoh session helpers.

The core imports neither `world` nor `agents`.
"""
