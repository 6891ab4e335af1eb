"""Ground truth through the refracting walls against an independent analytic tracer (numpy)."""
import numpy as np
import pytest

from simscatter.materials import load_material


def _refract(d, n, eta):
    cos_i = -(d @ n)
    k = 1 - eta**2 * (1 - cos_i**2)
    return eta * d + (eta * cos_i[:, None] - np.sqrt(k)[:, None]) * n


def analytic_sphere(spec, radius_m, water_segments=False):
    """Pinhole rays refracted by the planar air|glass and glass|water faces, hitting a sphere.
    With ``water_segments`` also the rays' water entry points, directions and lengths in water
    (to the sphere, or to the back wall's inner face)."""
    from simscatter.camera import camera_geometry
    from simscatter.render.scene import AIR_IOR
    cam = camera_geometry(spec)
    W, H = cam.width_px, cam.height_px
    t = np.tan(np.radians(cam.fov_x_deg) / 2)
    i, j = np.meshgrid(np.arange(W) + 0.5, np.arange(H) + 0.5)
    x = (2 * i / W - 1) * t
    y = -(2 * j / W - H / W) * t
    d = np.stack([x, y, -np.ones_like(x)], -1).reshape(-1, 3)
    d /= np.linalg.norm(d, axis=1, keepdims=True)
    o = np.tile(np.asarray(cam.origin_m), (len(d), 1))
    zn = np.array([0.0, 0.0, 1.0])
    tank = spec.tank
    for z_face, eta in ((tank.inner_depth_m / 2 + tank.wall_thickness_m, AIR_IOR / tank.glass_ior),
                        (tank.inner_depth_m / 2, tank.glass_ior / tank.water_ior)):
        s = (z_face - o[:, 2]) / d[:, 2]
        o = o + s[:, None] * d
        d = _refract(d, zn, eta)
    b = (o * d).sum(1)
    c = (o * o).sum(1) - radius_m**2
    disc = b * b - c
    hit = disc > 0
    s = -b - np.sqrt(np.maximum(disc, 0))
    p = o + s[:, None] * d
    n = p / radius_m
    if water_segments:
        s_back = (-tank.inner_depth_m / 2 - o[:, 2]) / d[:, 2]
        length = np.where(hit, s, s_back)
        return hit.reshape(H, W), o.reshape(H, W, 3), d.reshape(H, W, 3), length.reshape(H, W)
    return hit.reshape(H, W), n.reshape(H, W, 3)


@pytest.fixture(scope="module")
def traced(variant, quick_scene):
    from simscatter.config import load_scene
    from simscatter.simulate import Shot
    spec = load_scene(quick_scene).with_overrides({"render.width_px": 240, "render.height_px": 200})
    shot = Shot(spec, load_material("resin"), "front", 0.0)   # the quick scene's sphere at the tank centre
    return spec, shot.trace(shot.scene(albedo=False, spp=1))


def test_sphere_normals_match_analytic(traced):
    spec, gt = traced
    mask_a, n_a = analytic_sphere(spec, spec.object.size_m / 2)
    both = gt.mask & mask_a
    assert both.sum() > 5000
    cosang = np.clip((gt.normal_cam[both] * n_a[both]).sum(-1), -1, 1)
    err = np.degrees(np.arccos(cosang))
    assert err.mean() < 0.1, err.mean()          # "well below 1 deg"
    assert np.percentile(err, 99) < 1.0
    assert np.all(gt.normal_cam[both][:, 2] > -1e-3)  # camera-facing: z towards the camera


def test_sphere_mask_matches_outline_through_wall(traced):
    spec, gt = traced
    mask_a, _ = analytic_sphere(spec, spec.object.size_m / 2)
    iou = (gt.mask & mask_a).sum() / (gt.mask | mask_a).sum()
    assert iou > 0.99, iou
    # the refraction matters: a straight (unrefracted) pinhole projection would be much smaller
    assert 0.05 < gt.mask.mean() < 0.25  # objects cover roughly 5-25 % of the frame


def test_depth_is_camera_z(traced):
    spec, gt = traced
    from simscatter.camera import camera_geometry
    z_cam = camera_geometry(spec).origin_m[2]
    r = spec.object.size_m / 2
    d = gt.depth_m[gt.mask]
    assert d.min() == pytest.approx(z_cam - r, abs=1e-3)  # nearest point of the sphere
    assert np.all(d <= z_cam + 1e-6) and np.all(gt.depth_m[~gt.mask] == 0)


def test_water_segment_matches_analytic(traced):
    """The line of sight in water (Eq. 1's integration path): entry point, direction and length."""
    spec, gt = traced
    hit, o, d, length = analytic_sphere(spec, spec.object.size_m / 2, water_segments=True)
    # pixels whose analytic ray leaves through the back face (not a side wall) and agree on the mask
    inside = (np.abs(o + d * length[..., None])[..., :2] < [spec.tank.inner_width_m / 2,
                                                           spec.tank.inner_height_m / 2]).all(-1)
    ok = inside & (gt.mask == hit)
    assert ok.mean() > 0.95
    assert np.abs(gt.water_entry_m[ok] - o[ok]).max() < 1e-4
    assert np.abs(gt.water_dir[ok] - d[ok]).max() < 1e-4
    off = ok & ~hit  # to the flat back wall: the spawned ray's offset only
    assert np.abs(gt.water_path_m[off] - length[off]).max() < 3e-4
    on = ok & hit    # to the tessellated sphere, which lies up to its sagitta inside the true one
    assert np.abs(gt.water_path_m[on] - length[on]).max() < 1e-3
    # on the mask the path ends at the sphere: shorter than the tank depth minus its radius
    assert gt.water_path_m[gt.mask].max() < spec.tank.inner_depth_m / 2
    assert np.all(gt.water_path_m > 0) and np.all(np.isfinite(gt.water_path_m))


@pytest.mark.slow
def test_no_pixel_ray_leaks_into_the_vase(variant, default_scene):
    """At 1224x1024, front, a pixel-centre ray (row 355, column 602) slipped between two triangles of
    the closed built-in vase and hit its inside (depth 0.540 m against 0.471 m around it, normal y
    flipped); such rays are traced again just off the centre. No isolated depth jump is left."""
    from scipy import ndimage
    from simscatter.config import load_scene
    from simscatter.simulate import Shot
    spec = load_scene(default_scene).with_overrides({"render.width_px": 1224, "render.height_px": 1024,
                                               "object.shape": "vase"})
    shot = Shot(spec, load_material(spec.object.material), "front", 0.0)
    gt = shot.trace(shot.scene(clean=True, spp=1))
    d, n = gt.depth_m, gt.normal_cam
    ring = np.delete(d[354:357, 601:604].ravel(), 4)
    assert abs(d[355, 602] - np.median(ring)) < 0.002 and n[355, 602, 1] > 0.5
    inner = ndimage.binary_erosion(gt.mask, iterations=2)
    jumps = inner & (np.abs(d - ndimage.median_filter(d, size=3)) > 0.02)
    assert not jumps.any(), np.argwhere(jumps)[:5]
