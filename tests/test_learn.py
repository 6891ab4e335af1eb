"""The baseline network (simscatter.learn, PyTorch on the CPU): the U-Net at any size, the losses
against closed forms and scikit-image, the crop rule, training that lowers its loss, bitwise
determinism and resume, the weights file's round trip, scoring it with ``simscatter evaluate``,
refusals of bad weights and datasets, and every other command without torch.

These tests need torch (``pip install -e '.[learn]'``): without it they fail, they do not skip."""
import csv
import json
import os
import re
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
import scipy.io

import torch  # no torch is a failure of this file, never a skip

# one thread: the tests' networks are tiny, and on 2 cores shared with pytest -n 2 torch's two threads
# wait for each other (the file ran 2x slower with them under load)
torch.set_num_threads(1)

from simscatter import polar
from simscatter.config import SpecError
from simscatter.learn import INSTALL_HINT
from simscatter.learn import data as D
from simscatter.learn.__main__ import main as learn_main
from simscatter.learn.infer import load_weights
from simscatter.learn.losses import descatter_loss, normal_loss, ssim, total_variation
from simscatter.learn.model import DEFAULT_DEPTH, DEFAULT_WIDTH, UNet, parameter_count
from simscatter.learn.train import checkpoint_path, train

ROOT = Path(__file__).resolve().parent.parent
TINY_NET = {"width": 8, "depth": 2}


# ------------------------------------------------------------------------------------------ data sets


def write_synthetic(root: Path, n: int = 6, h: int = 48, w: int = 48, seed: int = 0, drop=()) -> Path:
    """n turbid samples <Ball{i}>_front_1 (a lit, polarizing hemisphere in veiling light) with split
    lists; ``drop``: .mat keys left out."""
    rng = np.random.default_rng(seed)
    mats = root / "MuS-Polar3D_Mat"
    mats.mkdir(parents=True)
    yy, xx = np.mgrid[0:h, 0:w].astype(np.float64)
    names = []
    for i in range(n):
        r = rng.uniform(0.3, 0.45) * min(h, w)
        cy, cx = rng.uniform(r, h - r), rng.uniform(r, w - r)
        nx, ny = (xx - cx) / r, -(yy - cy) / r
        mask = nx ** 2 + ny ** 2 < 0.95
        nz = np.sqrt(np.clip(1 - nx ** 2 - ny ** 2, 0, 1))
        n_cam = np.where(mask[..., None], np.stack([nx, ny, nz], -1), 0.0)
        s0 = np.where(mask, 0.2 + 0.6 * nz * rng.uniform(0.7, 1.0), 0.02)
        dop = np.where(mask, 0.3 * (1 - nz), 0.0)
        az = np.arctan2(ny, nx)
        clean = polar.four_angles(np.stack([s0, s0 * dop * np.cos(2 * az), s0 * dop * np.sin(2 * az)], -1))
        t = rng.uniform(0.4, 0.8)
        images = clean * t + polar.four_angles(np.array([0.5, 0.1, 0.05])) * (1 - t)
        enc = np.where(mask[..., None], np.round((n_cam + 1) / 2 * 255), 0).astype(np.uint8)
        d = {"images": images.astype(np.float32), "CleanWater": clean.astype(np.float32), "mask": mask,
             "I_Normal_gt": enc, "enhanced_images": images.astype(np.float32)}
        name = f"Ball{i}_front_1"
        scipy.io.savemat(mats / f"{name}.mat", {k: v for k, v in d.items() if k not in drop}, do_compression=True)
        names.append(name)
    for split, rows in (("train", names), ("val", names[:1]), ("test", [])):
        (root / f"{split}_list_withoutcleanwater.csv").write_text("name\n" + "".join(f"{x}.mat\n" for x in rows))
    return root


@pytest.fixture(scope="module")
def synthetic(tmp_path_factory):
    return write_synthetic(tmp_path_factory.mktemp("learn") / "syn")


