"""Point clouds, collision and the polar proximity histogram."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from darl.world import sensing

M, R = 30, 10.0
hist = jax.jit(sensing.proximity_histogram, static_argnums=(3, 4))


def idx(ia, ie):
    return ia * M + ie


def one_point(p):
    return jnp.asarray(p, jnp.float32).reshape(1, 1, 3)


def test_lattice_is_even_over_the_whole_sphere():
    pts = sensing.sphere_lattice(50)
    np.testing.assert_allclose(np.linalg.norm(pts, axis=1), 1.0, atol=1e-12)
    # every octant populated (the reference's one-octant defect is not copied)
    octants = {tuple(np.sign(p).astype(int)) for p in pts}
    assert len(octants) == 8
    # centroid near 0 and nearest-neighbour spacing nearly uniform
    assert np.linalg.norm(pts.mean(0)) < 0.05
    d = np.linalg.norm(pts[:, None] - pts[None], axis=-1) + np.eye(50) * 9
    nn = d.min(1)
    assert nn.max() / nn.min() < 1.6


@pytest.mark.parametrize(
    "p,ia,ie",
    [
        ([5.0, 0.0, 0.0], 15, 15),  # azimuth 0, elevation 0
        ([0.0, 3.0, 0.0], 22, 15),  # azimuth π/2
        ([-4.0, -1e-6, 0.0], 0, 15),  # azimuth just above -π
        ([0.0, 0.0, 7.0], 15, 29),  # elevation π/2 → last bin; atan2(0, 0) = 0 → azimuth bin 15
    ],
)
def test_point_in_known_direction_lands_in_known_bin(p, ia, ie):
    h = np.asarray(hist(jnp.zeros(3), one_point(p), jnp.ones(1, bool), M, R))
    r = np.linalg.norm(p)
    az = np.arctan2(p[1], p[0])
    want_ia = min(int(np.floor((az + np.pi) / (2 * np.pi) * M)), M - 1)
    assert want_ia == ia
    nz = np.flatnonzero(h)
    assert list(nz) == [idx(want_ia, ie)]
    assert h[nz[0]] == pytest.approx(1.0 - r / R, abs=1e-6)


def test_relative_to_evader_position_and_empty_bins_zero():
    ev = jnp.array([100.0, -20.0, 3.0])
    h = np.asarray(hist(ev, one_point(ev + jnp.array([0.0, 0.0, -2.0])), jnp.ones(1, bool), M, R))
    assert h[idx(15, 0)] == pytest.approx(0.8, abs=1e-5)  # straight down: elevation bin 0
    assert np.count_nonzero(h) == 1 and h.shape == (M * M,)


def test_points_beyond_range_and_masked_bodies_are_ignored():
    pts = jnp.array([[[10.5, 0, 0]], [[3.0, 0, 0]]], jnp.float32)
    h = np.asarray(hist(jnp.zeros(3), pts, jnp.array([True, False]), M, R))
    assert np.all(h == 0)


def test_several_points_in_one_bin_keep_the_closest():
    pts = jnp.array([[[6.0, 0.01, 0.0], [2.0, 0.0, 0.01], [9.0, 0, 0]]], jnp.float32)
    h = np.asarray(hist(jnp.zeros(3), pts, jnp.ones(1, bool), M, R))
    assert np.count_nonzero(h) == 1
    assert h[idx(15, 15)] == pytest.approx(0.8, abs=1e-5)


def test_body_points_and_collision():
    centres = jnp.array([[3.5, 0.0, 0.0], [0.0, 20.0, 0.0]])
    pts = sensing.body_points(centres, 1.0, 50)
    assert pts.shape == (2, 50, 3)
    np.testing.assert_allclose(np.linalg.norm(pts - centres[:, None], axis=-1), 1.0, atol=1e-5)
    mask = jnp.array([True, True])
    d = float(sensing.min_distance(jnp.zeros(3), pts, mask))
    assert 2.5 <= d < 2.8  # surface at 2.5 m, lattice points slightly farther
    assert bool(sensing.collides(jnp.zeros(3), pts, mask, 3.0))
    assert not bool(sensing.collides(jnp.zeros(3), pts, mask, 1.0))
    assert not bool(sensing.collides(jnp.zeros(3), pts, jnp.array([False, True]), 3.0))


def test_batched_histogram_matches_loop():
    rng = np.random.default_rng(0)
    ev = jnp.asarray(rng.uniform(-5, 5, (4, 3)), jnp.float32)
    pts = jnp.asarray(rng.uniform(-12, 12, (4, 2, 50, 3)), jnp.float32)
    mask = jnp.ones((4, 2), bool)
    hb = sensing.batched_histogram(ev, pts, mask, M, R)
    for b in range(4):
        np.testing.assert_allclose(
            np.asarray(hb[b]), np.asarray(hist(ev[b], pts[b], mask[b], M, R)), atol=1e-6
        )
    assert float(hb.min()) >= 0 and float(hb.max()) <= 1


def test_the_reference_octant_layout():
    """``point_layout="octant"``: the reference's cloud, every point u/|u| with u uniform in
    [0, 1)^3, so a body is seen only from its positive-octant side; the default stays the
    lattice over the whole sphere."""
    from darl.world import stage2

    u = sensing.octant_points(50)
    assert u.shape == (50, 3) and np.all(u >= 0.0)
    np.testing.assert_allclose(np.linalg.norm(u, axis=-1), 1.0, rtol=1e-12)
    np.testing.assert_array_equal(u, sensing.octant_points(50))  # one fixed draw
    centre = jnp.array([[3.5, 0.0, 0.0]])
    pts = sensing.body_points(centre, 1.0, 50, "octant")
    assert bool(jnp.all(pts >= centre[:, None] - 1e-6))
    np.testing.assert_array_equal(
        sensing.body_points(centre, 1.0, 50), sensing.body_points(centre, 1.0, 50, "sphere")
    )
    # from the origin, the octant cloud of a body at +x shows only its far (x >= 3.5) side
    d_sphere = float(
        sensing.min_distance(jnp.zeros(3), sensing.body_points(centre, 1.0, 50), jnp.array([True]))
    )
    d_octant = float(sensing.min_distance(jnp.zeros(3), pts, jnp.array([True])))
    assert d_sphere < 2.8 and d_octant > 3.4
    with pytest.raises(ValueError, match="point_layout must be one of"):
        sensing.body_points(centre, 1.0, 50, "cube")
    with pytest.raises(ValueError, match="point_layout must be one of"):
        stage2.CatMouseParams(point_layout="cube")
    p = stage2.CatMouseParams(point_layout="octant")
    state, obs = stage2.reset(jax.random.key(0), p)
    _, ref = stage2.reset(jax.random.key(0), stage2.CatMouseParams())
    assert obs["evader"].shape == ref["evader"].shape
