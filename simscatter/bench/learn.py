"""``python -m simscatter.bench --learn --out DIR``: what the twin's data teaches a network.

Everything is rendered with the project's own commands (``simscatter pretrain`` / ``sweep`` run as
subprocesses) at the ``dataset`` preset, trained with :mod:`simscatter.learn` and scored with
:mod:`simscatter.descatter.evaluate` as ``table3`` scores (frame PSNR / SSIM against ``CleanWater``,
the mean over the 10-60 ml samples; mean angular error over the mask for normals). Three object
sets, disjoint, so no test object is ever seen in training:

- **P**, pretraining: ``procedural:N`` objects (catalogue of seed ``SEED_P``, entries 0..N-1) as
  256 x 256 full-pitch crops, ``pretrain --doses-per-config 6`` (pose, lighting, texture, material,
  doses drawn per configuration);
- **S**, the small set of other objects: the built-in sphere, torus and capsule, textured
  ("balanced"), three views, 10-60 ml, 256 x 256 crops;
- **T**, held out: the built-in vase and blob and two more procedural objects (catalogue entries N
  and N + 1, meshes exported as an objects folder), textured, front view, 10-60 ml, **full frames**
  (the paper's test protocol); and the same object-views as 256 x 256 crops at the ``dataset``
  preset and near-converged (``--spp 256``, same denoiser, same windows) for the preset experiment.

Networks (U-Net of :mod:`simscatter.learn`, descattering and normals each): pretrained on P;
fine-tuned from it on S; from scratch on S with the same steps as the fine-tune. The four lines:
``descatter`` and ``normals`` score the fine-tuned networks (with raw, DCP and physics SfP beside
them), ``pretrain`` compares scratch with fine-tuned, ``preset`` scores the fine-tuned networks on the
T crops at both qualities. DIR keeps the data, the weights and the reports: rerunning the same
command resumes (the sweeps and the training resume; finished steps are kept).
"""
from __future__ import annotations

import dataclasses
import json
import subprocess
import sys
import time
from dataclasses import dataclass
from pathlib import Path

import numpy as np

SEED_P, SEED_S, SEED_T = 101, 102, 103
DOSES = "0,10,20,30,40,50,60"


@dataclass(frozen=True)
class Settings:
    scene: str = "mus_polar3d"
    crop: str = "256"
    n_objects_p: int = 60          # procedural objects of P, one per configuration
    count_p: int = 360             # turbid samples of P (6 doses per configuration)
    small: str = "sphere,torus,capsule"
    small_views: str = "front,left,right"
    test: str = "vase,blob"
    test_procedural: int = 2
    doses: str = DOSES
    frame: tuple = ()              # (width, height) of the test frames; () = the scene's full frame
    spp: int | None = None         # None: the preset's
    converged_spp: int = 256
    epochs_p: int = 8
    epochs_s: int = 20
    batch: int = 8
    train_crop: int = 256
    width: int = 16                # 1.9 M parameters: 5.8 crops/s of 256 px on 2 cores, twice width 24's
    depth: int = 4
    workers: int = 2
    texture: str = "balanced"


FULL = Settings()
#: tests: the quick scene's 64 x 54 frame, crops of 16 x 16 (7% of it; 256 x 256 is 5% of the full frame)
QUICK = Settings(scene="quick", crop="16", n_objects_p=2, count_p=4, small="sphere", small_views="front",
                 test="vase", test_procedural=1, doses="0,30,60", spp=4, converged_spp=16, epochs_p=1, epochs_s=1,
                 batch=2, train_crop=16, width=4, depth=2, workers=1)


def _run(args: list, log) -> None:
    """A simscatter command in its own process (as a user runs it); its output on failure."""
    cmd = [sys.executable, "-m", "simscatter.cli"] + [str(a) for a in args]
    t0 = time.perf_counter()
    r = subprocess.run(cmd, capture_output=True, text=True)
    if r.returncode != 0:
        raise RuntimeError(f"{' '.join(cmd[2:])} failed ({r.returncode}):\n{r.stdout[-2000:]}\n{r.stderr[-2000:]}")
    log(f"  simscatter {' '.join(str(a) for a in args[:1])} ... {time.perf_counter() - t0:.0f} s")


def _scene_file(d: Path, st: Settings) -> Path:
    """The scene of S and T: the bench's base scene with a textured object."""
    p = d / "textured.toml"
    p.write_text(f'base = "{st.scene}"\nname = "learn_bench"\n\n[object]\ntexture = "{st.texture}"\n')
    return p