@pytest.fixture(scope="module")
def rendered(tmp_path_factory, cli, quick_scene):
    """A tiny real sweep: sphere and vase, front, 0/30/60 ml, 48 x 40 px."""
    out = tmp_path_factory.mktemp("learn") / "sweep"
    r = cli(["sweep", "--scene", quick_scene, "--objects", "sphere,vase", "--views", "front", "--doses", "0,30,60",
             "--width", "48", "--height", "40", "--spp", "4", "--seed", "1", "--out", out])
    assert r.exit_code == 0, r.output
    return out


def _state(path):
    return torch.load(path, weights_only=True)["state_dict"]


def _one_error_line(text: str) -> str:
    lines = [ln for ln in text.splitlines() if ln.strip()]
    assert len(lines) == 1 and lines[0].startswith("simscatter: error: "), text
    return lines[0]


# ------------------------------------------------------------------------------------------ model, losses


def _double_conv(cin, cout):
    return 9 * cin * cout + 9 * cout * cout + 2 * 2 * cout  # two bias-free convs, two norms (scale, shift)


def test_unet_runs_any_size_and_counts_its_parameters():
    ch = [8 * 2 ** i for i in range(3)]
    want = _double_conv(7, ch[0]) + _double_conv(ch[0], ch[1]) + _double_conv(ch[1], ch[2])
    want += sum(4 * ch[i] * ch[i - 1] + ch[i - 1] + _double_conv(2 * ch[i - 1], ch[i - 1]) for i in (2, 1))
    want += ch[0] * 3 + 3
    torch.manual_seed(0)
    net = UNet(7, 3, width=8, depth=2).eval()
    assert parameter_count(net) == want
    with torch.inference_mode():
        for h, w in ((37, 53), (4, 4), (64, 48)):
            assert net(torch.rand(1, 7, h, w)).shape == (1, 3, h, w)
    # the count at the defaults, as docs/learning.md states it
    n = parameter_count(UNet(4, 4, DEFAULT_WIDTH, DEFAULT_DEPTH, residual=True))
    assert f"{n:,}" in (ROOT / "docs" / "learning.md").read_text()


def test_ssim_is_scikit_images_and_tv_and_cosine_losses_are_their_closed_forms():
    from skimage.metrics import structural_similarity
    rng = np.random.default_rng(3)
    a = rng.random((2, 3, 30, 41))
    b = np.clip(a + 0.1 * rng.standard_normal(a.shape), 0, 1)
    ref = np.mean([structural_similarity(a[i, c], b[i, c], data_range=1.0, gaussian_weights=True, sigma=1.5,
                                         use_sample_covariance=False) for i in range(2) for c in range(3)])
    assert float(ssim(torch.tensor(a), torch.tensor(b))) == pytest.approx(ref, abs=1e-12)
    assert float(ssim(torch.tensor(a), torch.tensor(a))) == pytest.approx(1.0, abs=1e-12)
    ramp = torch.arange(10.0).view(1, 1, 1, 10).expand(1, 1, 5, 10) * 0.1  # slope 0.1 along x, flat in y
    assert float(total_variation(ramp)) == pytest.approx(0.1)
    x = torch.full((1, 4, 16, 16), 0.5)
    assert float(descatter_loss(x, x)) == pytest.approx(0.0, abs=1e-6)
    assert float(descatter_loss(x, x + 0.1)) == pytest.approx(10 * 0.1 + (1 - float(ssim(x, x + 0.1))), abs=1e-6)
    n = torch.zeros(1, 3, 4, 4)
    n[:, 2] = 1.0
    mask = torch.zeros(1, 4, 4, dtype=torch.bool)
    mask[0, :2] = True
    pred = n.clone()
    pred[0, :, 2:] = torch.tensor([1.0, 0.0, 0.0]).view(3, 1, 1)  # wrong off the mask: not counted
    assert float(normal_loss(3.0 * pred, n, mask)) == pytest.approx(0.0, abs=1e-7)
    assert float(normal_loss(-pred, n, mask)) == pytest.approx(2.0)
    assert float(normal_loss(pred, n, mask & False)) == 0.0


