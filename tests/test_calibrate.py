"""simscatter calibrate: recovery of hidden rig constants from synthetic "real" captures, bad input."""
from __future__ import annotations

import re
import subprocess
import sys
import math
import tomllib

import numpy as np
import pytest
import scipy.io

from simscatter import calibrate as cal

EXE = [sys.executable, "-m", "simscatter.cli", "calibrate"]

#: the hidden rig: concentration 30 % above the scene's 0.04, gain x radiances 29 % / 52 % below the
#: scene's (2.2 x 0.3, 2.2 x 5.0)
HIDDEN = {"medium.concentration_scale": 0.052, "lighting.radiance": 0.36, "lighting.ceiling_radiance": 4.1,
          "camera.exposure_gain": 1.3}
DOSES_ML = (0.0, 20.0, 40.0, 60.0)
W, H = 40, 34
DATA_SPP = 144       # the "real" captures: Monte Carlo noise 1/sqrt(spp) is what limits the recovery
DATA_SEED = 7        # not the surrogate's seed (0): the data's noise is its own
TOL = 0.05


#: the "real" objects: (shape, material, name); the "scan" is a seeded procedural figurine (a mesh file
#: in MuS-Polar3D_3D/, as a sweep writes it) of glazed ceramic, the scene's object material being resin
OBJECTS = (("sphere", "resin", "Sphere"), ("procedural:sculpture:7", "glazed_ceramic", "Scan"))


@pytest.fixture(scope="module")
def real(tmp_path_factory, default_scene):
    """A resin sphere and a glazed "scan", front view, 0-60 ml, rendered with the hidden constants and
    sensor noise on, written in the MuS-Polar3D layout without sidecars (which would hold the hidden
    scene), as a real capture; the scan's mesh in MuS-Polar3D_3D/ as a sweep writes it."""
    from simscatter import procedural
    from simscatter.capture import capture
    from simscatter.config import load_scene
    from simscatter.materials import load_material
    from simscatter.writers.mus_polar3d import write_sample

    out = tmp_path_factory.mktemp("real")
    (out / cal.MESH_DIR).mkdir()
    for shape, material, name in OBJECTS:
        if shape.startswith("procedural:"):
            _, gen, seed = shape.split(":")
            procedural.generate(gen, int(seed)).mesh.export(out / cal.MESH_DIR / f"{name}.obj")
            shape = str(out / cal.MESH_DIR / f"{name}.obj")
        spec = load_scene(default_scene).with_overrides({
            "render.width_px": W, "render.height_px": H, "render.spp": DATA_SPP, "object.shape": shape,
            "object.material": material, "camera.noise": "sensor", **HIDDEN})
        assert spec.camera.noise == "sensor"
        mat = load_material(material)
        ref = None
        for d in DOSES_ML:
            k = int(round(d / cal.DOSE_STEP_ML))  # real names: k = dose / 10 ml
            if d == 0:
                cap, _ = capture(spec, mat, "front", 0.0, k=0, seed=DATA_SEED, label=name, with_clean=False)
                ref = cap
            else:
                cap, _ = capture(spec, mat, "front", d, k=k, seed=DATA_SEED, label=name, clean=ref)
            write_sample(out, cap)
    for p in (out / cal.MAT_DIR).glob("*.json"):
        p.unlink()
    (out / "materials.csv").write_text("object,material\n" + "".join(f"{n},{m}\n" for _, m, n in OBJECTS))
    return out


def _calibrate(real, out, scene, *extra):
    """calibrate on the fixture's set at the tests' surrogate settings; (completed process, reduced chi^2)."""
    r = subprocess.run(EXE + ["--real", str(real), "--scene", str(scene), "--out", str(out), "--nodes", "6",
                              "--width", str(W), "--height", str(H), "--spp", "64", "--scale-range", "2",
                              "--doses", "real", *extra], capture_output=True, text=True, cwd=out.parent)
    assert r.returncode == 0, r.stderr[-2000:]
    return r, float(re.search(r"reduced chi\^2 ([0-9.eE+-]+)", r.stdout).group(1))


