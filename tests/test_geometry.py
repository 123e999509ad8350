"""Density, geometry, integrals and Voronoi cells (docs/design.md §4 "Cell", §7)."""

from __future__ import annotations

import numpy as np
import pytest
import shapely
from scipy import integrate
from scipy.special import roots_legendre
from scipy.stats import multivariate_normal

from hmpcc.contract.scenario import Circle, Component, DensityConfig, EnvironmentConfig
from hmpcc.contract.scenario.model import density_from, environment_from
from hmpcc.model.density import Density
from hmpcc.model.environment import Environment
from hmpcc.model.geometry import (
    convex_halfplanes,
    convex_pieces,
    disk_xy,
    free_space,
    halfplanes,
    is_convex,
    limited_voronoi_cell,
    limited_voronoi_cells,
    nearest_on_convex,
    voronoi_partition,
)
from hmpcc.model.quadrature import batch_moments, centroid_and_mass, moments, triangulate

WALL = ((4.0, 0.0), (4.3, 0.0), (4.3, 6.0), (4.0, 6.0))
L_SHAPE = ((6.0, 6.0), (9.0, 6.0), (9.0, 7.0), (7.0, 7.0), (7.0, 9.0), (6.0, 9.0))


def reference_moments(geom, density: Density, n: int = 16, splits: int = 2):
    """An independent reference: collapsed (Duffy) Gauss–Legendre n × n on every triangle of a
    constrained Delaunay triangulation, each triangle first cut 4^splits ways."""
    tri = shapely.get_coordinates(shapely.constrained_delaunay_triangles(geom))
    tri = tri.reshape(-1, 4, 2)[:, :3]
    for _ in range(splits):
        a, b, c = tri[:, 0], tri[:, 1], tri[:, 2]
        ab, bc, ca = (a + b) / 2, (b + c) / 2, (c + a) / 2
        tri = np.concatenate(
            [np.stack(t, 1) for t in ((a, ab, ca), (ab, b, bc), (ca, bc, c), (ab, bc, ca))]
        )
    x, w = roots_legendre(n)
    x, w = 0.5 * (x + 1.0), 0.5 * w
    s, t = np.meshgrid(x, x, indexing="ij")
    ws = np.outer(w, w) * s  # Jacobian factor s of the collapsed map
    a, b, c = tri[:, None, None, 0], tri[:, None, None, 1], tri[:, None, None, 2]
    pts = a + s[..., None] * (b - a) + (s * t)[..., None] * (c - b)  # (T, n, n, 2)
    u, v = tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0]
    area2 = np.abs(u[:, 0] * v[:, 1] - u[:, 1] * v[:, 0])  # 2 × area
    f = density(pts.reshape(-1, 2)).reshape(pts.shape[:-1]) * ws * area2[:, None, None]
    return f.sum(), np.einsum("tij,tijd->d", f, pts), np.einsum("tij,tij->", f, (pts**2).sum(-1))


def gmm(weights, means, covs) -> Density:
    return Density.from_arrays(weights, means, covs)


# ----------------------------------------------------------------------------- density


def test_density_matches_scipy_and_normalises_weights():
    w, m = [2.0, 6.0], [[1.0, 2.0], [4.0, -1.0]]
    c = [[[1.0, 0.3], [0.3, 2.0]], [[0.5, -0.1], [-0.1, 0.2]]]
    d = gmm(w, m, c)
    np.testing.assert_allclose(d.weights, [0.25, 0.75], rtol=0, atol=1e-15)
    xy = np.random.default_rng(0).normal(size=(50, 2)) * 2.0
    ref = 0.25 * multivariate_normal(m[0], c[0]).pdf(xy) + 0.75 * multivariate_normal(
        m[1], c[1]
    ).pdf(xy)
    np.testing.assert_allclose(d(xy), ref, rtol=1e-12, atol=1e-300)
    np.testing.assert_allclose(d.components(xy).sum(axis=1), ref, rtol=1e-12)


