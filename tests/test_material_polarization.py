"""Each preset on a sphere in air: diffuse polarization follows the diffuse Fresnel formula (radial),
specular polarization the specular formula (tangential), against closed forms (Atkinson & Hancock 2006,
the paper's rho_d and rho_s)."""
import dataclasses

import numpy as np
import pytest

from simscatter import polar
from simscatter.materials import bsdf_dict, load_material, material_names

R = 96


def rho_d(theta, n):
    s2 = np.sin(theta) ** 2
    return (n - 1 / n) ** 2 * s2 / (2 + 2 * n * n - (n + 1 / n) ** 2 * s2 + 4 * np.cos(theta) * np.sqrt(n * n - s2))


def rho_s(theta, n):
    s2 = np.sin(theta) ** 2
    return 2 * s2 * np.cos(theta) * np.sqrt(n * n - s2) / (n * n - s2 - n * n * s2 + 2 * s2 * s2)


def _render(mat, light):
    """Unit sphere, orthographic camera on +z looking down -z (image x right, y up)."""
    import mitsuba as mi
    from simscatter.render.stokes import render_stokes
    T = mi.ScalarTransform4f
    scene = mi.load_dict({
        "type": "scene", "integrator": {"type": "stokes", "integrator": {"type": "path", "max_depth": 3}},
        "sensor": {"type": "orthographic", "to_world": T().look_at(origin=[0, 0, 5], target=[0, 0, 0], up=[0, 1, 0]),
                   "film": {"type": "hdrfilm", "width": R, "height": R, "rfilter": {"type": "box"}},
                   "sampler": {"type": "independent", "sample_count": 32}},
        "light": light, "sphere": {"type": "sphere", "bsdf": bsdf_dict(mat, 1.0)}})  # in air
    return render_stokes(scene, 1)


def _geometry():
    u = (np.arange(R) + 0.5) / R * 2 - 1
    x, y = np.meshgrid(u, -u)
    r2 = x * x + y * y
    zenith = np.arcsin(np.sqrt(np.clip(r2, 0, 1)))
    return r2 < 0.995 ** 2, zenith, np.mod(np.arctan2(y, x), np.pi)  # radial direction in the image


def _angle_to(aop, ref):
    return np.degrees(np.abs(np.angle(np.exp(2j * (aop - ref))))) / 2


UNIFORM = {"type": "constant", "radiance": {"type": "spectrum", "value": 1.0}}


@pytest.mark.parametrize("name", material_names())
def test_diffuse_polarization_is_fresnel_transmission_and_radial(variant, name):
    m = load_material(name)
    s = _render(dataclasses.replace(m, specular_weight=0.0), UNIFORM)
    inside, zenith, radial = _geometry()
    dop, aop = polar.dolp(s), polar.aolp(s)
    for zen in (20, 40, 60, 70, 80):
        band = inside & (np.abs(np.degrees(zenith) - zen) < 1.0)
        assert dop[band].mean() == pytest.approx(rho_d(np.radians(zen), m.ior), abs=0.02), zen
    sel = inside & (dop > 0.03)
    assert np.median(_angle_to(aop[sel], radial[sel])) < 2.0  # radial: in the plane of the normal


@pytest.mark.slow
@pytest.mark.parametrize("name", material_names())
@pytest.mark.parametrize("half_angle", [30.0, 56.3, 70.0])
def test_specular_polarization_is_fresnel_reflection_and_tangential(variant, name, half_angle):
    """A collimated light at 2 x half_angle from the view: every microfacet that sends it to the
    camera has its normal on the half vector, so the specular DoP is rho_s(half_angle) at any
    roughness (56.3 deg = Brewster for n = 1.5: DoP 1)."""
    m = load_material(name)
    a = np.radians(2 * half_angle)
    light = {"type": "directional", "direction": [-float(np.sin(a)), 0.0, -float(np.cos(a))],
             "irradiance": {"type": "spectrum", "value": 1.0}}
    s = _render(dataclasses.replace(m, diffuse_albedo=0.0), light)
    inside, zenith, radial = _geometry()
    lit = inside & (s[..., 0] > 1e-3 * s[..., 0].max())
    assert lit.sum() >= 20
    dop = polar.dolp(s)
    w = s[..., 0][lit]
    assert np.average(dop[lit], weights=w) == pytest.approx(rho_s(np.radians(half_angle), m.ior), abs=0.02)
    # the plane of reflection contains the light (x-z plane), so the polarization is along image y
    assert np.average(_angle_to(polar.aolp(s)[lit], np.pi / 2), weights=w) < 2.0


@pytest.mark.slow
@pytest.mark.parametrize("name", material_names())
def test_each_preset_is_its_diffuse_plus_its_specular_part(variant, name):
    """What the closed-form tests check per lobe holds in the full preset: its Stokes image is the
    sum of the two lobes (so highlights carry rho_s diluted by the diffuse share, and vice versa)."""
    m = load_material(name)
    a = np.radians(80.0)
    light = {"type": "directional", "direction": [-float(np.sin(a)), 0.0, -float(np.cos(a))],
             "irradiance": {"type": "spectrum", "value": 1.0}}
    full = _render(m, light)
    both = _render(dataclasses.replace(m, diffuse_albedo=0.0), light) + _render(dataclasses.replace(m, specular_weight=0.0), light)
    inside, _, _ = _geometry()
    scale = full[..., 0][inside].max()
    assert np.abs(full - both)[inside][:, :3].max() < 0.02 * scale
