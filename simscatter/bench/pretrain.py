"""``python -m simscatter.bench --pretrain``: pretraining throughput, full frames against full-pitch
crops, at the default (``dataset``) quality, with procedural objects.

Each setting runs ``pretrain`` (the plan and run of the CLI, in this process or a process pool) into
a temporary folder after a warm-up run of the same setting (kernels compiled, Mie tables cached);
samples per hour = turbid samples (each with its clean reference) / wall time; bytes per sample =
every file the set holds (clean references, meshes, lists included) / turbid samples. Prints
Markdown; the figures are recorded in BENCHMARKS.md. ``--sheet PATH`` also renders 16 procedural
objects' 256 x 256 crops in clean water and at 30 ml and writes them as one PNG.
"""
from __future__ import annotations

import os
import tempfile
import time
from pathlib import Path

import numpy as np

from .._paths import data_dir

SCENE = "mus_polar3d"
CROP = (256, 256)


def _pretrain(out: Path, count: int, doses_per_config: int, crop, seed: int, executor, objects: str):
    from ..config import load_scene
    from ..sweep.plan import parse_objects, plan_pretrain
    from ..sweep.run import run_plan
    scene = data_dir("scenes") / f"{SCENE}.toml"
    spec = load_scene(scene)
    plan = plan_pretrain(str(scene), parse_objects(objects, spec.object.material, seed), count=count,
                         base_overrides={"render.seed": seed}, global_seed=seed,
                         doses_per_config=doses_per_config, crop=crop)
    t0 = time.perf_counter()
    s = run_plan(plan, out, executor, progress=False)
    if s.failed:
        raise RuntimeError(f"{s.failed} samples failed: see {out / 'manifest.csv'}")
    return time.perf_counter() - t0


def _bytes(d: Path) -> int:
    return sum(p.stat().st_size for p in d.rglob("*") if p.is_file() and ".simscatter" not in p.parts)


def measure(kind: str, count: int, doses_per_config: int, executor, seed: int = 7) -> dict:
    """One setting: warm-up, then ``count`` turbid samples timed (wall and this process tree's CPU)."""
    crop = CROP if kind == "crops" else None
    with tempfile.TemporaryDirectory() as tmp:
        _pretrain(Path(tmp) / "warm", doses_per_config, doses_per_config, crop, seed + 1000, executor,
                  "procedural:1")
        c0 = _cpu()
        wall = _pretrain(Path(tmp) / "set", count, doses_per_config, crop, seed, executor, f"procedural:{count}")
        cpu = _cpu() - c0
        size = _bytes(Path(tmp) / "set")
    return {"kind": kind, "count": count, "doses_per_config": doses_per_config, "executor": executor.name,
            "wall_s": wall, "cpu_s": cpu, "samples_per_h": 3600.0 * count / wall, "bytes_per_sample": size / count}


def _cpu() -> float:
    t = os.times()
    return t.user + t.system + t.children_user + t.children_system


