"""Pretraining sets at scale: procedural objects (``--objects procedural:N``) and full-pitch crops
(``--crop``) through the sweep machinery: every drawn sample's crop holds more than half object
pixels, the procedural meshes and their parameters are in the layout, the same bytes from every
executor and after a resume, and bad input is one line."""
import hashlib
import json
from pathlib import Path

import numpy as np
import pytest
import scipy.io
import trimesh

from simscatter import procedural
from simscatter.shapes import normalise
from simscatter.sweep.layout import MESH_DIR

# the quick frame is 64 x 54: a 16 x 14 window is 6.5% of it, as a 256 x 256 crop is 5.2% of 1224 x 1024
CROP = ["--crop", "16x14"]
PRETRAIN = ["--objects", "procedural:4,OWN", "--count", "6", "--seed", "5", "--spp", "4"] + CROP


def tree(d: Path) -> dict:
    return {p.relative_to(d).as_posix(): hashlib.sha256(p.read_bytes()).hexdigest() for p in sorted(d.rglob("*"))
            if p.is_file() and not p.relative_to(d).as_posix().startswith(".simscatter/")
            and p.name not in ("timings.csv", "README.md")}


@pytest.fixture(scope="module")
def own(tmp_path_factory):
    """A folder of the user's own meshes (objects.csv): a box."""
    d = tmp_path_factory.mktemp("own")
    trimesh.creation.box(extents=(1.0, 0.8, 0.9)).export(d / "box.ply")
    (d / "objects.csv").write_text("file,material,name\nbox.ply,glazed_ceramic,MyBox\n")
    return d


def _args(quick_scene, own, out, *extra):
    return (["pretrain", "--scene", str(quick_scene)] + [a.replace("OWN", str(own)) for a in PRETRAIN]
            + list(extra) + ["--out", str(out)])


@pytest.fixture(scope="module")
def pre(tmp_path_factory, variant, quick_scene, own, cli):
    out = tmp_path_factory.mktemp("pre") / "set"
    r = cli(_args(quick_scene, own, out))
    assert r.exit_code == 0, r.output
    return out


def _sidecars(d: Path) -> dict:
    return {p.stem: json.loads(p.read_text()) for p in sorted((d / "MuS-Polar3D_Mat").glob("*.json"))}


def test_every_drawn_crop_holds_more_than_half_object_pixels(pre):
    cars = _sidecars(pre)
    assert len(cars) == 12   # 6 turbid samples and their clean references
    for name, s in cars.items():
        m = scipy.io.loadmat(pre / "MuS-Polar3D_Mat" / f"{name}.mat")
        assert m["images"].shape == (14, 16, 4) and m["mask"].shape == (14, 16)
        assert m["mask"].mean() > 0.5, name                       # the authors' loaders' rule
        assert s["mask_fraction"] == pytest.approx(m["mask"].mean())
        c = s["crop"]
        assert (c["width_px"], c["height_px"], c["frame_width_px"], c["frame_height_px"]) == (16, 14, 64, 54)
        assert c["placement"]["object_fraction"] == pytest.approx(m["mask"].mean())
    for name, s in cars.items():   # one window per object-view: the clean reference's
        clean = cars[s["clean_reference"]]
        assert s["crop"] == clean["crop"]


def test_procedural_objects_are_in_the_layout_with_their_generator(pre):
    cat = {e.name: e for e in procedural.catalogue(4, 5)}
    cars = _sidecars(pre)
    seen = set()
    for s in cars.values():
        base = s["sweep"]["base_object"]
        if base == "MyBox":
            assert s["mesh"]["procedural"] is None and s["material"]["name"] == "glazed_ceramic"
            continue
        e = cat[base]
        p = s["mesh"]["procedural"]
        assert (p["generator"], p["seed"]) == (e.generator, e.seed) and s["mesh"]["source"] == e.shape
        assert p["params"] == json.loads(json.dumps(procedural.generate(e.generator, e.seed).params))
        assert s["material"]["name"] == e.material
        seen.add(base)
    assert len(seen) >= 3
    for base in seen:   # the mesh as rendered, normalised, in MuS-Polar3D_3D/ (as the real dataset ships .obj)
        m = trimesh.load(pre / MESH_DIR / f"{base}.obj", force="mesh", process=False)
        e = cat[base]
        want = normalise(procedural.generate(e.generator, e.seed).mesh, 0.12)
        assert len(m.faces) == len(want.faces)
        np.testing.assert_allclose(m.vertices, want.vertices, atol=1e-9)
        assert m.is_watertight


@pytest.mark.slow
def test_the_same_bytes_from_a_process_pool_and_after_a_resume(pre, tmp_path, quick_scene, own, cli):
    out = tmp_path / "pool"
    r = cli(_args(quick_scene, own, out, "--workers", "2", "--executor", "process"))
    assert r.exit_code == 0, r.output
    assert tree(out) == tree(pre)
    victim = next((out / "MuS-Polar3D_Mat").glob("*_1.mat"))
    victim.unlink()
    r = cli(_args(quick_scene, own, out))
    assert r.exit_code == 0 and "1 rendered by this run" in r.output, r.output
    assert tree(out) == tree(pre)


def test_a_dose_series_per_configuration_shares_the_window(tmp_path, variant, quick_scene, own, cli):
    out = tmp_path / "series"
    r = cli(["pretrain", "--scene", str(quick_scene), "--objects", "procedural:2", "--count", "4",
             "--doses-per-config", "2", "--seed", "2", "--spp", "4", "--out", str(out)] + CROP)
    assert r.exit_code == 0, r.output
    cars = _sidecars(out)
    assert len(cars) == 6
    for s in cars.values():
        if s["dose_index"]:
            assert s["series_pass"]["k"] == [1, 2]
            assert s["crop"] == cars[s["clean_reference"]]["crop"] and s["mask_fraction"] > 0.5


def test_sweep_crops_one_window_per_object_view(tmp_path, variant, quick_scene, cli):
    out = tmp_path / "sweep"
    r = cli(["sweep", "--scene", str(quick_scene), "--objects", "sphere,procedural:1", "--views", "front,left",
             "--doses", "0,30", "--spp", "4", "--seed", "1", "--out", str(out)] + CROP)
    assert r.exit_code == 0, r.output
    cars = _sidecars(out)
    assert len(cars) == 8
    windows = {}
    for s in cars.values():
        assert s["mask_fraction"] > 0.5
        windows.setdefault((s["object"], s["view"]), set()).add(json.dumps(s["crop"], sort_keys=True))
    assert all(len(w) == 1 for w in windows.values())
    assert len({next(iter(w)) for w in windows.values()}) == 4   # each object-view its own window


@pytest.mark.parametrize("objects", ["procedural:0", "procedural:abc", "procedural:", "procedural:3:resin",
                                     "procedural:-2"])
def test_bad_procedural_counts_are_one_line_and_write_nothing(tmp_path, quick_scene, cli, objects):
    out = tmp_path / "out"
    r = cli(["pretrain", "--scene", str(quick_scene), "--objects", objects, "--count", "2", "--out", str(out)])
    assert r.exit_code == 2, r.output
    assert r.output.startswith("simscatter: error:") and r.output.count("\n") == 1 and "procedural" in r.output
    assert not out.exists()
