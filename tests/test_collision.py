"""dp.collision: the analytic collision term against Monte Carlo, the non-central chi-square law, a brute-force
search over every disc, and the raster it replaces."""

from __future__ import annotations

import numpy as np
import pytest
from scipy.stats import ncx2

from mpc.scenario import Noise, Obstacle, Scenario

from dp import collision as C
from dp.collision import CollisionTerm, disc_table


def ring_points(rng, centre, radius, n, spread=(-0.15, 0.2)):
    ang = rng.uniform(0, 2 * np.pi, n)
    rad = radius + rng.uniform(*spread, n)
    return np.column_stack([centre[0] + rad * np.cos(ang), centre[1] + rad * np.sin(ang)])


def monte_carlo(sc: Scenario, pts: np.ndarray, n: int, rng) -> np.ndarray:
    """The frequency of ``clearance(p + w) < 0`` over ``n`` draws of the scenario's position noise."""
    w = rng.standard_normal((n, 2)) * np.array(sc.noise.std[:2])
    return np.array([(sc.clearance(p[None] + w) < 0).mean() for p in pts])


@pytest.mark.parametrize("std", [(0.04, 0.04), (0.07, 0.03), (0.0, 0.05)], ids=["isotropic", "anisotropic", "1-d"])
def test_the_contact_probability_is_the_monte_carlo_frequency(std):
    """Around a disc and at the workspace's edge: within 4.5 standard errors of 100,000 draws everywhere."""
    sc = Scenario.default().replace(noise={"std": (*std, 0.004)})
    rng = np.random.default_rng(5)
    pts = np.vstack(
        [ring_points(rng, (1.0, 2.0), 0.5, 40), np.column_stack([rng.uniform(2.8, 3.1, 10), rng.uniform(-1, 1, 10)])]
    )
    p = CollisionTerm(sc, 0.0, 1.0)(pts[:, 0], pts[:, 1])
    n = 100_000
    mc = monte_carlo(sc, pts, n, rng)
    se = np.sqrt(np.maximum(mc * (1 - mc), 1e-4) / n)
    assert np.all(np.abs(p - mc) <= 4.5 * se + 1e-9), np.max(np.abs(p - mc) / se)
    assert ((p > 0.05) & (p < 0.95)).sum() >= 10  # points where the noise decides


def test_the_disc_table_is_the_non_central_chi_square_law_and_the_quadrature_agrees():
    rng = np.random.default_rng(1)
    sigma = 0.04
    for r in (0.1, 0.5, 1.7):
        d0, g = disc_table(r, sigma)
        d = d0 + sigma / C.TABLE_STEPS * np.arange(len(g))
        np.testing.assert_allclose(g, ncx2.cdf((r / sigma) ** 2, 2, (d / sigma) ** 2), atol=1e-12)
        sc = Scenario.default().replace(obstacles=(Obstacle((0.0, 0.0), r),), start=(2.5, 0.0, 0.0))
        term = CollisionTerm(sc, 0.0, 1.0)
        pts = ring_points(rng, (0.0, 0.0), r, 200, spread=(-min(r, 0.3), 0.3))
        exact = ncx2.cdf((r / sigma) ** 2, 2, (np.hypot(*pts.T) / sigma) ** 2)
        assert np.abs(term(pts[:, 0], pts[:, 1]) - exact).max() <= 5e-7  # the stated interpolation bound
        term.params[C.P_MODE] = C.MODE_QUADRATURE  # the anisotropic path on isotropic noise: the same law
        assert np.abs(term(pts[:, 0], pts[:, 1]) - exact).max() <= 1e-9


def test_without_noise_it_is_the_indicator_and_the_margin_is_exact():
    sc = Scenario.default().replace(noise=Noise(std=(0.0, 0.0, 0.0)))
    rng = np.random.default_rng(2)
    pts = np.vstack([ring_points(rng, (-2.0, -2.0), 0.5, 300), rng.uniform(-3.3, 3.3, (300, 2))])
    d = sc.clearance(pts)
    keep = np.abs(d) > 1e-9
    contact = CollisionTerm(sc, 0.0, 1.0)(pts[:, 0], pts[:, 1])
    np.testing.assert_array_equal(contact[keep], (d < 0)[keep].astype(float))
    margin = CollisionTerm(Scenario.default(), 1.0, 0.0)(pts[:, 0], pts[:, 1])
    keep = np.abs(d - sc.safety_margin) > 1e-9
    np.testing.assert_array_equal(margin[keep], (d < sc.safety_margin)[keep].astype(float))