@pytest.fixture(scope="module")
def fitted_with_materials(real, tmp_path_factory, default_scene):
    out = tmp_path_factory.mktemp("fit") / "fitted.toml"
    r, chi2 = _calibrate(real, out, default_scene, "--materials", str(real / "materials.csv"))
    return out, r, chi2


@pytest.mark.slow
def test_calibrate_recovers_the_hidden_constants_within_5_percent(fitted_with_materials, default_scene):
    """Both radiances and the concentration recovered with a glazed object among the objects, every
    object rendered as what --materials says; the report says what each was rendered as."""
    fitted, r, chi2 = fitted_with_materials
    assert "Scan_front -> Scan.obj as glazed_ceramic" in r.stdout and "Sphere_front -> sphere as resin" in r.stdout
    assert "(materials from --materials)" in r.stdout and "materials not given" not in r.stdout + r.stderr
    assert chi2 < cal.CHI2_WARN
    doc = tomllib.loads(fitted.read_text())
    scale = doc["medium"]["concentration_scale"]
    gain = doc["camera"]["exposure_gain"]
    g_env = gain * doc["lighting"]["radiance"]
    g_panel = gain * doc["lighting"]["ceiling_radiance"]
    true = {"concentration_scale": HIDDEN["medium.concentration_scale"],
            "exposure_gain x radiance": HIDDEN["camera.exposure_gain"] * HIDDEN["lighting.radiance"],
            "exposure_gain x ceiling_radiance": HIDDEN["camera.exposure_gain"] * HIDDEN["lighting.ceiling_radiance"]}
    got = {"concentration_scale": scale, "exposure_gain x radiance": g_env, "exposure_gain x ceiling_radiance": g_panel}
    errs = {k: got[k] / true[k] - 1 for k in true}
    print("recovery (true, fitted, relative error):", {k: (true[k], got[k], round(errs[k], 4)) for k in true})
    for k, e in errs.items():
        assert abs(e) <= TOL, f"{k}: fitted {got[k]:.5g}, true {true[k]:.5g} ({100 * e:+.1f}%)"
    # the scene's start was far enough away that recovering it is not the start itself
    from simscatter.config import load_scene
    start = load_scene(default_scene)
    assert abs(start.medium.concentration_scale / true["concentration_scale"] - 1) > 3 * TOL
    assert abs(start.camera.exposure_gain * start.lighting.radiance / true["exposure_gain x radiance"] - 1) > 3 * TOL
    assert abs(start.camera.exposure_gain * start.lighting.ceiling_radiance
               / true["exposure_gain x ceiling_radiance"] - 1) > 3 * TOL
    # the gain alone is reported as not identifiable, held at the scene's value
    assert gain == start.camera.exposure_gain
    assert "not identifiable" in r.stdout and "camera.exposure_gain" in r.stdout
    # where each value came from, and the file is a scene that loads with the fitted values
    text = fitted.read_text()
    assert "concentration_scale = " in text and "# fitted by `simscatter calibrate`" in text
    assert "held at the scene's value" in text and "surrogate seeds 0 and 1" in text
    spec = load_scene(fitted)
    assert spec.medium.concentration_scale == pytest.approx(scale)
    assert spec.tank == load_scene(default_scene).tank  # the rest is the base scene's
    assert all(np.isfinite([scale, g_env, g_panel]))
    assert "nan" not in text.lower().replace("name", "")
    # the reported 1-sigma: within 3 sigma of the truth (the data's own Monte Carlo noise, at 144 spp on
    # a glossy object of ~100 pixels, is not in the sigmas)
    sig = {k: float(re.search(re.escape(key) + r"\s+\S+\s+\S+\s+([0-9.]+)%", r.stdout).group(1)) / 100
           for k, key in (("concentration_scale", "medium.concentration_scale"),
                          ("exposure_gain x radiance", "lighting.radiance"),
                          ("exposure_gain x ceiling_radiance", "lighting.ceiling_radiance"))}
    for k, e in errs.items():
        assert abs(math.log1p(e)) <= 3 * sig[k], f"{k}: {100 * e:+.1f}% against a 1-sigma of {100 * sig[k]:.1f}%"


