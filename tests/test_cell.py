"""The robot's limited cell from what it senses (agents/cell.py, docs/design.md §4 "Cell")."""

from __future__ import annotations

import numpy as np
import pytest
import shapely
from scipy import integrate
from scipy.special import roots_legendre

from agents.cell import Cell, CellModel
from hmpcc.contract.messages import RobotSpec, SensedView
from hmpcc.contract.scenario import Circle, EnvironmentConfig
from hmpcc.contract.scenario.model import environment_from
from hmpcc.model.density import Density

SQUARE = np.array([[0.0, 0.0], [10.0, 0.0], [10.0, 10.0], [0.0, 10.0]])
R = 5.0  # [m] sensing range: cells of radius 2.5 m


def spec(weights, means, covs, boundary=SQUARE) -> RobotSpec:
    return RobotSpec(
        dt=0.1,
        boundary=np.asarray(boundary, dtype=float),
        density_weights=np.asarray(weights, dtype=float),
        density_means=np.asarray(means, dtype=float),
        density_covs=np.asarray(covs, dtype=float),
        dynamics="single_integrator",
        sensing_range=R,
        radius=0.1,
        u_min=np.array([-1.5, -1.5]),
        u_max=np.array([1.5, 1.5]),
        v_max=1.5,
        controller={},
    )


def view(p, neighbors=(), obstacles=(), circles=()) -> SensedView:
    nb = np.asarray(neighbors, dtype=float).reshape(-1, 2)
    return SensedView(
        robot=0,
        step=0,
        t=0.0,
        state=np.asarray(p, dtype=float),
        neighbor_ids=np.arange(1, len(nb) + 1),
        neighbors=nb,
        human_ids=np.zeros(0, dtype=int),
        humans=np.zeros((0, 2)),
        obstacle_ids=np.arange(len(obstacles)),
        obstacles=tuple(np.asarray(o, dtype=float) for o in obstacles),
        circles=np.asarray(circles, dtype=float).reshape(-1, 3),
    )


def reference(geom, density: Density, n: int = 16):
    """Independent reference: collapsed Gauss–Legendre n × n on 16 sub-triangles of every
    constrained Delaunay triangle.  Returns (mass, first (2,), second)."""
    tri = shapely.get_coordinates(shapely.constrained_delaunay_triangles(geom))
    tri = tri.reshape(-1, 4, 2)[:, :3]
    for _ in range(2):
        a, b, c = tri[:, 0], tri[:, 1], tri[:, 2]
        ab, bc, ca = (a + b) / 2, (b + c) / 2, (c + a) / 2
        tri = np.concatenate(
            [np.stack(t, 1) for t in ((a, ab, ca), (ab, b, bc), (ca, bc, c), (ab, bc, ca))]
        )
    x, w = roots_legendre(n)
    x, w = 0.5 * (x + 1.0), 0.5 * w
    s, t = np.meshgrid(x, x, indexing="ij")
    ws = np.outer(w, w) * s
    a, b, c = tri[:, None, None, 0], tri[:, None, None, 1], tri[:, None, None, 2]
    pts = a + s[..., None] * (b - a) + (s * t)[..., None] * (c - b)
    u, v = tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0]
    area2 = np.abs(u[:, 0] * v[:, 1] - u[:, 1] * v[:, 0])
    f = density(pts.reshape(-1, 2)).reshape(pts.shape[:-1]) * ws * area2[:, None, None]
    return f.sum(), np.einsum("tij,tijd->d", f, pts), np.einsum("tij,tij->", f, (pts**2).sum(-1))


def test_open_space_cell_of_a_centred_gaussian_is_analytic():
    sigma2 = 1.5
    p = np.array([5.0, 5.0])
    model = CellModel(spec([1.0], [p], [sigma2 * np.eye(2)]))
    cell = model.compute(view(p))
    r = R / 2
    assert isinstance(cell, Cell)
    assert cell.area == pytest.approx(np.pi * r**2, rel=1e-12)  # equal-area disk polygon
    assert abs(cell.mass - (1.0 - np.exp(-(r**2) / (2 * sigma2)))) <= 1e-3 * cell.mass
    np.testing.assert_allclose(cell.centroid, p, rtol=0, atol=1e-6)
    assert set(cell.timings) == {"cell_geometry", "cell_integrals"}
    assert cell.cell_ms >= 0.0 and cell.integrals_ms >= 0.0


def test_a_neighbour_halves_the_cell_and_moves_the_centroid():
    sigma2 = 1.2
    p = np.array([5.0, 5.0])
    model = CellModel(spec([1.0], [p], [sigma2 * np.eye(2)]))
    cell = model.compute(view(p, neighbors=[[7.0, 5.0]]))  # bisector x = 6
    d = model.density
    r = R / 2

    # exact: disk ∩ {x <= 6}, integrated over x then y
    def exact(k):
        def f(y, x):
            return d(np.array([[x, y]]))[0] * (1.0, x, y)[k]

        half = lambda x: np.sqrt(max(r**2 - (x - p[0]) ** 2, 0.0))  # noqa: E731
        return integrate.dblquad(
            f, p[0] - r, 6.0, lambda x: p[1] - half(x), lambda x: p[1] + half(x), epsrel=1e-10
        )[0]

    mass = exact(0)
    centroid = np.array([exact(1), exact(2)]) / mass
    assert abs(cell.mass - mass) <= 1e-3 * mass
    assert np.linalg.norm(cell.centroid - centroid) <= 1e-3 * r
    assert cell.centroid[0] < p[0]  # the cut-off side pulls the centroid back
    assert cell.polygon.bounds[2] == pytest.approx(6.0, abs=1e-12)