def contact_sheet(path: Path, n: int = 16, seed: int = 7) -> Path:
    """16 procedural objects (front view, 256 x 256 crops at the dataset preset): clean and 30 ml S0."""
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    import scipy.io

    from .._atomic import atomic_path
    from ..config import load_scene
    from ..sweep.executors import InProcess
    from ..sweep.plan import parse_objects, plan_sweep
    from ..sweep.run import run_plan
    scene = data_dir("scenes") / f"{SCENE}.toml"
    spec = load_scene(scene)
    objects = parse_objects(f"procedural:{n}", spec.object.material, seed)
    with tempfile.TemporaryDirectory() as tmp:
        out = Path(tmp) / "sheet"
        plan = plan_sweep(str(scene), objects, views=["front"], global_seed=seed,
                          base_overrides={"medium.dose_levels_ml": [0.0, 30.0], "render.seed": seed}, crop=CROP)
        s = run_plan(plan, out, InProcess(), progress=False)
        if s.failed:
            raise RuntimeError(f"{s.failed} samples failed: see {out / 'manifest.csv'}")
        cols = 8
        fig, axes = plt.subplots(2 * ((n + cols - 1) // cols), cols, figsize=(2.2 * cols, 4.6 * ((n + cols - 1) // cols)))
        for i, o in enumerate(objects):
            for j, k in enumerate((0, 3)):
                m = scipy.io.loadmat(out / "MuS-Polar3D_Mat" / f"{o.name}_front_{k}.mat")
                s0 = 0.5 * (m["images"][..., 0] + m["images"][..., 2])
                ax = axes[2 * (i // cols) + j, i % cols]
                ax.imshow(s0, cmap="gray", vmin=0.0, vmax=1.0, interpolation="nearest")
                ax.set_title(f"{o.name[4:]} {'clean' if k == 0 else '30 ml'}", fontsize=7)
        for ax in axes.ravel():
            ax.set_xticks([])
            ax.set_yticks([])
        fig.suptitle(f"{n} procedural objects (seed {seed}), front, 256x256 crops of the 1224x1024 frame, S0/2 = "
                     "(I0 + I90) / 2, dataset preset: clean water above, 30 ml below", fontsize=9)
        fig.tight_layout()
        with atomic_path(path) as p:
            fig.savefig(p, dpi=90, format="png")
        plt.close(fig)
    return path


def run(args) -> None:
    from ..simulate import backend
    from ..sweep import executors
    info = backend()
    one, pool = executors.InProcess(), executors.ProcessPool(2)
    settings = [("full frames", 2, 1, one), ("full frames", 6, 6, one),
                ("crops", 12, 1, one), ("crops", 24, 6, one), ("crops", 12, 1, pool), ("crops", 24, 6, pool)]
    rows = []
    for kind, count, dpc, ex in settings:
        rows.append(measure(kind, count, dpc, ex))
        r = rows[-1]
        print(f"- {kind}, {dpc} dose(s) per config, {ex.name}: {r['samples_per_h']:.0f} samples/h "
              f"({r['wall_s']:.0f} s wall for {count})", flush=True)
    print(f"\n## Pretraining throughput ({info.variant}, {executors.cores()} cores, dataset preset, procedural "
          "objects, 1224x1024 frame, crops 256x256)\n")
    print("| images | doses per config | executor | samples | wall s | CPU s | samples / h | MB per sample |")
    print("|---|---|---|---|---|---|---|---|")
    for r in rows:
        print(f"| {r['kind']} | {r['doses_per_config']} | {r['executor']} | {r['count']} | {r['wall_s']:.0f} | "
              f"{r['cpu_s']:.0f} | {r['samples_per_h']:.0f} | {r['bytes_per_sample'] / 1e6:.2f} |")
    full1 = next(r for r in rows if r["kind"] == "full frames" and r["doses_per_config"] == 1)
    crop1 = next(r for r in rows if r["kind"] == "crops" and r["doses_per_config"] == 1 and r["executor"] == one.name)
    best = max((r for r in rows if r["kind"] == "crops"), key=lambda r: r["samples_per_h"])
    print(f"\n5,000 samples of crops at the best setting ({best['doses_per_config']} doses per config, "
          f"{best['executor']}): {5000 / best['samples_per_h']:.1f} h, {5000 // best['doses_per_config']} distinct "
          f"objects with --objects procedural:{5000 // best['doses_per_config']} (one per configuration); "
          f"{5000 * best['bytes_per_sample'] / 1e9:.1f} GB\n")
    print(f"pretrain throughput: full frames {full1['samples_per_h']:.0f} samples/h, crops "
          f"{crop1['samples_per_h']:.0f} samples/h ({crop1['samples_per_h'] / full1['samples_per_h']:.1f}x)")
    if args.sheet:
        print(f"wrote {contact_sheet(Path(args.sheet))}")
