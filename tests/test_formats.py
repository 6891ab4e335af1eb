"""The twin through loaders shaped like the authors' four dataset classes, `simscatter export` trees
that their configs' paths resolve in, the Raw folder's files and the EXR round trips.

The loaders below mirror, without torch, what MuS-Polar3D/Datasets.py, My-net/Datasets_U2.py,
UD-SfPNet/Datasets.py and Mamba-SfP/Datasets.py do with a .mat: the keys, the float32 conversion,
the channel stacking of the network input and the random-crop rule (a window is kept when the mask
covers more than half of it)."""
import csv
import os
from pathlib import Path

import io

import numpy as np
import pytest
import scipy.io
from PIL import Image

from simscatter import camera, polar
from simscatter.writers import exr as X

# what each repository's config.py passes to MyDataset (csv_file, root_dir), per split
CONFIG_PATHS = {
    "mus-polar3d": ("Underwater Dataset/{}_list_withoutcleanwater.csv", "Underwater Dataset/Baseline_Data"),
    "my-net": ("Underwater Dataset/{}_list_withoutcleanwater.csv", "Underwater Dataset/Baseline_Data"),
    "ud-sfpnet": ("Underwater Dataset/{}_list_withoutcleanwater.csv", "Underwater Dataset/Baseline_Data"),
    "mamba-sfp": ("Dataset/{}_list.csv", "Dataset/Baseline_Data"),
}
IN_CHANNELS = {"mus-polar3d": 12, "my-net": 15, "ud-sfpnet": 12, "mamba-sfp": 12}


def _f32(a):
    return np.asarray(a, dtype=np.float32)


def viewing_encoding(h, w):
    u = (np.tile(np.arange(w), [h, 1]) - w * 0.5) / (0.5 * w)
    v = (np.tile(np.arange(h)[:, None], [1, w]) - 0.5 * h) / (0.5 * h)
    return np.stack([u, v, np.ones((h, w))], axis=0)


def load_item(repo: str, root_dir: str, row: str) -> dict:
    """One item as the repository's MyDataset.__getitem__ builds it (channels first)."""
    m = scipy.io.loadmat(os.path.join(root_dir, row))
    image = _f32(m["images"]).transpose(2, 0, 1)
    gt = _f32(m["I_Normal_gt"]).transpose(2, 0, 1)
    mask = _f32(m["mask"])
    clean = _f32(m["CleanWater"]).transpose(2, 0, 1)
    h, w = mask.shape
    P = m["P"]
    if repo == "mus-polar3d":      # AttentionU2Net: images, P[..., 1:5], enhanced_images
        x = np.concatenate([image, _f32(P[:, :, 1:5]).transpose(2, 0, 1), _f32(m["enhanced_images"]).transpose(2, 0, 1)])
    elif repo == "my-net":         # SPW: images, P[..., 1:5], viewing encoding, enhanced_images
        x = np.concatenate([image, _f32(P[:, :, 1:5]).transpose(2, 0, 1), _f32(viewing_encoding(h, w)),
                            _f32(m["enhanced_images"]).transpose(2, 0, 1)])
    else:                          # UD-SfPNet / Mamba-SfP: images, P[..., 1:4], IrawD, IrawS, viewing encoding
        x = np.concatenate([image, _f32(P[:, :, 1:4]).transpose(2, 0, 1), _f32(m["IrawD"])[None],
                            _f32(m["IrawS"])[None], _f32(viewing_encoding(h, w))])
    # the DeepSfP variant of every repository (commented out there): the three normal priors
    priors = np.concatenate([_f32(m[k]).transpose(2, 0, 1) for k in ("Diffuse", "Specular1", "Specular2")])
    assert image.shape[0] == 4 and gt.shape[0] == 3 and clean.shape == image.shape and priors.shape[0] == 9
    return {"input": x, "ground_truth": gt, "mask": mask, "CleanWater": clean, "priors": priors}


