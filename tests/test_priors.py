"""The polarization priors (IrawD, IrawS, Diffuse, Specular1, Specular2) against their closed forms."""
import numpy as np
import pytest

from simscatter import polar, priors
from simscatter.priors import rho_diffuse

N_REL = 1.52 / 1.3347  # resin in water


def images_for(s0, dop, aop_rad):
    """I_t = S0/2 (1 + DoP cos 2(t - AoP)) for t = 0, 45, 90, 135 deg."""
    t = np.radians(polar.ANGLES_DEG)
    s0, dop, aop = (np.asarray(x, np.float64)[..., None] for x in (s0, dop, aop_rad))
    return 0.5 * s0 * (1.0 + dop * np.cos(2.0 * (t - aop)))


def expected_normal(zenith, azimuth):
    return np.stack([np.sin(zenith) * np.cos(azimuth), np.sin(zenith) * np.sin(azimuth), np.cos(zenith)], -1)


def test_intensity_split_is_min_and_half_the_modulation():
    rng = np.random.default_rng(0)
    s0, dop, aop = rng.uniform(0.1, 1.5, (6, 7)), rng.uniform(0, 1, (6, 7)), rng.uniform(0, np.pi, (6, 7))
    d, s = priors.intensity_split(images_for(s0, dop, aop))
    np.testing.assert_allclose(d, (1 - dop) * s0 / 2, atol=1e-12)
    np.testing.assert_allclose(s, dop * s0 / 2, atol=1e-12)
    # I_min and (I_max - I_min) / 2 over a dense turn of the analyzer
    t = np.linspace(0, np.pi, 3601)
    curve = 0.5 * s0[..., None] * (1 + dop[..., None] * np.cos(2 * (t - aop[..., None])))
    np.testing.assert_allclose(d, curve.min(-1), atol=1e-6)
    np.testing.assert_allclose(s, (curve.max(-1) - curve.min(-1)) / 2, atol=1e-6)
    p = polar.p_channels(images_for(s0, dop, aop))
    np.testing.assert_allclose(d + s, p[..., 0], atol=1e-12)
    np.testing.assert_allclose(d, p[..., 4], atol=1e-12)


def test_specular_model_peaks_at_brewster():
    assert priors.rho_specular(np.arctan(N_REL), N_REL) == pytest.approx(1.0, abs=1e-12)
    assert priors.rho_specular(0.0, N_REL) == pytest.approx(0.0)


def test_diffuse_prior_recovers_the_normal():
    zen = np.radians(np.linspace(2, 85, 12))[:, None] * np.ones((1, 9))
    az = np.radians(np.linspace(0, 175, 9))[None, :] * np.ones((12, 1))
    imgs = images_for(np.full(zen.shape, 0.8), rho_diffuse(zen, N_REL), az)
    diffuse, _, _ = priors.normal_priors(imgs, N_REL)
    np.testing.assert_allclose(diffuse, expected_normal(zen, az), atol=2e-3)
    np.testing.assert_allclose(np.linalg.norm(diffuse, axis=-1), 1.0, atol=1e-12)


def test_specular_priors_recover_both_zeniths():
    brewster = np.arctan(N_REL)
    lo = np.linspace(0.05, brewster - 0.05, 8)
    az = np.radians(np.linspace(0, 170, 8))
    for branch, zen in ((1, lo), (2, np.linspace(brewster + 0.05, np.radians(88), 8))):
        z, a = np.meshgrid(zen, az, indexing="ij")
        aop = np.mod(a - np.pi / 2, np.pi)  # specular light is polarized across the plane of incidence
        out = priors.normal_priors(images_for(np.full(z.shape, 0.5), priors.rho_specular(z, N_REL), aop), N_REL)
        np.testing.assert_allclose(out[branch], expected_normal(z, a), atol=2e-3)
        other = priors.specular_zeniths(priors.rho_specular(z, N_REL), N_REL)[2 - branch]
        assert (other < brewster + 1e-9).all() if branch == 2 else (other > brewster - 1e-9).all()


def test_priors_are_finite_on_black_and_saturated_pixels():
    imgs = np.zeros((3, 4, 4))
    imgs[1] = 1.0
    imgs[2, :, 0] = 1.0  # fully polarized
    d, s = priors.intensity_split(imgs)
    out = priors.normal_priors(imgs, N_REL)
    assert all(np.isfinite(x).all() for x in (d, s, *out))
    np.testing.assert_allclose(out[0][0], [[0, 0, 1]] * 4)  # no light: DoP 0, facing the camera
