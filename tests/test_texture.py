"""Procedural textures and the paper's texture-richness statistic (simscatter/texture.py)."""
import json

import numpy as np
import pytest

from simscatter import texture as T
from simscatter.config import SpecError, load_scene
from simscatter.shapes import builtin, normalise


@pytest.mark.parametrize("slope_dn", [1, 2, 3])
def test_lbp_variance_of_a_ramp_is_half_the_slope_squared(slope_dn):
    """On I = a x the 8 neighbours at radius 1 are I_c + a cos(2 pi p / 8) (bilinear interpolation is
    exact on a linear image): their variance is a^2 / 2."""
    img = np.tile(np.arange(64) * slope_dn, (40, 1)) / 255.0
    assert T.lbp_mean(img, np.ones(img.shape, bool)) == pytest.approx(slope_dn**2 / 2, rel=1e-4)


def test_lbp_ignores_the_mask_border_and_flat_regions():
    img = np.zeros((30, 30))
    mask = np.zeros((30, 30), bool)
    mask[5:25, 5:25] = True
    img[mask] = 0.5                     # a flat object on black: only its edge has contrast
    assert T.lbp_mean(img, mask) == 0.0  # the eroded mask sees no neighbour off the object
    with pytest.raises(ValueError, match="no interior"):
        T.lbp_mean(img, np.eye(30, dtype=bool))
    assert T.level_of(0.40) == "dull" and T.level_of(0.58) == "balanced" and T.level_of(1.42) == "rich"
    assert T.level_of(0.39) is None and T.level_of(1.5) is None


def test_solid_noise_is_unit_seeded_and_band_limited():
    rng = np.random.default_rng(3)
    pts = rng.uniform(-0.1, 0.1, (20000, 3))
    n0 = T.solid_noise(pts, 0)
    assert abs(n0.mean()) < 0.05 and n0.std() == pytest.approx(1.0, abs=0.05)
    assert np.array_equal(n0, T.solid_noise(pts, 0))
    assert abs(np.corrcoef(n0, T.solid_noise(pts, 1))[0, 1]) < 0.05
    # no wavelength shorter than WAVELENGTH_MIN_M: over a step far below it the noise barely changes
    step = 0.02 * T.WAVELENGTH_MIN_M
    kmax = 2 * np.pi / T.WAVELENGTH_MIN_M * np.sqrt(2 * T.N_WAVES)  # bound on |grad n|
    assert np.abs(T.solid_noise(pts + [step, 0, 0], 0) - n0).max() <= kmax * step


@pytest.mark.slow
def test_subdivision_keeps_the_shape_and_its_smooth_normals():
    m = normalise(builtin("capsule"), 0.12)
    f, x = T.subdivide(m, vertex_values=m.vertices[:, 0])
    assert f.edges_unique_length.max() <= T.MAX_EDGE_M
    assert np.allclose(x, f.vertices[:, 0])  # a linear attribute is interpolated exactly
    assert f.area == pytest.approx(m.area, rel=1e-9)
    assert np.allclose(np.linalg.norm(f.vertex_normals, axis=1), 1.0)
    s, _ = T.subdivide(normalise(builtin("sphere"), 0.12))
    radial = s.vertices / np.linalg.norm(s.vertices, axis=1, keepdims=True)
    err = np.degrees(np.arccos(np.clip((s.vertex_normals * radial).sum(1), -1, 1)))
    assert err.max() < 1.0  # interpolated, not the flat faces' normals (up to ~1.2 deg on this sphere)


@pytest.fixture(scope="module")
def rig_traces(variant, default_scene):
    """Each level's albedo on two built-ins, and their ground truth at the dataset's 1224 x 1024: the
    sphere and the blob span the spread of the statistic among the built-in shapes (front view:
    no rotation, so the mesh's object frame is the world's)."""
    from simscatter.materials import load_material
    from simscatter.simulate import Shot
    spec = load_scene(default_scene)
    mat = load_material("resin")
    out = []
    for shape in ("sphere", "blob"):
        greys = {}
        for level in T.LBP_RANGES:  # the material's albedo plus the level's texture, pattern seed 0
            shot = Shot(spec.with_overrides({"object.shape": shape, "object.albedo": "material", "object.texture": level,
                                             "object.texture_seed": 0}), mat, "front", 0.0)
            greys[level] = shot.placed.vertex_rgb[:, 0]
        world = shot.placed.world  # the subdivision is deterministic: the same mesh at every level
        scene = shot.scene(albedo=False, spp=1)
        out.append((world, greys, shot.trace(scene)))
        del scene
    return mat, out


@pytest.mark.slow
def test_texture_levels_fall_in_the_papers_lbp_ranges(rig_traces):
    mat, traces = rig_traces
    for world, greys, gt in traces:
        assert gt.mask.mean() > 0.05
        seen = {level: T.lbp_mean(T.imaged_albedo(world, grey, gt.point_m, gt.face_index), gt.mask)
                for level, grey in greys.items()}
        for level, (lo, hi) in T.LBP_RANGES.items():
            assert lo <= seen[level] <= hi, (level, seen[level])
        plain = np.full(len(world.vertices), mat.diffuse_albedo)
        assert T.lbp_mean(T.imaged_albedo(world, plain, gt.point_m, gt.face_index), gt.mask) == 0.0


def test_bad_texture_level_is_refused(tmp_path, scene_file):
    bad = scene_file('[object]\ntexture = "shiny"\n')
    with pytest.raises(SpecError, match="object.texture"):
        load_scene(bad)


@pytest.mark.slow
def test_textured_capture_records_its_level(tmp_path, variant, scene_file):
    """A capture with a texture: the sidecar names the level, the seed and the measured statistic;
    the same texture_seed gives the same pattern in another view (it belongs to the object)."""
    import subprocess
    import sys
    scene = scene_file('[object]\ntexture = "rich"\ntexture_seed = 7\n')
    for view in ("front", "left"):
        r = subprocess.run([sys.executable, "-m", "simscatter.cli", "render", "--scene", str(scene),
                            "--dose-ml", "0", "--view", view, "--width", "48", "--height", "40",
                            "--spp", "2", "--out", str(tmp_path / "o")], capture_output=True, text=True)
        assert r.returncode == 0, r.stderr
    metas = [json.loads((tmp_path / "o" / "MuS-Polar3D_Mat" / f"Sphere_{v}_0.json").read_text())
             for v in ("front", "left")]
    for m in metas:
        t = m["texture"]
        assert t["level"] == "rich" and t["seed"] == 7 and t["amplitude"] == T.AMPLITUDE["rich"]
        assert t["lbp_var_8_1_dn2"] > 0  # at 48 x 40 the statistic is not the 1224 x 1024 one
        assert m["mesh"]["vertices"] > 10242  # subdivided for the pattern
    assert metas[0]["mesh"]["normalised_sha256"] == metas[1]["mesh"]["normalised_sha256"]