def random_crop(item: dict, size: int, rng, tries: int = 20000) -> dict:
    """RandomCrop: draw windows until the mask covers more than half of one."""
    h, w = item["mask"].shape
    for _ in range(tries):
        r, c = rng.integers(0, h - size + 1), rng.integers(0, w - size + 1)
        win = item["mask"][r:r + size, c:c + size]
        if win.sum() / (size * size) > 0.5:
            return {k: (v[..., r:r + size, c:c + size]) for k, v in item.items()}
    raise AssertionError("no crop window with more than half of it on the mask")


def read_rows(csv_file: str) -> list[str]:
    with open(csv_file, newline="") as f:
        rows = list(csv.reader(f))
    assert rows[0] == ["name"]
    return [r[0] for r in rows[1:]]


@pytest.fixture(scope="module")
def twin(tmp_path_factory, variant, quick_scene, cli):
    out = tmp_path_factory.mktemp("twin") / "ds"
    r = cli(["sweep", "--scene", str(quick_scene), "--objects", "sphere,vase,torus", "--views", "front",
             "--doses", "0,40", "--width", "32", "--height", "27", "--spp", "4",
             "--split", "1:1:1", "--seed", "3", "--exr", "--out", str(out)])
    assert r.exit_code == 0, r.output
    return out


@pytest.mark.slow
@pytest.mark.parametrize("repo", list(CONFIG_PATHS))
def test_export_tree_loads_through_each_repositorys_loader(twin, tmp_path, monkeypatch, repo, cli):
    tree = tmp_path / "clone"
    r = cli(["export", "--dataset", str(twin), "--for", repo, "--out", str(tree)])
    assert r.exit_code == 0, r.output
    monkeypatch.chdir(tree)  # the repositories run train.py from their root
    csv_pat, root_dir = CONFIG_PATHS[repo]
    rng = np.random.default_rng(0)
    seen = set()
    for split in ("train", "val", "test"):
        rows = read_rows(csv_pat.format(split))
        assert rows and all(n.endswith(".mat") and not n.endswith("_0.mat") for n in rows)
        for row in rows:
            assert Path(root_dir, row).is_symlink()
            item = load_item(repo, root_dir, row)
            assert item["input"].shape[0] == IN_CHANNELS[repo] and item["input"].dtype == np.float32
            assert set(np.unique(item["mask"])) <= {0.0, 1.0}
            crop = random_crop(item, 8, rng)   # the authors' 256 px rule, scaled to the tiny frame
            assert crop["input"].shape[1:] == (8, 8)
            seen.add(row)
    assert len(seen) == 3


@pytest.mark.slow
def test_export_refuses_real_files_and_bad_input(twin, tmp_path, cli):
    tree = tmp_path / "clone"
    (tree / "Dataset" / "Baseline_Data").mkdir(parents=True)
    name = read_rows(str(twin / "train_list_withoutcleanwater.csv"))[0]
    (tree / "Dataset" / "Baseline_Data" / name).write_bytes(b"real data")
    r = cli(["export", "--dataset", str(twin), "--for", "mamba-sfp", "--out", str(tree)])
    assert r.exit_code == 2 and "regular file" in r.output and r.output.count("\n") == 1
    assert not (tree / "Dataset" / "train_list.csv").exists()
    r = cli(["export", "--dataset", str(tmp_path / "nope"), "--for", "my-net", "--out", str(tree)])
    assert r.exit_code == 2 and "MuS-Polar3D_Mat" in r.output
    r = cli(["export", "--dataset", str(twin), "--for", "deepsfp", "--out", str(tree)])
    assert r.exit_code == 2