def many_discs(n: int, seed: int, extent: float = 50.0) -> Scenario:
    rng = np.random.default_rng(seed)
    discs = tuple(
        Obstacle(tuple(rng.uniform(-extent + 2, extent - 2, 2)), float(rng.uniform(0.2, 1.5))) for _ in range(n)
    )
    return (
        Scenario.default().replace(
            limits={"workspace": (-extent, extent, -extent, extent)}, obstacles=discs, start=(0.0, 0.0, 0.0)
        )
        if all(np.hypot(*o.center) > o.radius + 0.1 for o in discs)
        else many_discs(n, seed + 1000, extent)
    )


def brute_force(sc: Scenario, term: CollisionTerm, pts: np.ndarray) -> np.ndarray:
    """The term with every disc visited: the margin test on ``clearance`` and the sum of every disc's probability
    (each from its own one-disc term), without the spatial index."""
    out = np.zeros(len(pts))
    for o in sc.obstacles:
        one = CollisionTerm(sc.replace(obstacles=(o,)), 0.0, 1.0)
        box = CollisionTerm(sc.replace(obstacles=()), 0.0, 1.0)
        out += one(pts[:, 0], pts[:, 1]) - box(pts[:, 0], pts[:, 1])
    out += CollisionTerm(sc.replace(obstacles=()), 0.0, 1.0)(pts[:, 0], pts[:, 1])
    cm, cc = term.params[C.P_CM], term.params[C.P_CC]
    return cm * (sc.clearance(pts) < sc.safety_margin) + cc * np.minimum(out, 1.0)


def test_the_spatial_index_visits_every_disc_that_matters():
    """200 discs on a 100 m floor: at points near many of them, the indexed term equals the sum over all discs;
    the index holds about one cell a disc, not a raster of the floor, and a table of 33 kB a distinct radius."""
    sc = many_discs(200, 3)
    term = CollisionTerm(sc, 100.0, 3000.0)
    rng = np.random.default_rng(4)
    pts = np.vstack([ring_points(rng, o.center, o.radius, 10, spread=(-0.2, 0.4)) for o in sc.obstacles])
    pts = np.vstack([pts, rng.uniform(-50.5, 50.5, (2000, 2))])
    np.testing.assert_allclose(term(pts[:, 0], pts[:, 1]), brute_force(sc, term, pts), rtol=1e-12, atol=1e-9)
    info = term.describe()
    assert info["cells"] <= 2 * len(sc.obstacles) and info["tables"] == len({o.radius for o in sc.obstacles})
    assert info["bytes"] <= 34_000 * info["tables"] + 200 * len(sc.obstacles)


def test_a_stage_is_its_points():
    """CollisionTerm.stage on tensor grids equals the point evaluation at every node (float32)."""
    sc = many_discs(60, 7, extent=15.0)
    term = CollisionTerm(sc, 100.0, 3000.0)
    rng = np.random.default_rng(8)
    xs, ys = np.sort(rng.uniform(-6, 6, 31)), np.sort(rng.uniform(-6, 6, 29))
    shift = rng.uniform(-12, 12, (5, 4, 2))
    got = term.stage(xs, ys, shift)
    X = xs[None, None, :, None] + shift[..., 0, None, None]
    Y = ys[None, None, None, :] + shift[..., 1, None, None]
    want = term(*np.broadcast_arrays(X, Y)).astype(np.float32)
    np.testing.assert_allclose(got, want, rtol=1e-6, atol=1e-6)
    assert (got > 0).any() and (got == 0).any()


def test_it_agrees_with_the_raster_it_replaces():
    """The previous raster (1 cm, a ramp one cell wide, the contact indicator blurred by a Gaussian filter) gives the
    same contact probabilities to within its cell's spread (0.01)."""
    from scipy.ndimage import gaussian_filter, map_coordinates

    sc = Scenario.default()
    h = 0.01
    xs = np.arange(-3.5, 3.5 + h / 2, h)
    clear = sc.clearance(np.stack(np.meshgrid(xs, xs, indexing="ij"), axis=-1))
    ramp = np.clip(0.5 - clear / h, 0.0, 1.0)
    contact = gaussian_filter(ramp, sigma=0.04 / h, mode="nearest", truncate=4.0)
    rng = np.random.default_rng(6)
    pts = np.vstack([ring_points(rng, (1.0, 2.0), 0.5, 200), ring_points(rng, (-2.0, -2.0), 0.5, 200)])
    raster = map_coordinates(contact, ((pts + 3.5) / h).T, order=1)  # bilinear, as the raster was read
    ours = CollisionTerm(sc, 0.0, 1.0)(pts[:, 0], pts[:, 1])
    assert np.abs(ours - raster).max() < 0.01