def test_sensed_obstacles_and_circles_are_cut_out():
    env = environment_from(
        EnvironmentConfig(
            obstacles=(((4.0, 0.0), (4.3, 0.0), (4.3, 6.0), (4.0, 6.0)),),
            circles=(Circle((3.0, 6.5), 0.4),),
        )
    )
    model = CellModel(spec([0.5, 0.5], [[3.5, 4.0], [6.0, 6.0]], [1.75 * np.eye(2)] * 2))
    p = np.array([3.2, 4.5])
    ids = env.pieces_within(p, R)
    cid = env.circles_within(p, R)
    v = view(p, [[1.0, 3.0]], [env.all_pieces[i] for i in ids], env.circles[cid])
    cell = model.compute(v)
    assert len(ids) == 1 and len(cid) == 1
    assert cell.polygon.intersection(shapely.box(4.0, 0.0, 4.3, 6.0)).area <= 1e-12
    assert cell.polygon.intersection(shapely.Point(3.0, 6.5).buffer(0.39)).area <= 1e-12
    ref_mass, ref_first, _ = reference(cell.polygon, model.density)
    assert abs(cell.mass - ref_mass) <= 1e-3 * ref_mass
    assert np.linalg.norm(cell.centroid - ref_first / ref_mass) <= 1e-3 * 2.5
    # without sensing the wall the cell would cross it
    blind = model.compute(view(p, [[1.0, 3.0]]))
    assert blind.polygon.intersection(shapely.box(4.0, 0.0, 4.3, 6.0)).area > 0.1


def test_coverage_cost_matches_direct_integral_and_is_minimal_at_centroid():
    model = CellModel(spec([0.7, 0.3], [[4.0, 6.0], [7.0, 3.0]], [np.eye(2), 2.0 * np.eye(2)]))
    cell = model.compute(view([5.0, 5.0], [[6.0, 7.5], [3.0, 3.5]]))
    x = np.array([4.2, 5.9])
    d = model.density

    class Shifted:  # ‖q − x‖² φ(q) as a density-like callable for the reference rule
        def __call__(self, q):
            return d(q) * np.sum((q - x) ** 2, axis=1)

    ref = reference(cell.polygon, Shifted())[0]
    assert abs(cell.coverage_cost(x) - ref) <= 1e-3 * ref
    # cost(x) − cost(C) = M ‖x − C‖² (parallel axis), so C minimises it
    for dx in ([0.1, 0.0], [0.0, -0.2], [0.3, 0.3]):
        y = cell.centroid + np.array(dx)
        gap = cell.coverage_cost(y) - cell.coverage_cost(cell.centroid)
        assert gap == pytest.approx(cell.mass * np.sum(np.square(dx)), rel=1e-9)


def test_zero_mass_and_empty_cells_never_give_nan():
    far = CellModel(spec([1.0], [[1e4, 1e4]], [0.01 * np.eye(2)]))
    cell = far.compute(view([5.0, 5.0], [[6.0, 5.0]]))
    assert cell.mass == 0.0
    np.testing.assert_allclose(
        cell.centroid, shapely.get_coordinates(cell.polygon.centroid)[0], rtol=0, atol=1e-12
    )
    assert cell.centroid[0] < 5.5
    # a robot whose whole disk is blocked: empty cell, centroid = its position
    block = np.array([[0.0, 0.0], [10.0, 0.0], [10.0, 10.0], [0.0, 10.0]])
    model = CellModel(spec([1.0], [[5.0, 5.0]], [np.eye(2)]))
    empty = model.compute(view([5.0, 5.0], obstacles=[block]))
    assert empty.area == 0.0 and empty.mass == 0.0
    np.testing.assert_array_equal(empty.centroid, [5.0, 5.0])
    with pytest.raises(ValueError, match="state"):
        model.compute(view([np.nan, 5.0]))


def test_nonconvex_boundary_keeps_the_cell_inside():
    u_shape = np.array(
        [[0, 0], [10, 0], [10, 10], [7, 10], [7, 3], [3, 3], [3, 10], [0, 10]], dtype=float
    )
    env = environment_from(EnvironmentConfig(boundary=tuple(map(tuple, u_shape))))
    model = CellModel(spec([1.0], [[5.0, 8.0]], [2.0 * np.eye(2)], boundary=u_shape))
    p = np.array([2.0, 6.0])
    ids = env.pieces_within(p, R)
    cell = model.compute(view(p, obstacles=[env.all_pieces[i] for i in ids]))
    assert shapely.difference(cell.polygon, shapely.Polygon(u_shape)).area <= 1e-12
    assert cell.area < np.pi * 2.5**2 - 1.0  # the pocket (x in 3..7, y > 3) is cut away
    assert shapely.contains_xy(cell.polygon, *cell.centroid)


def test_free_space_is_rebuilt_only_when_the_sensed_obstacles_change():
    model = CellModel(spec([1.0], [[5.0, 5.0]], [np.eye(2)]))
    wall = np.array([[4.0, 0.0], [4.3, 0.0], [4.3, 6.0], [4.0, 6.0]])
    a = model.region((wall,), np.zeros((0, 3)))
    b = model.region((wall.copy(),), np.zeros((0, 3)))
    c = model.region((wall + 0.1,), np.zeros((0, 3)))
    assert a is b and c is not a
    assert a.area == pytest.approx(100.0 - 1.8, rel=1e-12)