@pytest.mark.slow
def test_a_missing_key_fails_the_loader(twin, tmp_path):
    row = read_rows(str(twin / "train_list_withoutcleanwater.csv"))[0]
    m = scipy.io.loadmat(twin / "MuS-Polar3D_Mat" / row)
    for key in ("IrawD", "IrawS", "Diffuse", "Specular1", "Specular2", "images", "P", "mask"):
        arrays = {k: v for k, v in m.items() if not k.startswith("__") and k != key}
        scipy.io.savemat(tmp_path / row, arrays, do_compression=True)
        repos = ["ud-sfpnet"] if key in ("IrawD", "IrawS") else list(CONFIG_PATHS)
        for repo in repos:
            with pytest.raises(KeyError, match=key):
                load_item(repo, str(tmp_path), row)


@pytest.mark.slow
def test_mat_keys_dtypes_and_encodings(twin):
    for p in sorted((twin / "MuS-Polar3D_Mat").glob("*.mat")):
        m = scipy.io.loadmat(p)
        h, w = m["mask"].shape
        for k in ("IrawD", "IrawS", "AoLP", "AoLP_rad", "DoLP"):
            assert m[k].dtype == np.float32 and m[k].shape == (h, w) and np.isfinite(m[k]).all()
        for k in ("Diffuse", "Specular1", "Specular2"):
            assert m[k].dtype == np.float32 and m[k].shape == (h, w, 3)
            np.testing.assert_allclose(np.linalg.norm(m[k], axis=-1), 1.0, atol=1e-5)
        assert m["mask"].dtype == np.uint8 and set(np.unique(m["mask"])) <= {0, 1}
        assert 0.0 <= m["AoLP"].min() and m["AoLP"].max() < 1.0
        np.testing.assert_allclose(m["AoLP"] * np.pi, m["AoLP_rad"], atol=1e-6)
        s = polar.stokes_from_images(m["images"].astype(np.float64))
        np.testing.assert_allclose(m["IrawD"] + m["IrawS"], m["P"][..., 0], atol=1e-6)
        np.testing.assert_allclose(m["IrawD"], m["P"][..., 4], atol=1e-6)
        np.testing.assert_allclose(m["IrawS"], polar.dolp(s) * m["images"].mean(-1), atol=1e-6)


@pytest.mark.slow
def test_raw_folder_has_mask_normals_and_normal_exr(twin):
    for p in sorted((twin / "MuS-Polar3D_Mat").glob("*_0.mat")):
        name = p.stem
        raw = twin / "MuS-Polar3D_Raw" / name.rsplit("_", 1)[0]
        m = scipy.io.loadmat(p)
        for f in ("mask.png", "Normal_gt.png"):
            assert (raw / f).read_bytes() == (twin / "MuS-Polar3D_Pol" / name / f).read_bytes()
        assert np.array_equal(np.array(Image.open(raw / "Normal_gt.png")), m["I_Normal_gt"])
        ch = X.read_exr(raw / "normal.exr")
        assert set(ch) == {"R", "G", "B"} and all(v.dtype == np.float32 for v in ch.values())
        n = np.stack([ch["R"], ch["G"], ch["B"]], -1)
        mask = m["mask"].astype(bool)
        assert np.array_equal(np.round((n + 1) * 0.5 * 255).astype(np.uint8) * mask[..., None], m["I_Normal_gt"])
        assert (n[~mask] == 0).all() and np.allclose(np.linalg.norm(n[mask], axis=-1), 1, atol=1e-5)