def test_density_from_config_and_validation():
    cfg = DensityConfig(
        components=(
            Component(weight=0.6, mean=(2.0, 8.0), cov=((1.0, 0.0), (0.0, 1.0))),
            Component(weight=0.4, mean=(8.0, 2.0), cov=((1.5, 0.2), (0.2, 0.8))),
        )
    )
    d = density_from(cfg)
    np.testing.assert_allclose(d.means, [[2.0, 8.0], [8.0, 2.0]], rtol=0, atol=0)
    np.testing.assert_allclose(d.weights.sum(), 1.0, rtol=0, atol=1e-15)
    with pytest.raises(ValueError, match="components"):
        density_from(DensityConfig())
    with pytest.raises(ValueError, match="positive definite"):
        gmm([1.0], [[0.0, 0.0]], [[[1.0, 2.0], [2.0, 1.0]]])
    with pytest.raises(ValueError, match="non-negative"):
        gmm([-1.0, 2.0], [[0.0, 0.0]] * 2, [np.eye(2)] * 2)
    with pytest.raises(ValueError, match="shape"):
        gmm([1.0], [[0.0, 0.0, 0.0]], [np.eye(2)])


# ----------------------------------------------------------------------------- integrals


def test_single_gaussian_over_a_huge_box_integrates_to_its_weight():
    # the second component sits 200 σ away: the box holds the first one only
    d = gmm([0.3, 0.7], [[1.0, -2.0], [300.0, 0.0]], [[[2.0, 0.5], [0.5, 1.0]], np.eye(2)])
    mass, first, second = moments(shapely.box(-20.0, -20.0, 20.0, 20.0), d)
    assert abs(mass - 0.3) <= 1e-6 * 0.3
    np.testing.assert_allclose(first, 0.3 * np.array([1.0, -2.0]), rtol=0, atol=1e-6)
    # ∫ ‖q‖² N = trace(S) + ‖m‖²
    assert abs(second - 0.3 * (3.0 + 5.0)) <= 1e-6 * 0.3 * 8.0


def test_disk_mass_and_centroid_against_polar_dblquad():
    """Limited cells near a Gaussian peak: the polygonal disk plus the rule vs the exact disk."""
    d = gmm([0.6, 0.4], [[5.3, 4.6], [7.0, 7.5]], [[[1.75, 0.3], [0.3, 1.2]], 0.5 * np.eye(2)])
    for p in ([5.0, 5.0], [6.5, 6.0], [2.0, 3.0]):
        p = np.array(p)
        r = 2.5

        def polar(k):
            def f(rho, th):
                q = p + rho * np.array([np.cos(th), np.sin(th)])
                return rho * d(q[None])[0] * (1.0, q[0], q[1])[k]

            return integrate.dblquad(f, 0.0, 2 * np.pi, 0.0, r, epsabs=0, epsrel=1e-10)[0]

        ref_mass = polar(0)
        ref_c = np.array([polar(1), polar(2)]) / ref_mass
        cell = limited_voronoi_cell(p, np.zeros((0, 2)), r)
        c, mass = centroid_and_mass(cell, d)
        assert abs(mass - ref_mass) <= 1e-3 * ref_mass
        assert np.linalg.norm(c - ref_c) <= 1e-3 * r


def test_cells_cut_by_obstacles_against_reference():
    env = environment_from(
        EnvironmentConfig(obstacles=(WALL, L_SHAPE), circles=(Circle((2.0, 7.0), 0.6),))
    )
    d = gmm([0.5, 0.5], [[3.5, 3.0], [7.0, 7.5]], [1.75 * np.eye(2), [[0.8, 0.2], [0.2, 0.6]]])
    cases = [([3.5, 3.0], [[5.0, 5.5]]), ([7.5, 6.5], []), ([2.5, 6.0], [[0.5, 7.0], [3.0, 8.5]])]
    for p, nb in cases:
        cell = limited_voronoi_cell(np.array(p), np.array(nb).reshape(-1, 2), 2.5, env.free)
        assert cell.area < np.pi * 2.5**2 - 0.1  # the obstacles really cut it
        mass, first, second = moments(cell, d)
        ref_mass, ref_first, ref_second = reference_moments(cell, d)
        assert abs(mass - ref_mass) <= 1e-3 * ref_mass
        assert np.linalg.norm(first / mass - ref_first / ref_mass) <= 1e-3 * 2.5
        assert abs(second - ref_second) <= 1e-3 * ref_second


