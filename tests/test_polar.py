import numpy as np

from simscatter import polar


def test_malus_law():
    """Fully linearly polarized light at angle a: I_t = S0 cos^2(t - a) (Malus)."""
    rng = np.random.default_rng(1)
    a = rng.uniform(0, np.pi, 50)
    s0 = rng.uniform(0.1, 2.0, 50)
    s = np.stack([s0, s0 * np.cos(2 * a), s0 * np.sin(2 * a)], axis=-1)
    imgs = polar.four_angles(s)
    t = np.radians(polar.ANGLES_DEG)
    assert np.allclose(imgs, s0[:, None] * np.cos(t[None] - a[:, None]) ** 2)
    assert np.allclose(polar.aolp(s), a)
    assert np.allclose(polar.dolp(s), 1.0)


def test_round_trip_and_identities():
    rng = np.random.default_rng(2)
    s0 = rng.uniform(0.0, 1.0, (8, 9))
    p = rng.uniform(0, 1, (8, 9))
    phi = rng.uniform(0, np.pi, (8, 9))
    s = np.stack([s0, s0 * p * np.cos(2 * phi), s0 * p * np.sin(2 * phi)], axis=-1)
    imgs = polar.four_angles(s)
    assert np.allclose(imgs[..., 0] + imgs[..., 2], s0)
    assert np.allclose(imgs[..., 1] + imgs[..., 3], s0)
    assert np.allclose(polar.stokes_from_images(imgs), s)
    P = polar.p_channels(imgs)
    assert np.allclose(P[..., 0], s0 / 2) and np.allclose(P[..., 3], p)
    assert np.allclose(P[..., 1], np.cos(2 * phi)) and np.allclose(P[..., 2], np.sin(2 * phi))
    assert np.allclose(P[..., 4], (1 - p) * s0 / 2)


def test_dark_pixels_are_finite():
    s = np.zeros((3, 3))
    assert np.all(np.isfinite(polar.dolp(s))) and np.all(polar.dolp(s) == 0)