@pytest.mark.slow
def test_stokes_exr_round_trip_equals_the_mat(twin):
    import json
    names = sorted(p.stem for p in (twin / "MuS-Polar3D_Mat").glob("*.mat"))
    assert sorted(p.stem for p in (twin / "MuS-Polar3D_EXR").glob("*.exr")) == names
    for name in names:
        m = scipy.io.loadmat(twin / "MuS-Polar3D_Mat" / f"{name}.mat")
        side = json.loads((twin / "MuS-Polar3D_Mat" / f"{name}.json").read_text())
        ch = X.read_exr(twin / "MuS-Polar3D_EXR" / f"{name}.exr")
        assert set(ch) == {"S0", "S1", "S2", "S3", "Z", "N.X", "N.Y", "N.Z", "mask"}
        mask = m["mask"].astype(bool)
        assert np.array_equal(ch["mask"].astype(bool), mask)
        assert np.array_equal(ch["Z"], m["depth"])
        n = np.stack([ch["N.X"], ch["N.Y"], ch["N.Z"]], -1)
        assert np.array_equal(np.round((n + 1) * 0.5 * 255).astype(np.uint8) * mask[..., None], m["I_Normal_gt"])
        S = np.stack([ch[k] for k in X.STOKES_CHANNELS], -1).astype(np.float64)
        sensor = side["sensor"]
        er = [float(e) for e in sensor["extinction_ratio"]]
        imgs = np.clip(sensor["gain_per_radiance"] * camera.micropolarizer_images(S, er), 0, 1)
        np.testing.assert_allclose(imgs, m["images"], atol=2e-6)


@pytest.mark.slow
def test_full_size_crop_rule_on_a_synthetic_sample(tmp_path):
    """The real 256 x 256 rule needs frames of at least 256 px: a synthetic sample through the writer."""
    from simscatter.capture import Capture
    from simscatter.render.groundtruth import GroundTruth
    from simscatter.writers.mus_polar3d import write_sample
    h, w = 264, 300
    rows, cols = np.mgrid[0:h, 0:w]
    mask = (rows - 130) ** 2 + (cols - 150) ** 2 < 125 ** 2
    rng = np.random.default_rng(1)
    imgs = rng.uniform(0.05, 0.9, (h, w, 4)).astype(np.float32)
    nz = np.where(mask, 1.0, 0.0)
    normal = np.stack([np.zeros((h, w)), np.zeros((h, w)), nz], -1).astype(np.float32)
    gt = GroundTruth(mask, normal, np.where(mask, 0.5, 0.0).astype(np.float32))
    meta = {"material": {"ior": 1.5}, "scene": {"tank": {"water_ior": 1.333}}}
    cap = Capture("Disk_front_1", imgs, imgs, gt, meta)
    write_sample(tmp_path, cap)
    root = str(tmp_path / "MuS-Polar3D_Mat")
    for repo in CONFIG_PATHS:
        crop = random_crop(load_item(repo, root, "Disk_front_1.mat"), 256, np.random.default_rng(2))
        assert crop["input"].shape == (IN_CHANNELS[repo], 256, 256) and crop["mask"].sum() / 65536 > 0.5


def test_mosaic_stokes_go_to_the_images_size_as_block_means():
    s = np.arange(4 * 6 * 4, dtype=float).reshape(4, 6, 4)
    out = X.block_mean(s, (2, 3))
    assert out.shape == (2, 3, 4)
    np.testing.assert_allclose(out[1, 2], s[2:4, 4:6].mean(axis=(0, 1)))
    assert X.block_mean(s, (4, 6)) is s
    with pytest.raises(ValueError):
        X.block_mean(s, (3, 3))
    with pytest.raises(ValueError, match="non-finite"):
        X.write_exr(Path("/nonexistent/x.exr"), {"S0": np.full((2, 2), np.nan)})