def test_random_cells_and_mixtures_hold_1e3_relative():
    rng = np.random.default_rng(7)
    worst = 0.0
    for _ in range(12):
        k = int(rng.integers(1, 4))
        covs = []
        for _ in range(k):
            a = rng.normal(size=(2, 2)) * 0.4
            covs.append(10 ** rng.uniform(-0.5, 0.4) * (np.eye(2) + a @ a.T))
        d = gmm(rng.uniform(0.2, 1.0, k), rng.uniform(0.0, 10.0, (k, 2)), covs)
        p = rng.uniform(1.0, 9.0, 2)
        region = shapely.box(0, 0, 10, 10).difference(shapely.box(*(p + 0.4), *(p + 1.8)))
        nb = p + rng.normal(size=(int(rng.integers(0, 4)), 2)) * 2.0
        cell = limited_voronoi_cell(p, nb, 2.5, region)
        mass, first, second = moments(cell, d)
        ref = reference_moments(cell, d)
        err = max(
            abs(mass - ref[0]) / ref[0],
            np.linalg.norm(first / mass - ref[1] / ref[0]) / 2.5,
            abs(second - ref[2]) / ref[2],
        )
        worst = max(worst, err)
    print(f"worst relative error over random cells: {worst:.1e}")
    assert worst <= 1e-3


def test_batch_moments_equal_single_calls_and_handle_empty():
    d = gmm([1.0], [[1.0, 1.0]], [np.eye(2)])
    geoms = [shapely.box(0, 0, 2, 2), shapely.Polygon(), shapely.box(-1, -1, 0.5, 3)]
    mass, first, second = batch_moments(geoms, d)
    for i, g in enumerate(geoms):
        m1, f1, s1 = moments(g, d)
        assert abs(mass[i] - m1) <= 1e-3 * max(m1, 1e-300)
        np.testing.assert_allclose(first[i], f1, rtol=1e-3, atol=1e-12)
        assert abs(second[i] - s1) <= 1e-3 * max(s1, 1e-300)
    assert mass[1] == 0.0 and second[1] == 0.0
    with pytest.raises(ValueError, match="tol"):
        moments(geoms[0], d, tol=0.0)


def test_triangulation_covers_holed_and_multipart_regions():
    holed = shapely.box(0, 0, 4, 4).difference(shapely.Point(2, 2).buffer(1.0))
    multi = shapely.MultiPolygon([shapely.box(0, 0, 1, 1), shapely.box(3, 0, 4, 2)])
    tris, owner = triangulate([holed, multi, shapely.Polygon()])
    u, v = tris[:, 1] - tris[:, 0], tris[:, 2] - tris[:, 0]
    area = 0.5 * np.abs(u[:, 0] * v[:, 1] - u[:, 1] * v[:, 0])
    np.testing.assert_allclose(
        np.bincount(owner, area, minlength=3), [holed.area, 3.0, 0.0], rtol=1e-12, atol=1e-12
    )


# ----------------------------------------------------------------------------- cells


def test_symmetric_square_gives_congruent_cells():
    c = np.array([5.0, 5.0])
    pts = c + 1.5 * np.array([[1, 1], [-1, 1], [-1, -1], [1, -1]], dtype=float)
    d = gmm([1.0], [c], [1.3 * np.eye(2)])
    cells = limited_voronoi_cells(pts, 2.5, shapely.box(0, 0, 10, 10))
    areas = np.array([cell.area for cell in cells])
    np.testing.assert_allclose(areas, areas[0], rtol=1e-9, atol=0)
    masses = batch_moments(cells, d)[0]
    np.testing.assert_allclose(masses, masses[0], rtol=1e-6, atol=0)
    assert 0.5 < masses.sum() < 1.0  # the cells hold most of the mass, not all
    # each centroid is the rotation of the first about c
    rot = np.array([[0.0, -1.0], [1.0, 0.0]])
    cents = [centroid_and_mass(cell, d)[0] for cell in cells]
    for k in range(1, 4):
        expected = c + np.linalg.matrix_power(rot, k) @ (cents[0] - c)
        np.testing.assert_allclose(cents[k], expected, rtol=0, atol=1e-6)


