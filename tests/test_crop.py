"""Full-pitch crops (``render.crop_px``, ``--crop``): a window of the frame renders as the frame's own
pixels in expectation, with the frame's ground truth bit for bit, and is placed so that more than
half of it sees the object."""
import json

import numpy as np
import pytest

from simscatter.capture import capture
from simscatter.config import SpecError, load_scene
from simscatter.materials import load_material
from simscatter.simulate import Shot
from simscatter.simulate.crop import MIN_OBJECT_FRACTION, _trainable, place_window, window_fractions

WINDOW = [20, 14, 32, 28]   # x, y, width, height in the quick scene's 64 x 54 frame: the sphere's edge


@pytest.fixture(scope="module")
def spec(quick_scene, variant):
    return load_scene(quick_scene).with_overrides({"render.spp": 4})


def test_a_crop_is_the_frame_in_expectation(spec):
    """Region means of S0, S1, S2 (object and backdrop of the window, clean and 30 ml) of crop renders
    against the same window cut from frame renders: within 3 standard errors over 8 seeds each."""
    mat = load_material(spec.object.material)
    x, y, w, h = WINDOW
    cropped = spec.with_overrides({"render.crop_px": WINDOW})
    mask = Shot(cropped, mat).trace(Shot(cropped, mat).scene(spp=1)).mask
    assert 0.3 < mask.mean() < 0.8   # both regions in the window
    for dose in (0.0, 30.0):
        means = {"frame": [], "crop": []}
        for kind, s in (("frame", spec), ("crop", cropped)):
            shot = Shot(s, mat, "front", dose)
            scene = shot.scene()
            for seed in range(8):
                img = shot.render(scene, 100 + seed)
                img = img[y:y + h, x:x + w] if kind == "frame" else img
                assert img.shape == (h, w, 4)
                means[kind].append([img[region][:, c].mean() for region in (mask, ~mask) for c in range(3)])
        a, b = np.array(means["frame"]), np.array(means["crop"])
        se = np.sqrt(a.var(axis=0, ddof=1) / len(a) + b.var(axis=0, ddof=1) / len(b))
        z = np.abs(a.mean(axis=0) - b.mean(axis=0)) / se
        assert (z < 3).all(), (dose, z)
        assert abs(a[:, 0].mean() / b[:, 0].mean() - 1) < 0.05   # and not vacuous: S0 of the object is close


def test_a_crop_capture_has_the_frames_ground_truth_exactly_and_its_gain(spec):
    mat = load_material(spec.object.material)
    x, y, w, h = WINDOW
    auto = spec.with_overrides({"camera.exposure": "auto"})
    full, _ = capture(auto, mat, "front", 30.0, k=3, seed=5)
    crop, _ = capture(auto.with_overrides({"render.crop_px": WINDOW}), mat, "front", 30.0, k=3, seed=5)
    g1, g2 = full.ground_truth, crop.ground_truth
    for f in ("mask", "normal_cam", "depth_m", "water_path_m", "point_m", "face_index"):
        assert np.array_equal(getattr(g1, f)[y:y + h, x:x + w], getattr(g2, f)), f
    assert crop.images.shape == crop.clean_images.shape == (h, w, 4)
    # the exposure is the frame's (auto: from the whole frame's clean render), not the window's own
    assert crop.metadata["sensor"]["gain_per_radiance"] == full.metadata["sensor"]["gain_per_radiance"]
    c = crop.metadata["crop"]
    assert (c["x_px"], c["y_px"], c["width_px"], c["height_px"]) == tuple(WINDOW)
    assert (c["frame_width_px"], c["frame_height_px"]) == (64, 54)
    assert full.metadata["crop"] is None


def test_crop_keys_are_checked():
    spec = load_scene("quick")
    for bad in ([0, 0, 10, 0], [5, 0, 0, 0], [40, 0, 30, 10], [0, 0, 10.5, 10]):
        with pytest.raises(SpecError, match="crop_px"):
            spec.with_overrides({"render.crop_px": bad})


def test_window_fractions_are_the_coarse_masks_window_means():
    rng = np.random.default_rng(0)
    coarse = rng.random((10, 12)) > 0.5
    est = window_fractions(coarse, 9, 7)
    frame = np.repeat(np.repeat(coarse, 4, 0), 4, 1)
    centres = np.zeros(frame.shape, bool)
    centres[2::4, 2::4] = True
    for yy, xx in ((0, 0), (3, 5), (33, 39), (17, 22)):
        sel = centres[yy:yy + 7, xx:xx + 9]
        assert est[yy, xx] == pytest.approx(frame[yy:yy + 7, xx:xx + 9][sel].mean())
    assert est.shape == (40 - 7 + 1, 48 - 9 + 1)