def _test_objects(d: Path, st: Settings) -> Path:
    """An objects folder of procedural catalogue entries N .. N + k - 1 (never in P), as mesh files."""
    from .. import procedural
    folder = d / "test_objects"
    folder.mkdir(parents=True, exist_ok=True)
    rows = ["file,material,name"]
    for e in procedural.catalogue(st.n_objects_p + st.test_procedural, SEED_P)[st.n_objects_p:]:
        path = folder / f"{e.name}.ply"
        if not path.exists():
            procedural.generate(e.generator, e.seed).mesh.export(path)
        rows.append(f"{path.name},{e.material},{e.name}")
    (folder / "objects.csv").write_text("\n".join(rows) + "\n")
    return folder


def render_data(d: Path, st: Settings, log=print) -> dict:
    """P, S, T (full frames), T (crops, dataset and near-converged) under ``d``; resumable."""
    d.mkdir(parents=True, exist_ok=True)
    scene = _scene_file(d, st)
    quality = ["--spp", st.spp] if st.spp else []
    par = ["--workers", st.workers, "--executor", "process"] if st.workers > 1 else []
    frame = ["--width", st.frame[0], "--height", st.frame[1]] if st.frame else []
    test_objs = f"{st.test},{_test_objects(d, st)}" if st.test_procedural else st.test
    out = {k: d / k for k in ("pretrain", "small", "test", "test_crops", "test_crops_converged")}
    log("rendering P (pretraining set)")
    _run(["pretrain", "--scene", st.scene, "--objects", f"procedural:{st.n_objects_p}", "--count", st.count_p,
          "--doses-per-config", 6 if st.count_p % 6 == 0 else 2, "--crop", st.crop, "--seed", SEED_P,
          "--split", "1:0:0", *quality, *par, "--out", out["pretrain"]], log)
    log("rendering S (small set)")
    _run(["sweep", "--scene", scene, "--objects", st.small, "--views", st.small_views, "--doses", st.doses,
          "--crop", st.crop, "--seed", SEED_S, "--split", "1:0:0", *quality, *par, "--out", out["small"]], log)
    log("rendering T (held-out objects, full frames)")
    _run(["sweep", "--scene", scene, "--objects", test_objs, "--views", "front", "--doses", st.doses,
          "--seed", SEED_T, "--split", "0:0:1", *quality, *frame, "--out", out["test"]], log)
    log("rendering T as crops (dataset preset, then near-converged)")
    for key, spp in (("test_crops", st.spp), ("test_crops_converged", st.converged_spp)):
        _run(["sweep", "--scene", scene, "--objects", test_objs, "--views", "front", "--doses", st.doses,
              "--crop", st.crop, "--seed", SEED_T, "--split", "0:0:1", *(["--spp", spp] if spp else []), *par,
              "--out", out[key]], log)
    return out


def train_all(data: dict, wdir: Path, st: Settings, log=print) -> dict:
    """The six networks (module docstring) under ``wdir``; resumable from their checkpoints."""
    from ..learn.train import train
    wdir.mkdir(parents=True, exist_ok=True)
    common = dict(batch=st.batch, crop=st.train_crop, log=lambda m: log(f"    {m}"))
    w = {}
    for task in ("descatter", "normals"):
        p = wdir / f"{task}_pretrained.pt"
        log(f"training {task} on P")
        train(data["pretrain"], task, p, epochs=st.epochs_p, seed=1, width=st.width, depth=st.depth, **common)
        log(f"fine-tuning {task} on S")
        train(data["small"], task, wdir / f"{task}_finetuned.pt", epochs=st.epochs_s, seed=2, init=p, **common)
        log(f"training {task} on S from scratch")
        train(data["small"], task, wdir / f"{task}_scratch.pt", epochs=st.epochs_s, seed=2, width=st.width,
              depth=st.depth, **common)
        w[task] = {k: wdir / f"{task}_{k}.pt" for k in ("pretrained", "finetuned", "scratch")}
    return w