@pytest.mark.slow
def test_without_materials_every_object_is_the_scenes_material_said_and_the_fit_is_worse(
        real, fitted_with_materials, tmp_path, default_scene):
    r, chi2 = _calibrate(real, tmp_path / "fitted.toml", default_scene)
    assert "Scan_front -> Scan.obj as resin" in r.stdout and "(materials not given: the scene's)" in r.stdout
    assert "simscatter: warning: materials not given (--materials): every object rendered as resin" in r.stderr
    _, _, chi2_given = fitted_with_materials
    print(f"reduced chi^2: {chi2:.3g} without --materials, {chi2_given:.3g} with")
    assert chi2 > 1.5 * chi2_given


def test_data_statistics_follow_the_dose(real):
    """What the fit sees: the background brightens with the dose, the object's light is veiled."""
    st = cal.read_data(real, "real")
    assert st.ks == [0, 2, 4, 6] and st.doses_ml[6] == 60.0
    bg = cal.pooled(st)
    s0 = [bg[k][0] for k in st.ks]
    assert all(a < b for a, b in zip(s0, s0[1:]))
    dop = [cal.dop_aop_deg(bg[k])[0] for k in st.ks]
    assert max(dop) > 0.05  # the panel above polarizes the veiling light


def _run(args, cwd):
    return subprocess.run(EXE + args, capture_output=True, text=True, cwd=cwd)


def test_bad_input_is_one_line_exit_2_and_writes_nothing(tmp_path, real, default_scene):
    out = tmp_path / "fitted.toml"
    base = ["--scene", str(default_scene), "--out", str(out)]
    cases = {}
    cases["missing folder"] = (["--real", str(tmp_path / "nope")] + base, "no such folder")
    (tmp_path / "empty" / cal.MAT_DIR).mkdir(parents=True)
    (tmp_path / "empty" / cal.MAT_DIR / "notes.txt").write_text("x")
    cases["no .mat"] = (["--real", str(tmp_path / "empty")] + base, "no captures")
    (tmp_path / "flat").mkdir()
    cases["not the layout"] = (["--real", str(tmp_path / "flat")] + base, "MuS-Polar3D_Mat")
    bad = tmp_path / "bad" / cal.MAT_DIR
    bad.mkdir(parents=True)
    (bad / "Ball_front_1.mat").write_bytes(b"MATLAB 5.0 MAT-file, truncated garbage")
    cases["unreadable .mat"] = (["--real", str(tmp_path / "bad")] + base, "not a readable .mat")
    nokey = tmp_path / "nokey" / cal.MAT_DIR
    nokey.mkdir(parents=True)
    scipy.io.savemat(nokey / "Ball_front_1.mat", {"images": np.zeros((12, 12, 4), np.float32)})
    cases["missing key"] = (["--real", str(tmp_path / "nokey")] + base, "missing key 'CleanWater'")
    cases["out is a folder"] = (["--real", str(real), "--scene", str(default_scene), "--out", str(tmp_path)], "--out")
    good = ["--real", str(real), "--doses", "real"] + base
    for what, text, msg in (("unknown material", "object,material\nSphere,resin\nScan,porcelain\n", "unknown material 'porcelain'"),
                            ("object missing from --materials", "object,material\nSphere,resin\n", "no material for Scan"),
                            ("malformed --materials", "Sphere;resin\nScan;glazed_ceramic\n", "columns must be object,material")):
        csv_path = tmp_path / f"{what.replace(' ', '_')}.csv"
        csv_path.write_text(text)
        cases[what] = (good + ["--materials", str(csv_path)], msg)
    cases["--materials not a file"] = (good + ["--materials", str(tmp_path / "nope.csv")], "--materials")
    for what, (args, msg) in cases.items():
        r = _run(args, tmp_path)
        assert r.returncode == 2, (what, r.stderr)
        lines = r.stderr.strip().splitlines()
        assert len(lines) == 1 and lines[0].startswith("simscatter: error:") and msg in lines[0], (what, r.stderr)
        assert not out.exists(), what
        assert not list(tmp_path.glob(".tmp-*")), what


