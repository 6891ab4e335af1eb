"""End-to-end capture on the quick scene: conventions, layout, determinism, bad input."""
import json

import numpy as np
import pytest
import scipy.io
from PIL import Image

from simscatter.materials import load_material


def _scene(spec, extra=None, spp=None, dose=20.0):
    from simscatter.simulate import Shot
    return Shot(spec, load_material("glazed_ceramic"), "front", dose).scene(albedo=False, spp=spp, extra=extra)


@pytest.mark.slow
def test_four_angles_match_polarizer_renders(variant, quick_spec):
    """I_t from the one Stokes render equals a render through a real `polarizer` (theta = -t)."""
    from simscatter import polar
    from simscatter.camera import camera_geometry
    from simscatter.render.scene import polarizer_sheet
    from simscatter.render.stokes import render_stokes
    spec = quick_spec.with_overrides({"render.width_px": 32, "render.height_px": 27})
    zc = camera_geometry(spec).origin_m[2]
    pre = {"prepolarizer": polarizer_sheet(zc - 0.04, 30.0, 0.03)}  # makes the light strongly polarized
    stokes = render_stokes(_scene(spec, pre, spp=256, dose=0.0), seed=1)
    ours = polar.four_angles(stokes).mean(axis=(0, 1))
    ref = []
    for t in polar.ANGLES_DEG:
        s = render_stokes(_scene(spec, {**pre, "analyzer": polarizer_sheet(zc - 0.01, -t, 0.005)}, spp=256, dose=0.0), seed=2)
        ref.append(s[..., 0].mean())
    ref = np.array(ref)
    assert ref.max() / ref.min() > 3  # the check is not vacuous: strongly polarized light
    assert ours == pytest.approx(ref, rel=0.05)
    # and the other handedness would be clearly wrong
    assert abs(ours[1] - ref[3]) > 0.2 * ref.mean()


@pytest.fixture(scope="module")
def rendered(tmp_path_factory, variant, quick_scene, cli):
    out = tmp_path_factory.mktemp("cap")
    r = cli(["render", "--scene", str(quick_scene), "--dose-ml", "30", "--out", str(out / "a")])
    assert r.exit_code == 0, r.output
    r2 = cli(["render", "--scene", str(quick_scene), "--dose-ml", "30", "--out", str(out / "b")])
    r3 = cli(["render", "--scene", str(quick_scene), "--dose-ml", "30", "--seed", "7",
              "--out", str(out / "c")])
    assert r2.exit_code == 0 and r3.exit_code == 0
    return out


def _files(d):
    return {p.relative_to(d): p.read_bytes() for p in sorted(d.rglob("*")) if p.is_file()}


@pytest.mark.slow
def test_layout_and_keys(rendered):
    a = rendered / "a"
    for name in ("Sphere_front_3", "Sphere_front_0"):
        assert sorted(p.name for p in (a / "MuS-Polar3D_Pol" / name).iterdir()) == \
            ["0.png", "135.png", "45.png", "90.png", "Normal_gt.png", "mask.png"]
        m = scipy.io.loadmat(a / "MuS-Polar3D_Mat" / f"{name}.mat")
        H, W = 54, 64
        assert m["images"].shape == (H, W, 4) and m["images"].dtype == np.float32
        assert m["CleanWater"].shape == (H, W, 4) and m["enhanced_images"].shape == (H, W, 4)
        assert m["I_Normal_gt"].shape == (H, W, 3) and m["I_Normal_gt"].dtype == np.uint8
        assert m["mask"].shape == (H, W) and m["P"].shape == (H, W, 5)
        assert m["AoLP"].shape == (H, W) and m["DoLP"].shape == (H, W)
        for k in ("images", "CleanWater", "P", "AoLP", "DoLP", "enhanced_images", "depth"):
            assert np.isfinite(m[k]).all(), k
        png = np.array(Image.open(a / "MuS-Polar3D_Pol" / name / "Normal_gt.png"))
        assert np.array_equal(png, m["I_Normal_gt"])
        side = json.loads((a / "MuS-Polar3D_Mat" / f"{name}.json").read_text())
        assert side["seed"] == 0 and side["scene"]["render"]["spp"] == 16 and side["name"] == name
    turbid = scipy.io.loadmat(a / "MuS-Polar3D_Mat" / "Sphere_front_3.mat")
    clean = scipy.io.loadmat(a / "MuS-Polar3D_Mat" / "Sphere_front_0.mat")
    assert np.array_equal(turbid["CleanWater"], clean["images"])
    assert not np.array_equal(turbid["images"], turbid["CleanWater"])
    assert np.array_equal(turbid["enhanced_images"], turbid["images"])  # never the clean ground truth