def test_export_warns_about_empty_lists_and_images_smaller_than_the_crops(tmp_path, cli):
    ds = tmp_path / "ds"
    (ds / "MuS-Polar3D_Mat").mkdir(parents=True)
    for name, h, w in (("Ball_front_1", 120, 160), ("Big_front_1", 300, 320)):
        scipy.io.savemat(ds / "MuS-Polar3D_Mat" / f"{name}.mat", {"images": np.zeros((h, w, 4), np.float32)})
    for split, rows in (("all", ["Ball_front_1.mat", "Big_front_1.mat"]), ("train", ["Ball_front_1.mat", "Big_front_1.mat"]),
                        ("val", []), ("test", [])):
        (ds / f"{split}_list_withoutcleanwater.csv").write_text("name\n" + "".join(f"{r}\n" for r in rows))
    r = cli(["export", "--dataset", str(ds), "--for", "mus-polar3d", "--out", str(tmp_path / "t")])
    assert r.exit_code == 0, r.output
    warn = [ln for ln in r.output.splitlines() if ln.startswith("simscatter: warning:")]
    assert len(warn) == 3, r.output
    assert "the val list is empty" in warn[0] and "the test list is empty" in warn[1]
    assert "160x120 px (Ball_front_1.mat), smaller than the 256 px crops" in warn[2]
    (ds / "val_list_withoutcleanwater.csv").write_text("name\nBig_front_1.mat\n")
    (ds / "test_list_withoutcleanwater.csv").write_text("name\nBig_front_1.mat\n")
    (ds / "MuS-Polar3D_Mat" / "Ball_front_1.mat").unlink()
    for split in ("all", "train"):
        (ds / f"{split}_list_withoutcleanwater.csv").write_text("name\nBig_front_1.mat\n")
    r = cli(["export", "--dataset", str(ds), "--for", "mus-polar3d", "--out", str(tmp_path / "t")])
    assert r.exit_code == 0 and "warning" not in r.output, r.output


def test_mat_bytes_per_pixel_is_what_a_sample_holds(tmp_path):
    """The size said before a run (MAT_BYTES_PER_PX) is the sum of the written .mat's arrays."""
    from simscatter.writers.mus_polar3d import MAT_BYTES_PER_PX, mat_bytes
    from simscatter.capture import Capture
    from simscatter.render.groundtruth import GroundTruth
    h, w = 10, 12
    mask = np.zeros((h, w), bool)
    mask[3:7, 4:9] = True
    imgs = np.random.default_rng(0).uniform(0.05, 0.9, (h, w, 4)).astype(np.float32)
    normal = np.stack([np.zeros((h, w)), np.zeros((h, w)), mask * 1.0], -1).astype(np.float32)
    gt = GroundTruth(mask, normal, np.where(mask, 0.5, 0.0).astype(np.float32))
    cap = Capture("Disk_front_1", imgs, imgs, gt, {"material": {"ior": 1.5}, "scene": {"tank": {"water_ior": 1.333}}})
    arrays = scipy.io.loadmat(io.BytesIO(mat_bytes(cap)))
    nbytes = sum(v.nbytes for k, v in arrays.items() if not k.startswith("__"))
    assert nbytes == MAT_BYTES_PER_PX * 12 * 10


@pytest.mark.parametrize("mosaic,exr,separate", [(False, False, False), (True, True, True)])
def test_sample_bytes_bound_holds_for_incompressible_data(tmp_path, mosaic, exr, separate):
    """What a sweep checks the free space against (sample_bytes_bound) is at least what a sample of
    pure noise writes, every file counted (the truth maps too); less its fixed allowance it is
    within 1.3x of that."""
    from simscatter.capture import Capture
    from simscatter.render.groundtruth import GroundTruth
    from simscatter.writers.mus_polar3d import SAMPLE_OVERHEAD_BYTES, sample_bytes_bound, write_sample
    h, w = 96, 120
    rng = np.random.default_rng(5)
    mask = rng.uniform(size=(h, w)) < 0.5
    normal = rng.normal(size=(h, w, 3))
    normal = (normal / np.linalg.norm(normal, axis=-1, keepdims=True)).astype(np.float32)
    gt = GroundTruth(mask, normal, rng.uniform(0.1, 0.9, (h, w)).astype(np.float32))
    noise = lambda *shape: rng.uniform(0.0, 1.0, shape).astype(np.float32)  # noqa: E731
    meta = {"material": {"ior": 1.5}, "scene": {"tank": {"water_ior": 1.333}},
            **({"sensor": {"mosaic": "png12"}} if mosaic else {})}
    cap = Capture("Noise_front_1", noise(h, w, 4), noise(h, w, 4), gt, meta,
                  raw=noise(2 * h, 2 * w) if mosaic else None, stokes=noise(h, w, 4) if exr else None,
                  separation={"I_diffuse_render": noise(h, w, 4), "I_specular_render": noise(h, w, 4)} if separate else None)
    write_sample(tmp_path, cap, exr=exr)
    truth = mosaic   # the second case with every option: the oracle's truth maps too
    if truth:
        from simscatter.writers.truth import TruthMaps, write_truth
        write_truth(tmp_path, cap.name, TruthMaps(noise(h, w), noise(h, w), noise(h, w, 4), mask, noise(h, w)))
    written = sum(p.stat().st_size for p in tmp_path.rglob("*") if p.is_file())
    bound = sample_bytes_bound(w, h, mosaic=mosaic, exr=exr, truth=truth, separate=separate)
    assert written <= bound
    assert bound - SAMPLE_OVERHEAD_BYTES <= 1.3 * written