def test_limited_cells_partition_the_union_of_disks():
    env = environment_from(
        EnvironmentConfig(obstacles=(WALL, L_SHAPE), circles=(Circle((2.0, 7.0), 0.6),))
    )
    rng = np.random.default_rng(3)
    pts = rng.uniform(0.0, 10.0, (9, 2))
    r = 2.5
    cells = limited_voronoi_cells(pts, r, env.free)
    disks = shapely.union_all([shapely.Polygon(disk_xy(p, r)) for p in pts])
    union = shapely.intersection(disks, env.free)
    total = sum(cell.area for cell in cells)
    # the disk polygons are not round, so the bisectors split them up to ~1e-7 of the area
    assert abs(total - union.area) <= 1e-6 * union.area
    overlap = max(
        cells[i].intersection(cells[j]).area
        for i in range(len(pts))
        for j in range(i + 1, len(pts))
    )
    assert overlap <= 1e-9
    # a fine disk polygon shrinks the mismatch: the partition is exact in the limit
    fine = limited_voronoi_cells(pts, r, env.free, quad_segs=256)
    fine_union = shapely.intersection(
        shapely.union_all([shapely.Polygon(disk_xy(p, r, 256)) for p in pts]), env.free
    )
    assert abs(sum(c.area for c in fine) - fine_union.area) <= 1e-9 * fine_union.area


def test_limited_cell_keeps_points_nearer_to_p_within_r():
    rng = np.random.default_rng(11)
    p = np.array([5.0, 5.0])
    nb = p + rng.normal(size=(5, 2)) * 2.0
    region = free_space(np.array([[0, 0], [10, 0], [10, 10], [0, 10.0]]), (np.array(WALL),))
    cell = limited_voronoi_cell(p, nb, 2.5, region)
    q = rng.uniform(2.0, 8.0, (4000, 2))
    inside = shapely.contains_xy(cell, q[:, 0], q[:, 1])
    d_own = np.linalg.norm(q - p, axis=1)
    d_nb = np.min(np.linalg.norm(q[:, None] - nb[None], axis=2), axis=1)
    in_region = shapely.contains_xy(region, q[:, 0], q[:, 1])
    expected = (d_own < d_nb) & (d_own < 2.5) & in_region
    # away from the cell's edges (1 cm) the two agree exactly
    margin = (
        (np.abs(d_own - d_nb) > 0.01)
        & (np.abs(d_own - 2.5) > 0.01)
        & (shapely.distance(region.boundary, shapely.points(q)) > 0.01)
    )
    assert np.array_equal(inside[margin], expected[margin])
    assert expected.sum() > 100


def test_unlimited_partition_covers_the_region_exactly():
    env = environment_from(
        EnvironmentConfig(obstacles=(WALL, L_SHAPE), circles=(Circle((2.0, 7.0), 0.6),))
    )
    rng = np.random.default_rng(5)
    pts = rng.uniform(0.0, 10.0, (12, 2))
    pts = np.vstack([pts, pts[3]])  # a duplicate: the later one gets an empty cell
    cells = voronoi_partition(pts, env.free)
    assert len(cells) == len(pts) and cells[-1].is_empty
    assert abs(sum(c.area for c in cells) - env.free.area) <= 1e-9 * env.free.area
    overlap = max(
        cells[i].intersection(cells[j]).area
        for i in range(len(pts))
        for j in range(i + 1, len(pts))
    )
    assert overlap <= 1e-9
    q = rng.uniform(0.0, 10.0, (3000, 2))
    owner = np.argmin(np.linalg.norm(q[:, None] - pts[None, :12], axis=2), axis=1)
    for i in range(12):
        hit = shapely.contains_xy(cells[i], q[:, 0], q[:, 1])
        assert np.all(owner[hit] == i)
    assert voronoi_partition(pts[:1], env.free)[0].area == pytest.approx(env.free.area, rel=1e-12)