@pytest.mark.slow
def test_stokes_identities(rendered):
    m = scipy.io.loadmat(rendered / "a" / "MuS-Polar3D_Mat" / "Sphere_front_3.mat")
    i = m["images"].astype(np.float64)
    unsat = (i < 1.0).all(-1)
    assert unsat.mean() > 0.95  # fireflies and highlights of the ceiling light saturate a few pixels
    assert np.allclose((i[..., 0] + i[..., 2])[unsat], (i[..., 1] + i[..., 3])[unsat], atol=1e-6)
    assert np.allclose(m["P"][..., 0], i.mean(-1), atol=1e-6)


@pytest.mark.slow
def test_same_seed_same_bytes_other_seed_differs(rendered):
    a, b, c = (_files(rendered / x) for x in "abc")
    assert a.keys() == b.keys()
    assert [str(k) for k in a if a[k] != b[k]] == []     # the files that differ, if any
    mat = [k for k in a if k.suffix == ".mat"]
    assert mat and all(a[k] != c[k] for k in mat)


@pytest.mark.parametrize("extra,needle", [
    (["--mesh", "/nonexistent/x.obj"], "mesh file not found"),
    (["--material", "marble"], "unknown material"),
    (["--dose-ml", "-5"], "dose_ml = -5.0 outside the allowed range"),
    (["--width", "0"], "--width = 0 must be >= 1"),
    (["--view", "under"], "--view"),
    (["--mesh", "JUNK"], "cannot read mesh|no triangles"),
    (["--mesh", "EMPTY"], "cannot read mesh|no triangles"),
    (["--dose-ml", "15"], "nor one of the scene's dose levels"),
])
def test_bad_input_exit_2_no_partial_sample(tmp_path, variant, extra, needle, quick_scene, cli):
    junk = tmp_path / "junk.stl"
    junk.write_bytes(b"solid x\n garbage garbage\n")
    empty = tmp_path / "empty.obj"
    empty.write_text("")
    extra = [str(junk) if e == "JUNK" else str(empty) if e == "EMPTY" else e for e in extra]
    out = tmp_path / "out"
    r = cli(["render", "--scene", str(quick_scene), "--out", str(out), *extra])
    assert r.exit_code == 2, r.output
    lines = r.stderr.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith("simscatter: error:")
    import re
    assert re.search(needle, lines[0]), lines[0]
    assert not out.exists() or not any(p.is_file() for p in out.rglob("*"))


def test_missing_scene_and_unwritable_output(tmp_path, variant, quick_scene, cli):
    r = cli(["render", "--scene", str(tmp_path / "nope.toml"), "--out", str(tmp_path / "o")])
    assert r.exit_code == 2 and "scene file not found" in r.stderr
    blocker = tmp_path / "file"
    blocker.write_text("x")
    r = cli(["render", "--scene", str(quick_scene), "--out", str(blocker / "sub")])
    assert r.exit_code == 2 and r.stderr.startswith("simscatter: error:")


def test_spp_the_sampler_cannot_take_is_rounded_in_one_plain_line(tmp_path, quick_scene):
    """--spp 5 with the stratified sampler: 9 spp, said once, no Mitsuba warning (ANSI-coloured) in
    the output, and the sidecar records the count rendered."""
    import json
    import subprocess
    import sys
    r = subprocess.run([sys.executable, "-m", "simscatter.cli", "render", "--scene", str(quick_scene), "--dose-ml", "0",
                        "--width", "16", "--height", "14", "--spp", "5", "--out", str(tmp_path / "o")],
                       capture_output=True, text=True)
    assert r.returncode == 0, r.stderr
    notes = [ln for ln in r.stderr.splitlines() if "spp rounded up to" in ln]
    assert notes == ["simscatter: note: 5 spp rounded up to 9 spp, the next count the scene's stratified sampler "
                     "takes (render.sampler = \"independent\" takes any)"], r.stderr
    assert "\x1b[" not in r.stdout + r.stderr and "WARN" not in r.stdout + r.stderr
    side = json.loads((tmp_path / "o" / "MuS-Polar3D_Mat" / "Sphere_front_0.json").read_text())
    assert side["spp"] == 9 and side["scene"]["render"]["spp"] == 9
