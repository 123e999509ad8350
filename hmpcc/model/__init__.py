"""The shared model: density, geometry, quadrature and dynamics (pure, no I/O)."""