def _tiny_capture(folder, name, sidecar=None):
    m = np.zeros((16, 16), bool)
    m[5:11, 5:11] = True
    img = np.full((16, 16, 4), 0.3, np.float32)
    (folder / cal.MAT_DIR).mkdir(parents=True, exist_ok=True)
    scipy.io.savemat(folder / cal.MAT_DIR / f"{name}.mat", {"images": img, "CleanWater": img, "mask": m})
    if sidecar is not None:
        (folder / cal.MAT_DIR / f"{name}.json").write_text(sidecar)


def test_doses_come_from_sidecars_or_the_user_never_from_a_guess(tmp_path, default_scene):
    """Names alone do not say the dose (a twin swept at 0,20,40,60 ml could be named k = 0..3):
    without sidecars calibrate asks for --doses ('real' = k x 10 ml, K=ML pairs or a CSV)."""
    from simscatter.config import SpecError
    bare = tmp_path / "bare"
    for k in (0, 1, 2):
        _tiny_capture(bare, f"Ball_front_{k}")
    with pytest.raises(SpecError, match="no sidecar saying its dose.*--doses real"):
        cal.read_data(bare)
    assert cal.read_data(bare, cal.parse_doses("real")).doses_ml == {0: 0.0, 1: 10.0, 2: 20.0}
    assert cal.read_data(bare, cal.parse_doses("1=20,2=40")).doses_ml == {0: 0.0, 1: 20.0, 2: 40.0}
    (tmp_path / "d.csv").write_text("k,dose_ml\n1,25\n2,50\n")
    assert cal.read_data(bare, cal.parse_doses(str(tmp_path / "d.csv"))).doses_ml[2] == 50.0
    with pytest.raises(SpecError, match="gives none for k = 2"):
        cal.read_data(bare, cal.parse_doses("1=20"))
    side = tmp_path / "side"
    _tiny_capture(side, "Ball_front_0")
    _tiny_capture(side, "Ball_front_1", '{"dose_ml": 60.0}')
    assert cal.read_data(side).doses_ml == {0: 0.0, 1: 60.0}          # the sidecar's, whatever k says
    with pytest.raises(SpecError, match="--doses says 10 ml, its sidecar 60 ml"):
        cal.read_data(side, "real")
    for bad in ("1=x", "0=10", "1=-5"):
        with pytest.raises(SpecError):
            cal.parse_doses(bad)
    r = _run(["--real", str(bare), "--scene", str(default_scene), "--out", str(tmp_path / "f.toml")], tmp_path)
    assert r.returncode == 2 and r.stderr.count("\n") == 1 and "--doses" in r.stderr, r.stderr
    assert not (tmp_path / "f.toml").exists()