# ----------------------------------------------------------------------------- environment


def test_convex_decomposition_tiles_the_obstacle():
    rng = np.random.default_rng(2)
    angles = np.sort(rng.uniform(0, 2 * np.pi, 14))
    star = np.stack([np.cos(angles), np.sin(angles)], 1) * rng.uniform(0.5, 2.0, (14, 1))
    for shape, min_pieces in ((L_SHAPE, 2), (star, 2), (WALL, 1)):
        poly = shapely.Polygon(shape)
        pieces = convex_pieces(poly)
        assert len(pieces) >= min_pieces
        assert all(is_convex(p) for p in pieces)
        polys = [shapely.Polygon(p) for p in pieces]
        assert all(pp.exterior.is_ccw for pp in polys)
        assert abs(sum(pp.area for pp in polys) - poly.area) <= 1e-12 * poly.area
        assert shapely.symmetric_difference(shapely.union_all(polys), poly).area <= 1e-9
    assert len(convex_pieces(shapely.Polygon(WALL))) == 1
    assert len(convex_pieces(shapely.Polygon(L_SHAPE))) == 2  # Hertel–Mehlhorn: the optimum here


def test_nearest_on_convex_matches_shapely():
    rng = np.random.default_rng(4)
    pieces = []
    for _ in range(5):
        hull = shapely.convex_hull(
            shapely.multipoints(rng.uniform(0, 3, (7, 2)) + rng.uniform(-8, 8, 2))
        )
        pieces.append(shapely.get_coordinates(shapely.orient_polygons(hull).exterior)[:-1])
    pts = rng.uniform(-10, 10, (300, 2))
    dist, near = nearest_on_convex(pts, tuple(pieces))
    ref = np.array([[shapely.Polygon(p).distance(shapely.Point(q)) for p in pieces] for q in pts])
    np.testing.assert_allclose(dist, ref, rtol=0, atol=1e-12)
    outside = dist > 0
    np.testing.assert_allclose(
        np.linalg.norm(pts[:, None] - near, axis=2)[outside], dist[outside], rtol=0, atol=1e-12
    )
    assert nearest_on_convex(pts, ())[0].shape == (300, 0)


def test_environment_halfplanes_distances_and_boundary():
    cfg = EnvironmentConfig(obstacles=(L_SHAPE,), circles=(Circle((2.0, 2.0), 0.5),))
    env = environment_from(cfg)
    assert env.boundary_convex and env.outside_pieces == ()
    assert len(env.obstacle_pieces) == 2 and len(env.all_pieces) == 2
    A, b = convex_halfplanes(cfg.boundary)
    np.testing.assert_allclose(np.linalg.norm(A, axis=1), 1.0, rtol=0, atol=1e-15)
    rng = np.random.default_rng(6)
    q = rng.uniform(-2, 12, (500, 2))
    inside = env.inside_boundary(q)
    assert np.array_equal(np.all(q @ A.T <= b, axis=1), inside)
    assert np.array_equal(inside, shapely.contains_xy(shapely.box(0, 0, 10, 10), q[:, 0], q[:, 1]))
    for got, want in zip(halfplanes(env.boundary_xy), (A, b), strict=True):  # convex: its own
        np.testing.assert_array_equal(got, want)
    blocked = shapely.union_all([shapely.Polygon(L_SHAPE), shapely.Point(2, 2).buffer(0.5, 256)])
    ref = shapely.distance(blocked, shapely.points(q))
    np.testing.assert_allclose(env.obstacle_distance(q), ref, rtol=0, atol=1e-4)
    assert env.free.area == pytest.approx(100 - 5.0 - np.pi * 0.25, rel=1e-12)
    with pytest.raises(ValueError, match="obstacles\\[0\\]"):
        environment_from(EnvironmentConfig(obstacles=(((0, 0), (1, 1), (1, 0), (0, 1)),)))
    with pytest.raises(ValueError, match="boundary"):
        environment_from(EnvironmentConfig(boundary=((0, 0), (1, 1))))
    with pytest.raises(ValueError, match="circles"):
        environment_from(EnvironmentConfig(circles=(Circle((1, 1), -1.0),)))