def test_crop_rule_draws_windows_mostly_on_the_mask_else_the_best():
    mask = np.zeros((60, 80), bool)
    mask[10:40, 20:70] = True
    sat = D._sat(mask)
    seen = set()
    for s in range(200):
        r, c = D.crop_window(sat, 20, np.random.default_rng(s))
        assert mask[r:r + 20, c:c + 20].sum() * 2 > 400
        seen.add((r, c))
    assert len(seen) > 50  # uniform among the qualifying windows, not one
    assert D.crop_window(sat, 20, np.random.default_rng(5)) == D.crop_window(sat, 20, np.random.default_rng(5))
    small = np.zeros((60, 80), bool)
    small[30:35, 40:44] = True  # 20 px: no 20 x 20 window is half on it
    r, c = D.crop_window(D._sat(small), 20, np.random.default_rng(0))
    assert small[r:r + 20, c:c + 20].sum() == 20


# ------------------------------------------------------------------------------------------ training


def test_training_lowers_the_loss_for_both_tasks(synthetic, tmp_path):
    for task in ("descatter", "normals"):
        losses = train(synthetic, task, tmp_path / f"{task}.pt", epochs=8, batch=3, crop=32, seed=0,
                       log=lambda s: None, **TINY_NET)
        assert len(losses) == 8 and all(np.isfinite(losses))
        assert np.mean(losses[-2:]) < 0.9 * np.mean(losses[:2]), (task, losses)