def test_the_datas_own_mesh_is_used_and_stand_ins_and_bad_fits_are_warned_about(tmp_path, default_scene):
    import dataclasses
    from simscatter.config import load_scene
    spec = load_scene(default_scene)
    (tmp_path / cal.MESH_DIR).mkdir()
    (tmp_path / cal.MESH_DIR / "Scan.obj").write_text("v 0 0 0\nv 1 0 0\nv 0 1 0\nf 1 2 3\n")
    assert cal.shape_for(spec, "Scan", tmp_path) == (str((tmp_path / cal.MESH_DIR / "Scan.obj").resolve()), False)
    assert cal.shape_for(spec, "Sphere", tmp_path) == ("sphere", False)
    assert cal.shape_for(spec, "Teapot", tmp_path) == (spec.object.shape, True)
    table = cal.Table(q_nodes=np.zeros(4), lin={}, shapes={}, width_px=8, height_px=8, spp=1, seed=0)
    good = [cal.Residual("background S0, 10 ml", 1.0, 1.01, 0.8), cal.Residual("ratio", 0.5, 0.5, -1.2)]
    f = cal.Fit(values={}, start={}, sigma_rel={}, fitted=(), held={}, null_directions=[], singular_values=[],
                residuals=good, chi2_reduced=1.1, rms_weighted=1.0, table=table, stats=None, optimizer="",
                scale_bounds=(0.1, 1.0), water_ml=1000.0)
    assert cal.fit_warnings(f) == []
    bad = dataclasses.replace(f, residuals=good + [cal.Residual("clean object S0, Teapot_front", 1.0, 2.0, 7.5)],
                              chi2_reduced=15.0, table=dataclasses.replace(table, substituted=["Teapot"]))
    w = cal.fit_warnings(bad)
    assert len(w) == 2 and "Teapot" in w[0] and "stood in" in w[0]
    assert "reduced chi^2 15" in w[1] and "1 statistics beyond 3 sigma" in w[1] and "Teapot_front, +7.5" in w[1]
    # every object rendered as the scene's material without --materials: said, with what was used
    guessed = dataclasses.replace(f, table=dataclasses.replace(table, materials={("Teapot", "front"): "resin"}))
    w = cal.fit_warnings(guessed)
    assert len(w) == 1 and "materials not given (--materials)" in w[0] and "as resin" in w[0]
    given = dataclasses.replace(guessed.table, materials_given=True)
    assert cal.fit_warnings(dataclasses.replace(f, table=given)) == []


def test_materials_csv_names_each_objects_material_and_refuses_what_it_cannot_say(tmp_path):
    """--materials: object,material, or a sweep's objects.csv (file,material[,name][,split]); an object
    of the data it does not list, an unknown material, a malformed file: SpecError (bad input)."""
    from simscatter.config import SpecError
    (tmp_path / "m.csv").write_text("object, material\nSphere,resin\nScan, glazed_ceramic\nOther,resin\n")
    assert cal.read_materials(tmp_path / "m.csv", ["Scan", "Sphere"]) == {"Scan": "glazed_ceramic", "Sphere": "resin"}
    # the folder a sweep's --objects reads: names from `name`, else the file's stem, made CamelCase as the sweep does
    (tmp_path / "glaze.toml").write_text((cal.Path(__file__).parent.parent / "materials" / "glazed_ceramic.toml").read_text())
    (tmp_path / "objects.csv").write_text("file,material,name,split\nscan.obj,glaze.toml,,train\nball.obj,resin,Sphere,\n")
    got = cal.read_materials(tmp_path / "objects.csv", ["Scan", "Sphere"])
    assert got == {"Scan": str((tmp_path / "glaze.toml").resolve()), "Sphere": "resin"}
    assert cal.material_label(got["Scan"]) == "glaze.toml"
    bad = {"unknown material": ("object,material\nSphere,resin\nScan,porcelain\n", "unknown material 'porcelain'"),
           "object missing": ("object,material\nSphere,resin\n", "no material for Scan"),
           "wrong columns": ("name,kind\nSphere,resin\n", "columns must be object,material"),
           "ragged row": ("object,material\nSphere,resin,extra\nScan,resin\n", "more or fewer fields"),
           "empty material": ("object,material\nSphere,\nScan,resin\n", "no material for Sphere"),
           "two materials": ("object,material\nSphere,resin\nSphere,glazed_ceramic\nScan,resin\n", "two materials"),
           "empty file": ("", "columns must be")}
    for what, (text, msg) in bad.items():
        (tmp_path / "bad.csv").write_text(text)
        with pytest.raises(SpecError, match=msg):
            cal.read_materials(tmp_path / "bad.csv", ["Scan", "Sphere"])
    with pytest.raises(SpecError, match="--materials"):
        cal.read_materials(tmp_path / "none.csv", ["Sphere"])