def test_the_model_takes_plain_values_as_the_scenario_gives_them():
    """`Environment.from_shapes` on plain arrays is the environment of the same config."""
    square = ((0, 0), (10, 0), (10, 10), (0, 10))
    wall = ((4, 0), (6, 0), (6, 6), (4, 6))
    plain = Environment.from_shapes(square, [wall], [[2.0, 8.0, 0.5]])
    cfg = environment_from(EnvironmentConfig(obstacles=(wall,), circles=(Circle((2, 8), 0.5),)))
    assert plain.free.equals(cfg.free)
    np.testing.assert_array_equal(plain.circles, cfg.circles)
    for a, b in zip(plain.all_pieces, cfg.all_pieces, strict=True):
        np.testing.assert_array_equal(a, b)
    with pytest.raises(ValueError, match="environment.circles: rows \\[cx, cy, r\\]"):
        Environment.from_shapes(square, circles=[[1.0, 2.0]])


def test_nonconvex_boundary_outside_pieces_cover_hull_minus_boundary():
    u_shape = ((0, 0), (10, 0), (10, 10), (7, 10), (7, 3), (3, 3), (3, 10), (0, 10))
    env = environment_from(EnvironmentConfig(boundary=u_shape))
    assert not env.boundary_convex and len(env.outside_pieces) >= 1
    assert all(is_convex(p) for p in env.outside_pieces)
    pocket = shapely.box(3, 3, 7, 10)
    union = shapely.union_all([shapely.Polygon(p) for p in env.outside_pieces])
    assert shapely.symmetric_difference(union, pocket).area <= 1e-9
    A, b = convex_halfplanes(u_shape)
    np.testing.assert_allclose(np.sort(b), [0, 0, 10, 10], atol=1e-12)
    q = np.random.default_rng(2).uniform(-2, 12, (500, 2))
    hull = shapely.convex_hull(shapely.Polygon(u_shape))
    assert np.array_equal(np.all(q @ A.T <= b, axis=1), shapely.contains_xy(hull, *q.T))
    # a point in the pocket is outside the boundary but inside the hull: an outside piece holds it
    assert not env.inside_boundary(np.array([[5.0, 8.0]]))[0]
    assert env.pieces_within(np.array([5.0, 8.0]), 0.0).tolist() == [len(env.obstacle_pieces)]
    assert np.isinf(env.obstacle_distance(np.array([[5.0, 8.0]]))[0])  # not an obstacle


def test_pieces_circles_and_local_free_only_within_range():
    rng = np.random.default_rng(8)
    obstacles = tuple(
        tuple(map(tuple, c + np.array([[0, 0], [0.4, 0], [0.4, 0.4], [0, 0.4]])))
        for c in rng.uniform(0.5, 9.0, (15, 2))
    )
    circles = tuple(Circle(tuple(c), 0.2) for c in rng.uniform(0.5, 9.5, (6, 2)))
    env = environment_from(EnvironmentConfig(obstacles=obstacles, circles=circles))
    R = 3.0
    for p in rng.uniform(0, 10, (10, 2)):
        ids = env.pieces_within(p, R)
        d = np.array([shapely.Polygon(v).distance(shapely.Point(p)) for v in env.all_pieces])
        assert np.array_equal(ids, np.flatnonzero(d <= R))
        cids = env.circles_within(p, R)
        dc = np.linalg.norm(env.circles[:, :2] - p, axis=1) - env.circles[:, 2]
        assert np.array_equal(cids, np.flatnonzero(dc <= R))
        local = env.local_free(p, R)
        for k, v in enumerate(env.all_pieces):  # sensed pieces are cut out, the others are not
            centre = np.mean(v, axis=0)
            assert shapely.contains_xy(local, *centre) == (k not in ids)
        for k, c in enumerate(env.circles):
            assert shapely.contains_xy(local, *c[:2]) == (k not in cids)
        assert local.area >= env.free.area - 1e-9