def test_a_larger_crop_must_hold_a_trainable_window():
    m = np.zeros((256, 320), bool)
    m[:, :170] = True     # 53% of the crop, 66% of its leftmost 256 x 256 window
    assert _trainable(m)
    m = np.zeros((300, 300), bool)
    m[::2] = True         # 50% of every window: the loaders want more than half
    assert not _trainable(m)


def test_placement_is_seeded_and_holds_more_than_half(spec):
    mat = load_material("resin")
    seen = set()
    for view in ("front", "top", "left"):
        for seed in (1, 2):
            shot = Shot(spec, mat, view)
            win = place_window(shot, (24, 20), seed, f"Sphere_{view}")
            again = place_window(Shot(spec, mat, view), (24, 20), seed, f"Sphere_{view}")
            assert win == again
            cut = Shot(spec.with_overrides({"render.crop_px": win.crop_px}), mat, view)
            mask = cut.trace(cut.scene(spp=1)).mask     # the capture's own trace of the window
            assert mask.mean() == win.object_fraction > MIN_OBJECT_FRACTION
            seen.add((win.x_px, win.y_px))
    assert len(seen) > 3   # the seed moves the window
    with pytest.raises(SpecError, match="no 64x50 px window"):
        place_window(Shot(spec, mat), (64, 50), 1, "Sphere_front")


@pytest.mark.parametrize("command", ["render", "sweep", "pretrain"])
@pytest.mark.parametrize("crop", ["0", "abc", "100", "30x0", "20x60", "3x4x5"])
def test_bad_crops_are_one_line_and_write_nothing(cli, quick_scene, tmp_path, command, crop):
    out = tmp_path / "out"
    args = {"render": ["render", "--scene", str(quick_scene)],
            "sweep": ["sweep", "--scene", str(quick_scene), "--objects", "sphere", "--views", "front",
                      "--doses", "0,30"],
            "pretrain": ["pretrain", "--scene", str(quick_scene), "--objects", "sphere", "--count", "1"]}[command]
    r = cli(args + ["--crop", crop, "--out", str(out)])
    assert r.exit_code == 2, r.output
    assert r.output.startswith("simscatter: error:") and r.output.count("\n") == 1, r.output
    assert "crop" in r.output
    assert not out.exists()


def test_render_crop_writes_the_window_and_says_where(cli, quick_scene, tmp_path):
    out = tmp_path / "out"
    r = cli(["render", "--scene", str(quick_scene), "--crop", "24x20", "--dose-ml", "30", "--spp", "4",
             "--seed", "3", "--out", str(out)])
    assert r.exit_code == 0, r.output
    side = json.loads((out / "MuS-Polar3D_Mat" / "Sphere_front_3.json").read_text())
    c = side["crop"]
    assert (c["width_px"], c["height_px"]) == (24, 20) and c["placement"]["seed"] == 3
    assert side["mask_fraction"] == c["placement"]["object_fraction"] > 0.5
    assert side["sensor"]["render_px"] == [24, 20]
    clean = json.loads((out / "MuS-Polar3D_Mat" / "Sphere_front_0.json").read_text())
    assert clean["crop"] == c   # the clean reference is the same window
    assert f"crop at ({c['x_px']}, {c['y_px']})" in r.output


def test_a_denoised_crop_renders_a_margin_for_the_denoiser_and_cuts_it(spec):
    """The denoiser sees DENOISE_MARGIN_PX of context around the window (within the frame); the
    capture keeps the window only, and its sidecar says what was rendered around it."""
    from simscatter.simulate.shot import DENOISE_MARGIN_PX
    mat = load_material(spec.object.material)
    cs = spec.with_overrides({"render.crop_px": [2, 14, 32, 28], "render.denoise": "oidn"})
    shot = Shot(cs, mat, "front", 30.0)
    m = DENOISE_MARGIN_PX
    assert shot.margin_px == (2, m, m, m)                    # the frame's left edge is 2 px away
    assert shot.render_spec.crop == (0, 14 - m, 32 + 2 + m, 28 + 2 * m)
    assert Shot(cs.with_overrides({"render.denoise": "off"}), mat).margin_px == (0, 0, 0, 0)
    cap, clean = capture(cs, mat, "front", 30.0, k=3, seed=5)
    assert cap.images.shape == clean.images.shape == cap.stokes.shape == (28, 32, 4)
    assert cap.metadata["crop"]["denoiser_margin_px"] == [2, m, m, m]
    assert cap.metadata["sensor"]["render_px"] == [32, 28]