def score(dataset: Path, methods: list[str], predictors: list[str], out: Path) -> dict:
    """{method: (PSNR dB, SSIM)} over the 10-60 ml samples, {predictor: mean angular error deg} on the
    raw images, and the number of objects."""
    from ..descatter import evaluate as ev
    from ..descatter.methods import load_method
    from ..descatter.sfp import PREDICTORS
    from ..table3 import rows_from
    ms = [load_method(m) for m in methods]
    res = ev.evaluate(dataset, ms, [], out / "descatter", heatmaps=0, log=lambda m: None)
    rows, _, _ = rows_from(res.image_rows, [m.name for m in ms])
    img = {r.method: (r.psnr_db, r.ssim) for r in rows}
    nrm = {}
    if predictors:
        res_n = ev.evaluate(dataset, [load_method("identity")], [load_method(p, PREDICTORS) for p in predictors],
                            out / "normals", heatmaps=0, log=lambda m: None)
        for p in predictors:
            vals = [r["mae_deg"] for r in res_n.normal_rows if r["predictor"] == p and r["status"] == "ok"]
            nrm[p] = float(np.mean(vals)) if vals else float("nan")
    objects = {r["object"] for r in res.image_rows}
    return {"images": img, "normals": nrm, "objects": len(objects)}


def run(args) -> dict:
    st = QUICK if args.quick else FULL
    d = Path(args.out)
    log = (lambda m: print(m, flush=True))
    t0 = time.perf_counter()
    data = render_data(d / "data", st, log)
    t_data = time.perf_counter() - t0
    w = train_all(data, d / "weights", st, log)
    t_train = time.perf_counter() - t0 - t_data
    D, N = w["descatter"], w["normals"]
    L = lambda p: f"learned:{p}"
    log("scoring")
    full = score(data["test"], ["identity", "dcp", L(D["finetuned"]), L(D["scratch"]), L(D["pretrained"])],
                 ["sfp", L(N["finetuned"]), L(N["scratch"]), L(N["pretrained"])], d / "reports" / "test")
    crops = score(data["test_crops"], [L(D["finetuned"])], [L(N["finetuned"])], d / "reports" / "test_crops")
    conv = score(data["test_crops_converged"], [L(D["finetuned"])], [L(N["finetuned"])],
                 d / "reports" / "test_crops_converged")
    t_all = time.perf_counter() - t0
    im, nm, k = full["images"], full["normals"], full["objects"]
    raw, dcp, ft = im["identity"], im["dcp"], im[L(D["finetuned"])]
    lines = [
        f"learn descatter: raw {raw[0]:.2f} dB / {raw[1]:.3f}, dcp {dcp[0]:.2f} / {dcp[1]:.3f}, "
        f"unet {ft[0]:.2f} / {ft[1]:.3f} on {k} held-out objects",
        f"learn normals: sfp {nm['sfp']:.1f} deg, unet {nm[L(N['finetuned'])]:.1f} deg on {k} held-out objects",
        f"learn pretrain: scratch {nm[L(N['scratch'])]:.1f} deg / {im[L(D['scratch'])][0]:.2f} dB, "
        f"pretrained {nm[L(N['finetuned'])]:.1f} deg / {ft[0]:.2f} dB",
        f"learn preset: dataset-test {crops['images'][L(D['finetuned'])][0]:.2f} dB / "
        f"{crops['normals'][L(N['finetuned'])]:.1f} deg, converged-test {conv['images'][L(D['finetuned'])][0]:.2f} dB / "
        f"{conv['normals'][L(N['finetuned'])]:.1f} deg",
    ]
    summary = {"settings": dataclasses.asdict(st), "seconds": {"data": t_data, "training": t_train, "total": t_all},
               "test_full_frames": _plain(full, L), "test_crops": _plain(crops, L), "test_crops_converged": _plain(conv, L),
               "lines": lines}
    (d / "summary.json").write_text(json.dumps(summary, indent=1, default=str) + "\n")
    print(f"\npretrained only (P, no fine-tuning): {nm[L(N['pretrained'])]:.1f} deg / "
          f"{im[L(D['pretrained'])][0]:.2f} dB; data {t_data / 60:.1f} min, training {t_train / 60:.1f} min, "
          f"total {t_all / 60:.1f} min; {d / 'summary.json'}\n")
    for line in lines:
        print(line)
    return summary


def _plain(res: dict, L) -> dict:
    """The scores with the weights' paths shortened to their file names."""
    def short(name):
        return name if not name.startswith("learned:") else "learned:" + Path(name[len("learned:"):]).name
    return {"images": {short(k): v for k, v in res["images"].items()},
            "normals": {short(k): v for k, v in res["normals"].items()}, "objects": res["objects"]}