def test_resume_and_extension_give_the_uninterrupted_weights_bit_for_bit(synthetic, tmp_path):
    kw = dict(batch=4, crop=32, seed=7, log=lambda s: None, **TINY_NET)
    full = tmp_path / "full.pt"
    train(synthetic, "descatter", full, epochs=2, **kw)

    cut = tmp_path / "cut.pt"

    def stop_after_first_epoch(line):
        raise KeyboardInterrupt

    with pytest.raises(KeyboardInterrupt):
        train(synthetic, "descatter", cut, epochs=2, **dict(kw, log=stop_after_first_epoch))
    assert checkpoint_path(cut).is_file() and not cut.exists()  # the epoch's checkpoint, no weights yet
    lines = []
    train(synthetic, "descatter", cut, epochs=2, **dict(kw, log=lines.append))
    assert lines[0].startswith(f"resuming from {checkpoint_path(cut)}: 1 of 2 epochs done") and len(lines) == 2
    a, b = _state(full), _state(cut)
    assert a.keys() == b.keys() and all(torch.equal(a[k], b[k]) for k in a)
    assert cut.read_bytes() == full.read_bytes()  # no time, host or path of the output in the file

    ext = tmp_path / "ext.pt"  # one finished epoch, then the same call with --epochs 2
    train(synthetic, "descatter", ext, epochs=1, **kw)
    assert not torch.equal(_state(ext)["head.weight"], a["head.weight"])
    train(synthetic, "descatter", ext, epochs=2, **kw)
    assert ext.read_bytes() == full.read_bytes()
    with pytest.raises(SpecError, match="different run"):  # another seed against that checkpoint
        train(synthetic, "descatter", ext, epochs=3, **dict(kw, seed=8))
    ck = checkpoint_path(ext)
    raw = bytearray(ck.read_bytes())
    raw[len(raw) // 2:len(raw) // 2 + 16] = bytes(16)
    ck.write_bytes(bytes(raw))
    with pytest.raises(SpecError, match=r"fails its CRC-32 check\); delete it to start over"):
        train(synthetic, "descatter", ext, epochs=3, **kw)
    assert ext.read_bytes() == full.read_bytes()  # refused before anything was written


def test_weights_round_trip_and_predict_whole_frames_bitwise(synthetic, tmp_path):
    d, n = tmp_path / "d.pt", tmp_path / "n.pt"
    train(synthetic, "descatter", d, epochs=1, batch=6, crop=32, seed=1, log=lambda s: None, **TINY_NET)
    train(synthetic, "normals", n, epochs=1, batch=6, crop=32, seed=1, log=lambda s: None, **TINY_NET)
    info = torch.load(d, weights_only=True)
    assert info["task"] == "descatter" and info["arch"]["width"] == 8 and info["training"]["seed"] == 1
    assert info["training"]["epochs_done"] == 1 and len(info["training"]["losses"]) == 1
    assert info["training"]["names"] == [f"Ball{i}_front_1" for i in range(6)]
    assert info["versions"]["torch"] == torch.__version__ and info["parameters"] > 0
    m = scipy.io.loadmat(synthetic / "MuS-Polar3D_Mat" / "Ball0_front_1.mat")
    frame = np.tile(m["images"], (2, 2, 1))[:77, :93]  # an odd size, not a multiple of 2^depth
    out1 = load_weights(d).predict(frame)
    out2 = load_weights(d, task="descatter").predict(frame)
    assert out1.shape == (77, 93, 4) and out1.dtype == np.float32
    assert out1.tobytes() == out2.tobytes()
    assert out1.min() >= 0 and out1.max() <= 1
    mask = np.tile(m["mask"], (2, 2))[:77, :93].astype(bool)
    nrm = load_weights(n).predict(frame, mask=mask)
    assert nrm.shape == (77, 93, 3) and np.array_equal(nrm, load_weights(n).predict(frame, mask=mask))
    np.testing.assert_allclose(np.linalg.norm(nrm[mask], axis=-1), 1.0, atol=1e-5)
    assert not nrm[~mask].any()
    with pytest.raises(SpecError, match="trained for normals, not descatter"):
        load_weights(n, task="descatter")


def test_the_command_line_trains_and_refuses_bad_input(synthetic, tmp_path, capsys):
    out = tmp_path / "cli.pt"
    assert learn_main(["train", "--dataset", str(synthetic), "--task", "normals", "--out", str(out), "--epochs", "2",
                       "--batch", "6", "--crop", "32", "--width", "8", "--depth", "2", "--seed", "3"]) == 0
    lines = capsys.readouterr().out.splitlines()
    assert re.fullmatch(r"epoch 1/2: loss \d+\.\d+ \(\d+\.\d s, [\d.]+ crops of 32 px per s\)", lines[0]), lines
    assert lines[-1].startswith(f"wrote {out} (2 epochs")
    assert torch.load(out, weights_only=True)["training"]["seed"] == 3
    for args, msg in ((["--task", "normals", "--epochs", "0"], "--epochs = 0"),
                      (["--task", "descatter", "--lr", "nan"], "--lr"),
                      (["--task", "descatter", "--split", "test"], "test split is empty"),
                      (["--task", "descatter", "--names", "Ball0_front_0"], "clean water"),
                      (["--task", "descatter", "--names", "Nope_front_1"], "not in MuS-Polar3D_Mat"),
                      (["--task", "descatter", "--init", str(out)], "trained for normals"),
                      (["--task", "sideways"], "invalid choice")):
        bad = tmp_path / "bad.pt"
        try:
            code = learn_main(["train", "--dataset", str(synthetic), "--out", str(bad), *args])
        except SystemExit as exc:  # argparse's own refusals exit from inside the parser
            code = exc.code
        assert code == 2, args
        assert msg in _one_error_line(capsys.readouterr().err)
        assert not bad.exists() and not checkpoint_path(bad).exists()


@pytest.mark.parametrize("drop, task, msg", [
    (("CleanWater",), "descatter", "'CleanWater'"),
    (("I_Normal_gt",), "normals", "'I_Normal_gt'"),
    (("mask",), "normals", "'mask'"),
])
def test_a_dataset_without_the_tasks_keys_is_refused(tmp_path, drop, task, msg):
    ds = write_synthetic(tmp_path / "ds", n=2, drop=drop)
    out = tmp_path / "w.pt"
    with pytest.raises(SpecError, match=msg) as e:
        train(ds, task, out, epochs=1, batch=2, crop=32, seed=0, log=lambda s: None, **TINY_NET)
    assert "\n" not in str(e.value)
    assert not out.exists() and not checkpoint_path(out).exists()
    with pytest.raises(SpecError, match="no such folder"):
        train(tmp_path / "missing", task, out, epochs=1, seed=0)


# ------------------------------------------------------------------------------------------ evaluate


def _rows(path):
    with open(path) as fh:
        return list(csv.DictReader(fh))


def test_evaluate_scores_learned_weights_beside_the_builtins(rendered, tmp_path, cli):
    d, n = tmp_path / "d.pt", tmp_path / "n.pt"
    train(rendered, "descatter", d, epochs=2, batch=4, crop=32, seed=0, log=lambda s: None, **TINY_NET)
    train(rendered, "normals", n, epochs=2, batch=4, crop=32, seed=0, log=lambda s: None, **TINY_NET)
    rep = tmp_path / "rep"
    r = cli(["evaluate", "--dataset", rendered, "--out", rep, "--method", "identity", "--method", f"learned:{d}",
             "--normals", "sfp", "--normals", f"learned:{n}", "--heatmaps", "0"])
    assert r.exit_code == 0, r.output
    img = [x for x in _rows(rep / "image_metrics.csv") if x["method"] == f"learned:{d}"]
    assert len(img) == 4 and all(x["status"] == "ok" for x in img)
    assert all(np.isfinite(float(x[k])) for x in img for k in ("psnr_mask_db", "psnr_frame_db", "ssim_frame"))
    nrm = [x for x in _rows(rep / "normal_metrics.csv") if x["predictor"] == f"learned:{n}"]
    assert {x["input"] for x in nrm} == {"identity", f"learned:{d}"} and len(nrm) == 8
    assert all(x["status"] == "ok" and 0 <= float(x["mae_deg"]) <= 180 for x in nrm)
    assert f"learned:{d}" in (rep / "report.md").read_text()


def test_bad_weights_are_refused_in_one_line_before_anything_is_written(rendered, tmp_path, cli):
    good = tmp_path / "d.pt"
    train(rendered, "descatter", good, epochs=1, batch=4, crop=32, seed=0, log=lambda s: None, **TINY_NET)
    (tmp_path / "garbage.pt").write_bytes(b"not a torch file\n" * 10)
    (tmp_path / "cut.pt").write_bytes(good.read_bytes()[:4000])
    damaged = bytearray(good.read_bytes())
    damaged[len(damaged) // 2:len(damaged) // 2 + 16] = bytes(16)  # inside a tensor: torch.load would not see it
    (tmp_path / "damaged.pt").write_bytes(bytes(damaged))
    torch.save({"weight": torch.zeros(3)}, tmp_path / "plain.pt")
    cases = [("--method", tmp_path / "missing.pt", "no such file"),
             ("--method", tmp_path / "garbage.pt", "not a PyTorch file"),
             ("--method", tmp_path / "cut.pt", "not a PyTorch file"),
             ("--method", tmp_path / "damaged.pt", "fails its CRC-32 check"),
             ("--method", tmp_path / "plain.pt", "not simscatter weights"),
             ("--normals", good, "trained for descatter, not normals (give it to --method)")]
    for flag, path, msg in cases:
        out = tmp_path / "rep"
        r = cli(["evaluate", "--dataset", rendered, "--out", out, "--method", "identity", flag, f"learned:{path}"])
        assert r.exit_code == 2, r.output
        line = _one_error_line(r.output)
        assert msg in line and str(path) in line
        assert not out.exists()


# ------------------------------------------------------------------------------------------ without torch


def test_every_other_command_works_without_torch_and_learning_says_how_to_install(synthetic, tmp_path, quick_scene):
    code = r"""
import json, sys
sys.modules["torch"] = None  # as if torch were not installed
from click.testing import CliRunner
import simscatter, simscatter.cli, simscatter.learn, simscatter.descatter.methods
from simscatter.learn.__main__ import main as learn_main
ds, out, scene = sys.argv[1:4]
res = {}
r = CliRunner().invoke(simscatter.cli.main, ["medium", "--scene", scene, "--doses", "0,30"])
res["medium"] = [r.exit_code, r.output]
r = CliRunner().invoke(simscatter.cli.main, ["evaluate", "--dataset", ds, "--out", out + "/ok", "--method", "identity",
                                             "--normals", "none", "--heatmaps", "0"])
res["evaluate"] = [r.exit_code, r.output]
r = CliRunner().invoke(simscatter.cli.main, ["evaluate", "--dataset", ds, "--out", out + "/no", "--method", "learned:x.pt"])
res["learned"] = [r.exit_code, r.output]
res["train"] = learn_main(["train", "--dataset", ds, "--task", "descatter", "--out", out + "/w.pt"])
res["torch_loaded"] = sys.modules["torch"] is not None
print(json.dumps(res))
"""
    p = subprocess.run([sys.executable, "-c", code, str(synthetic), str(tmp_path), str(quick_scene)],
                       capture_output=True, text=True, timeout=120, env=dict(os.environ, PYTHONWARNINGS="ignore"))
    assert p.returncode == 0, p.stderr[-2000:]
    res = json.loads(p.stdout.splitlines()[-1])
    assert res["medium"][0] == 0, res["medium"]
    assert res["evaluate"][0] == 0 and "evaluated 6 samples x 1 methods" in res["evaluate"][1], res["evaluate"]
    assert res["learned"][0] == 2 and _one_error_line(res["learned"][1]) == f"simscatter: error: {INSTALL_HINT}"
    assert res["train"] == 2 and _one_error_line(p.stderr) == f"simscatter: error: {INSTALL_HINT}"
    assert res["torch_loaded"] is False
    assert not (tmp_path / "no").exists() and not (tmp_path / "w.pt").exists()


def test_a_frame_larger_than_the_training_crop_is_predicted_in_overlapping_windows(synthetic, tmp_path):
    """The network sees windows of its training crop, as in training (GroupNorm normalises each input
    by itself); a window-sized frame is one window; the windows cover every pixel, the last flush."""
    from simscatter.learn.data import features
    from simscatter.learn.infer import _starts
    for size, n in ((93, 32), (64, 32), (1224, 256), (1024, 256), (40, 40)):
        s = _starts(size, n)
        assert s[0] == 0 and s[-1] == size - n and all(0 < b - a <= (3 * n) // 4 for a, b in zip(s, s[1:]))
    d = tmp_path / "d.pt"
    train(synthetic, "descatter", d, epochs=1, batch=6, crop=32, seed=1, log=lambda s: None, **TINY_NET)
    p = load_weights(d)
    assert p.window_px == 32
    m = scipy.io.loadmat(synthetic / "MuS-Polar3D_Mat" / "Ball0_front_1.mat")
    frame = np.tile(m["images"], (2, 2, 1))[:77, :93].astype(np.float32)
    whole = p.predict(frame[:32, :32])   # one window: the network's own output, clipped
    direct = np.clip(np.moveaxis(p._network(features(frame[:32, :32], "descatter")), 0, -1), 0, 1).astype(np.float32)
    assert np.array_equal(whole, direct)
    big = p.predict(frame)
    # away from other windows' reach, the top-left corner pixel is the first window's alone
    assert np.allclose(big[0, 0], whole[0, 0], atol=1e-6)
    assert big.shape == (77, 93, 4) and np.isfinite(big).all() and not np.array_equal(big[:32, :32], whole)