def test_a_surrogate_given_for_other_object_views_is_refused(real, default_scene):
    """calibrate(table=...) reuses a surrogate only for the object-views and range it was rendered for."""
    from simscatter.config import load_scene
    spec = load_scene(default_scene)
    other = cal.Table(q_nodes=np.linspace(0.0, 0.1, 4), lin={("Teapot", "front"): {}}, shapes={}, width_px=8,
                      height_px=8, spp=1, seed=0)
    with pytest.raises(ValueError, match="other object-views"):
        cal.calibrate(spec, real, doses="real", materials=real / "materials.csv", table=other, log=lambda m: None)


def _made_up_set(spec, n_views=4):
    """A surrogate of made-up smooth statistics (no render) and data predicted from it at hidden
    constants: per light, the backdrop's veil rises with the dilution and the object's light falls;
    only the panel polarizes the veil and lights the top more than the bottom."""
    water = spec.water_volume_ml
    q = np.linspace(0.0, cal.dilution(3 * spec.medium.concentration_scale, 60.0, water), 9)
    u = q / q[-1]
    att = np.exp(-1.5 * u)
    per_light = {"env": [0.3 + 0.5 * u, 0 * u, 0 * u, 0.3 + 0.5 * u, 0.3 + 0.5 * u, 0.5 * att + 0.2 * u,
                         0.5 * att + 0.2 * u, 0.5 * att + 0.2 * u],
                 "panel": [0.1 + 0.4 * u, 0.02 + 0.08 * u, 0.01 + 0.03 * u, 0.14 + 0.5 * u, 0.08 + 0.3 * u,
                           0.8 * att + 0.25 * u, 1.0 * att + 0.3 * u, 0.6 * att + 0.2 * u]}
    lin = {(f"Obj{i}", "front"): {light: np.stack(cols, axis=1) * (1.0 + 0.15 * i) for light, cols in per_light.items()}
           for i in range(n_views)}
    table = cal.Table(q_nodes=q, lin=lin, shapes={}, width_px=64, height_px=54, spp=64, seed=0)
    doses = {0: 0.0, 2: 20.0, 4: 40.0, 6: 60.0}
    views = [cal.ViewStats(o, v, lin={k: np.zeros(len(cal.LINEAR)) for k in doses}) for o, v in lin]
    stats = cal.DataStats("made-up", views, doses, [], 0.0)
    true = np.array([1.3 * spec.medium.concentration_scale, 1.2 * spec.lighting.radiance,
                     0.8 * spec.lighting.ceiling_radiance, spec.camera.exposure_gain])
    pred = cal.predict(table, stats, true, water)
    for v in views:
        v.lin = {k: pred[(v.object, v.view)][k].copy() for k in doses}
    return table, stats, true


@pytest.mark.parametrize("corrupt", [False, True])
def test_one_biased_statistic_does_not_set_the_fit(default_scene, corrupt):
    """The fit's robust loss: exact data are recovered exactly, as by least squares; with one object's
    60 ml turbid-to-clean ratio 15 % low (as a denoiser darkens a small glazed object's highlights)
    least squares moves the concentration by percent, the robust fit much less."""
    from simscatter.config import load_scene
    spec = load_scene(default_scene)
    table, stats, true = _made_up_set(spec)
    if corrupt:
        stats.views[0].lin[6][cal._I["obj_s0"]] *= 0.85
    s0 = spec.medium.concentration_scale
    errs = {}
    for loss in ("linear", cal.LOSS):
        f = cal.fit(spec, stats, table, (s0 / 3, s0 * 3), loss=loss)
        errs[loss] = np.array([f.values[k] / t - 1 for k, t in zip(cal.PARAMS[:3], true)])
        assert f"loss {loss}" in f.optimizer
    print({k: np.round(100 * e, 3) for k, e in errs.items()})
    if not corrupt:
        for e in errs.values():
            assert np.abs(e).max() < 1e-3
    else:
        assert np.abs(errs["linear"][0]) > 0.01
        assert np.abs(errs[cal.LOSS]).max() < 0.25 * np.abs(errs["linear"]).max()
