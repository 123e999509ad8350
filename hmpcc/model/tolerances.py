"""Numeric tolerances of the shared model, each named once with the reason for its size.

Coordinates are metres in a field of ~10-100 m, so float64 rounding of one coordinate is
~1e-14 m; the tolerances sit a few orders of magnitude above the rounding they absorb and far
below any length that matters (the solver works to 1e-3 m).
"""

# Guards a division against an exact zero (a zero-length edge, an empty region's area or mass):
# far below any meaningful value, still a normal float (the smallest is ~2.2e-308).
TINY = 1e-300

# [m] a length (an edge, a point's offset) below this is degenerate: zero up to rounding.
LENGTH_EPS = 1e-12

# [m] a length below this is too short to divide by: a direction (a unit vector from a
# difference of points) is undefined.
DIRECTION_EPS = 1e-9

# Relative tolerance of the geometric predicates (collinear, convex, on a line, symmetric):
# ~5000 ulps, so that rounding never flips them, while no real turn or offset is that small.
RELATIVE_EPS = 1e-12

# Relative area (of the whole polygon) below which a triangle of a decomposition is degenerate.
DEGENERATE_AREA_RTOL = 1e-15

# [m^2] default slack of `is_convex` on a turn (a cross product of two edges).
CONVEX_TOL = 1e-9

# [m] a D_s intrusion is judged with the solver's tolerance (docs/design.md §7, §9): the world's
# safety monitor and the view both count a robot inside D_s only beyond this depth.
SAFETY_TOLERANCE = 1e-3