def test_the_mat_writer_is_matlab_v5_as_scipy_writes_it_and_reads_back_exactly():
    """With zlib at level 6 the .mat writer's bytes are scipy's compressed savemat (its timestamp
    aside); with the ISA-L deflate it uses, other bytes that scipy reads back as it reads its own file
    (a bool as uint8), and the same bytes on a second call."""
    from simscatter.writers.mus_polar3d import _MAT_HEADER, mat_v5_bytes
    rng = np.random.default_rng(1)
    arrays = {"images": rng.uniform(0, 1, (70, 90, 4)).astype(np.float32), "mask": rng.uniform(0, 1, (70, 90)) > 0.5,
              "I_Normal_gt": rng.integers(0, 255, (70, 90, 3), dtype=np.uint8), "depth": rng.uniform(0, 1, (70, 90))}
    buf = io.BytesIO()
    scipy.io.savemat(buf, arrays, do_compression=True, format="5")
    ref = bytearray(buf.getvalue())
    ref[:116] = _MAT_HEADER.ljust(116, b" ")
    assert mat_v5_bytes(arrays, zlib_level=6, threads=2) == bytes(ref)
    ours = mat_v5_bytes(arrays)
    assert ours != bytes(ref) and mat_v5_bytes(arrays, threads=1) == ours
    assert len(ours) < 0.9 * sum(v.nbytes for v in arrays.values())  # it does compress
    back, own = scipy.io.loadmat(io.BytesIO(ours)), scipy.io.loadmat(io.BytesIO(bytes(ref)))
    for k, v in arrays.items():
        assert back[k].dtype == own[k].dtype and np.array_equal(back[k], v), k


@pytest.mark.slow
def test_a_full_pitch_crop_sample_goes_through_every_loader(tmp_path, variant, quick_scene, cli):
    """A 256 x 256 crop of the full 1224 x 1024 frame: each repository's RandomCrop(256) loop takes
    it at once (its mask covers more than half of it), and export warns of nothing."""
    out = tmp_path / "ds"
    r = cli(["sweep", "--scene", str(quick_scene), "--objects", "vase", "--views", "front", "--doses", "0,30",
             "--width", "1224", "--height", "1024", "--spp", "1", "--crop", "256", "--split", "1:0:0",
             "--out", str(out)])
    assert r.exit_code == 0, r.output
    root = str(out / "MuS-Polar3D_Mat")
    for repo in CONFIG_PATHS:
        item = load_item(repo, root, "Vase_front_3.mat")
        assert item["input"].shape == (IN_CHANNELS[repo], 256, 256)
        assert item["mask"].sum() / 65536 > 0.5
        crop = random_crop(item, 256, np.random.default_rng(0), tries=1)   # the only window, kept at once
        assert crop["input"].shape[1:] == (256, 256)
    r = cli(["export", "--dataset", str(out), "--for", "ud-sfpnet", "--out", str(tmp_path / "t")])
    assert r.exit_code == 0 and "smaller than" not in r.output, r.output
