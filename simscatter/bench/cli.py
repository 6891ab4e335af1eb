"""``make bench``: one capture vs a naive capture, the time split, the noise of the design, the cost
of the polarizing Mie phase function, and the polarization of the veiling light per dose.

Naive capture = what a first attempt does: four renders with a ``polarizer`` sheet in front of the
camera (theta = -t), plus an ``aov`` render for normals and depth, each building its scene; same
scene, variant and spp. Both are timed after one warm-up run each (kernels compiled and cached).
Prints Markdown; the figures are recorded in BENCHMARKS.md.
"""
from __future__ import annotations

import argparse
import json
import subprocess
import sys
import tempfile
import time

import numpy as np

from .. import polar
from .._paths import data_dir
from ..capture import capture
from .._errors import ArgumentParser, exit_code_of_bad_input
from ..config import SpecError, load_scene, plain_render
from ..materials import load_material
from ..medium import coefficients
from ..simulate import Shot, backend


def _default_scene():
    """The default rig at 64 spp, never denoised: every figure here compares renders at equal samples."""
    return load_scene(data_dir("scenes") / "mus_polar3d.toml").with_overrides(plain_render(64))


def _polarizer_extra(shot: Shot, theta_deg: float) -> dict:
    """The naive capture's scene changes: plain volpath, a polarizer sheet just in front of the camera."""
    from ..simulate import polarizer_sheet
    return {"integrator": {"type": "volpath", "max_depth": shot.spec.render.max_depth},
            "analyzer": polarizer_sheet(shot.camera.origin_m[2] - 0.01, theta_deg, 0.005)}


def _naive(spec, material, dose_ml, spp, seed):
    from ..simulate import render_film
    t0 = time.perf_counter()
    shot = Shot(spec, material, "front", dose_ml)
    images = []
    for t in (0, 45, 90, 135):
        images.append(render_film(shot.scene(albedo=False, spp=spp, extra=_polarizer_extra(shot, -t)), seed))
    scene = shot.scene(albedo=False, spp=spp, extra={"integrator": {"type": "aov", "aovs": "nn:sh_normal,dd:depth"}})
    images.append(render_film(scene, seed))
    return time.perf_counter() - t0


def _efficiency(spec, material, dose_ml, spp):
    """Noise of I_0 at equal spp: from the Stokes render vs through a polarizer sheet (theta = 0).
    Returns (ours, naive) relative per-pixel noise over the whole frame."""
    from ..simulate import render_film
    from ..spectra import LUMINANCE
    shot = Shot(spec, material, "front", dose_ml)
    ours = shot.scene(albedo=False, spp=spp)
    a, b = (polar.four_angles(shot.render(ours, s))[..., 0] for s in (21, 22))
    naive = shot.scene(albedo=False, spp=spp, extra=_polarizer_extra(shot, 0.0))
    c, d = (render_film(naive, s) @ LUMINANCE for s in (21, 22))
    rel = lambda x, y: float(np.std(x - y) / np.sqrt(2) / max(x.mean(), 1e-12))
    return rel(a, b), rel(c, d)


def _ours(spec, material, dose_ml, seed, out):
    from ..writers.mus_polar3d import write_sample
    t0 = time.perf_counter()
    sample, _ = capture(spec, material, "front", dose_ml, k=3, seed=seed, with_clean=False)
    t1 = time.perf_counter()
    write_sample(out, sample)
    t = dict(sample.timings_s, write=time.perf_counter() - t1)
    t["total"] = time.perf_counter() - t0
    return t


def _rel_noise(imgs: np.ndarray, mask: np.ndarray) -> float:
    """Relative per-pixel noise of renders ``imgs`` (n >= 2, h, w) of one scene with different seeds:
    the per-pixel standard deviation over them, root mean square over ``mask``, over its mean."""
    return float(np.sqrt(imgs.var(axis=0, ddof=1)[mask].mean()) / max(imgs.mean(axis=0)[mask].mean(), 1e-12))


def _noise(spec, material, dose_ml, sampler, spp):
    """:func:`_rel_noise` of S0 at ``spp`` from two seeds, on the object and on the backdrop."""
    shot = Shot(spec.with_overrides({"render.sampler": sampler}), material, "front", dose_ml)
    scene = shot.scene(albedo=False, spp=spp)
    imgs = np.stack([shot.render(scene, seed)[..., 0] for seed in (11, 12)])
    mask = shot.trace(scene).mask
    return _rel_noise(imgs, mask), _rel_noise(imgs, ~mask)


#: integrators compared by ``--integrator``: (label, render.integrator, simscatter_tank switches)
INTEGRATORS = (("volpath", "volpath", None),
               ("tank, spectral MIS only", "tank", {"wall_nee": False}),
               ("tank, wall NEE only", "tank", {"spectral_mis": False}),
               ("tank", "tank", {}))


def _integrator_runs(spec, material, dose_ml, integrators, spp, seeds=(11, 12, 13, 14)):
    """S0 renders of ``seeds`` with each of ``integrators`` ((label, render.integrator, switches)),
    after a warm-up render each at the full sample count, taken in turns (seed by seed, every integrator
    once) so that the machine's slow and fast spells fall on all of them alike. Per label: wall-clock
    and CPU seconds per render, and per region (object, backdrop) the relative per-pixel noise
    (:func:`_rel_noise`), the same from each disjoint pair of seeds (``*_pairs``: the measurement's
    own spread) and the region means. CPU seconds (every thread of the process) stay comparable
    when other work shares the machine; wall-clock seconds do not."""
    from ..simulate import tank_integrator
    shots = {}
    for label, integrator, switches in integrators:
        shot = Shot(spec.with_overrides({"render.integrator": integrator}), material, "front", dose_ml)
        extra = {"integrator": tank_integrator(shot.spec, switches)} if switches else None
        scene = shot.scene(albedo=False, spp=spp, extra=extra)
        shot.render(scene, 1, spp)
        shots[label] = (shot, scene)
    imgs = {label: [] for label in shots}
    dt = dict.fromkeys(shots, 0.0)
    dc = dict.fromkeys(shots, 0.0)
    for seed in seeds:
        for label, (shot, scene) in shots.items():
            t0, c0 = time.perf_counter(), time.process_time()
            imgs[label].append(shot.render(scene, seed, spp)[..., 0])
            dt[label] += time.perf_counter() - t0
            dc[label] += time.process_time() - c0
    shot, scene = next(iter(shots.values()))
    mask = shot.trace(scene).mask
    runs = {}
    for label in shots:
        im = np.stack(imgs[label])
        out = {"s": dt[label] / len(seeds), "cpu_s": dc[label] / len(seeds)}
        for name, m in (("object", mask), ("backdrop", ~mask)):
            out[name] = _rel_noise(im, m)
            out[name + "_pairs"] = [_rel_noise(im[i:i + 2], m) for i in range(0, len(seeds) - 1, 2)]
            out["mean_" + name] = float(im.mean(axis=0)[m].mean())
        runs[label] = out
    return runs


def _integrator_bench(args) -> None:
    """simscatter_tank against volpath: time, noise and efficiency = 1 / (time x variance) per
    region (both estimators are unbiased, tests/test_tank.py, so the seed-to-seed variance is
    their MSE), and the share of each of its two techniques. The efficiencies in brackets come from
    each disjoint pair of seeds alone: how far one such measurement can move."""
    info = backend()
    spec = _default_scene().with_overrides({
        "render.width_px": args.width, "render.height_px": args.height, "camera.noise": "off"})
    material = load_material(spec.object.material)
    seeds = tuple(range(11, 11 + args.seeds))
    px = args.width * args.height
    print(f"## Integrator benchmark ({info.variant}, {info.threads} threads)\n")
    print(f"{args.width}x{args.height}, {args.spp} spp ({spec.render.sampler}), default rig, "
          f"{spec.object.shape} ({material.name}), front view, camera noise off; noise = relative per-pixel "
          f"std of S0 over {len(seeds)} seeds; efficiency = 1 / (CPU time x variance), relative to volpath (CPU "
          "seconds of the process, which stay comparable when other work shares the machine; the integrators' renders "
          "taken in turns, seed by seed); in brackets the efficiency from each disjoint pair of seeds alone\n")
    print("| dose ml | integrator | s per render | CPU s per render | M samples per CPU s | noise object | noise backdrop "
          "| efficiency object | efficiency backdrop | mean S0 object / backdrop |\n|---|---|---|---|---|---|---|---|---|---|")
    for dose in args.doses:
        runs = _integrator_runs(spec, material, dose, INTEGRATORS, args.spp, seeds)
        ref = runs["volpath"]
        for label, r in runs.items():
            cells = []
            for k in ("object", "backdrop"):
                eff = (ref["cpu_s"] * ref[k] ** 2) / (r["cpu_s"] * r[k] ** 2)
                pairs = [(ref["cpu_s"] * a ** 2) / (r["cpu_s"] * b ** 2) for a, b in zip(ref[k + "_pairs"], r[k + "_pairs"])]
                cells.append(f"{eff:.2f}x" + (f" ({', '.join(f'{e:.1f}' for e in pairs)})" if len(pairs) > 1 else ""))
            print(f"| {dose:g} | {label} | {r['s']:.2f} | {r['cpu_s']:.2f} | {px * args.spp / r['cpu_s'] / 1e6:.3f} | {r['object']:.3f} | "
                  f"{r['backdrop']:.3f} | {cells[0]} | {cells[1]} | "
                  f"{r['mean_object']:.4f} / {r['mean_backdrop']:.4f} |")
    print()


def _series_runs(spec, material, doses, spp, seeds, rows: int | None = None):
    """A pass over ``doses`` (the hero dose by region, and uniform) and each dose's own render,
    warm-up first, then in turns seed by seed (every other seed in the reverse order). Returns
    (runs, mask): per label ("pass", "uniform" and each dose) CPU and wall seconds per render and
    the S0 images (seed, dose, h, w); ``rows``: a full-width strip of that many rows (full pitch)."""
    shot = Shot(spec, material, "front", doses[0])
    mask = shot.trace(shot.scene(albedo=False, spp=1)).mask
    if rows:   # a crop of the frame: its own pixels (Mitsuba's film crop)
        top = (mask.shape[0] - rows) // 2
        spec = spec.with_overrides({"render.crop_px": [0, top, mask.shape[1], rows]})
        shot = Shot(spec, material, "front", doses[0])
        mask = mask[top: top + rows]
    def series(sc, seed):
        return Shot.render_series(sc, seed, spp)[..., 0]

    # label -> (scene, S0 images (doses, h, w) of a seed): the passes, then each dose's own render
    scenes = {"pass": (shot.series_scene(doses, spp=spp, mixture="regions"), series),
              "uniform": (shot.series_scene(doses, spp=spp, mixture="uniform"), series)}
    for d in doses:
        scenes[d] = (Shot(spec, material, "front", d).scene(spp=spp),
                     lambda sc, seed: Shot.render(sc, seed, spp)[None, ..., 0])
    for sc, render in scenes.values():   # warm-up: kernels compiled and cached
        render(sc, 1)
    runs = {label: {"s": 0.0, "cpu_s": 0.0, "img": []} for label in scenes}
    for i, seed in enumerate(seeds):
        # every other seed in the reverse order: a drift of the machine's speed within a round
        # falls on the passes and on the own renders alike
        for label, (sc, render) in (list(scenes.items()) if i % 2 == 0 else list(scenes.items())[::-1]):
            t0, c0 = time.perf_counter(), time.process_time()
            img = render(sc, seed)
            runs[label]["s"] += (time.perf_counter() - t0) / len(seeds)
            runs[label]["cpu_s"] += (time.process_time() - c0) / len(seeds)
            runs[label]["img"].append(img)
    for r in runs.values():
        r["img"] = np.stack(r["img"])
    return runs, mask


def _series_table(runs, mask, doses) -> dict:
    """Per dose and region the relative noise of the pass and of the dose's own render, and the
    series efficiency = sum_d (t_d var_d) / (t_pass max_d var_pass,d) per region (variances of S0
    relative to its mean: every dose counts alike), of the pass and of the uniform mixture's."""
    p = runs["pass"]
    out = {"rows": [], "efficiency": {}, "efficiency_uniform": {}}
    for name, m in (("object", mask), ("backdrop", ~mask)):
        sep = sum(runs[d]["cpu_s"] * _rel_noise(runs[d]["img"][:, 0], m) ** 2 for d in doses)
        for key, r in (("efficiency", p), ("efficiency_uniform", runs["uniform"])):
            worst = max(_rel_noise(r["img"][:, i], m) ** 2 for i in range(len(doses)))
            out[key][name] = sep / (r["cpu_s"] * worst)
    for i, d in enumerate(doses):
        out["rows"].append({"dose_ml": d, "cpu_s": runs[d]["cpu_s"],
                            **{f"{k}_{name}": _rel_noise(img, m) for name, m in (("object", mask), ("backdrop", ~mask))
                               for k, img in (("pass", p["img"][:, i]), ("own", runs[d]["img"][:, 0]))},
                            "mean_pass": float(p["img"][:, i].mean()), "mean_own": float(runs[d]["img"][:, 0].mean())})
    out["pass_cpu_s"], out["uniform_cpu_s"] = p["cpu_s"], runs["uniform"]["cpu_s"]
    return out


def _series_bench(args) -> None:
    """``--series``: every turbid dose of an object-view from one pass against six renders."""
    info = backend()
    doses = args.series_doses
    spec = _default_scene().with_overrides({"camera.noise": "off"})
    material = load_material(spec.object.material)
    seeds = tuple(range(11, 11 + args.seeds))
    print(f"## Dose series in one pass ({info.variant}, {info.threads} threads)\n")
    print(f"Default rig, {spec.object.shape} ({material.name}), front view, camera noise off, {args.spp} spp, "
          f"doses {', '.join(f'{d:g}' for d in doses)} ml; noise = relative per-pixel std of S0 over {len(seeds)} seeds; "
          "series efficiency = sum over doses of (CPU s x variance) of their own renders / (CPU s of the pass x "
          "the worst dose's variance in it); the pass draws its hero dose by region (docs/dose-series.md), "
          "beside it the same pass with the hero dose uniform; renders in turns, seed by seed, after a warm-up each\n")
    results = {}
    frames = [("small", {"render.width_px": args.width, "render.height_px": args.height}, None)]
    if args.strip_rows:
        frames.append(("strip", {}, args.strip_rows))
    for label, ovr, rows in frames:
        sp = spec.with_overrides(ovr)
        runs, mask = _series_runs(sp, material, doses, args.spp, seeds, rows)
        tab = _series_table(runs, mask, doses)
        results[label] = tab
        size = f"{sp.width_px}x{rows} strip (full pixel pitch)" if rows else f"{sp.width_px}x{sp.height_px}"
        print(f"### {size}: pass {tab['pass_cpu_s']:.2f} CPU s against {sum(r['cpu_s'] for r in tab['rows']):.2f} "
              f"for the {len(doses)} renders; efficiency object {tab['efficiency']['object']:.2f}x, backdrop "
              f"{tab['efficiency']['backdrop']:.2f}x (the hero dose uniform: {tab['uniform_cpu_s']:.2f} CPU s, "
              f"{tab['efficiency_uniform']['object']:.2f}x, {tab['efficiency_uniform']['backdrop']:.2f}x)\n")
        print("| dose ml | own render CPU s | noise object own / pass | noise backdrop own / pass | mean S0 own / pass |\n"
              "|---|---|---|---|---|")
        for r in tab["rows"]:
            print(f"| {r['dose_ml']:g} | {r['cpu_s']:.2f} | {r['own_object']:.3f} / {r['pass_object']:.3f} | "
                  f"{r['own_backdrop']:.3f} / {r['pass_backdrop']:.3f} | {r['mean_own']:.4f} / {r['mean_pass']:.4f} |")
        print()
    e = results["small"]["efficiency"]
    print(f"series efficiency: object {e['object']:.2f}x, backdrop {e['backdrop']:.2f}x")


def _phase_cost_child(spec, material, dose_ml, seed, reps: int = 3) -> dict:
    """Seconds of a capture with the scene's phase model: after a warm-up, the fastest of ``reps``."""
    best = {}
    for r in range(reps + 1):
        t0 = time.perf_counter()
        sample, _ = capture(spec, material, "front", dose_ml, k=3, seed=seed)
        t = dict(sample.timings_s, total=time.perf_counter() - t0)
        if r and t["total"] < best.get("total", np.inf):
            best = t
    return best


def _phase_cost(args) -> dict:
    """{model: capture timings}, each model in its own process: Dr.Jit traces every live phase
    function instance into a kernel's dispatch, so a Mie instance alive in the same process slows
    the hg render down (measured: hg 1.7 s alone, 2.0 s beside a Mie scene, 128x107 at 64 spp)."""
    out = {}
    for model in ("hg", "mie"):
        cmd = [sys.executable, "-m", "simscatter.bench", "--width", str(args.width), "--height", str(args.height),
               "--spp", str(args.spp), "--dose-ml", str(args.dose_ml), "--phase-child", model]
        r = subprocess.run(cmd, capture_output=True, text=True, check=True)
        out[model] = json.loads(r.stdout.strip().splitlines()[-1])
    return out


def _veiling_dop(spec, material, dose_ml, seed) -> float:
    """Degree of linear polarization of the mean Stokes vector over the object-free pixels."""
    shot = Shot(spec, material, "front", dose_ml)
    scene = shot.scene(albedo=False)
    mask = shot.trace(scene).mask
    s = shot.render(scene, seed, spec.render.spp)[~mask].mean(0)
    return float(np.hypot(s[1], s[2]) / max(s[0], 1e-12)), float(0.5 * np.degrees(np.arctan2(s[2], s[1])))


def _sweep_run(spec_path, overrides, executor, out, objects="sphere,vase", views=("front", "left")):
    from ..sweep.plan import parse_objects, plan_sweep
    from ..sweep.run import run_plan
    plan = plan_sweep(str(spec_path), parse_objects(objects, "resin"), views=list(views), base_overrides=overrides,
                      global_seed=1)
    t0 = time.perf_counter()
    s = run_plan(plan, out, executor, progress=False)
    assert s.failed == 0, s
    return time.perf_counter() - t0, s.total


def _reuse(spec, material, doses, seed) -> tuple[float, float]:
    """Seconds for one object-view's doses: every capture with its own clean render and ground truth
    (what `simscatter render` per dose does) vs the clean capture once, reused (what a sweep does)."""
    t0 = time.perf_counter()
    capture(spec, material, "front", 0.0, k=0, seed=seed)
    for k, d in enumerate(doses[1:], start=1):
        capture(spec, material, "front", d, k=k, seed=seed)
    t1 = time.perf_counter()
    ref, _ = capture(spec, material, "front", 0.0, k=0, seed=seed)
    for k, d in enumerate(doses[1:], start=1):
        capture(spec, material, "front", d, k=k, seed=seed, clean=ref)
    return t1 - t0, time.perf_counter() - t1


def _sweep_bench(args) -> None:
    """Sweep throughput: captures per hour (quick quality measured; the default quality extrapolated
    from the measured bench size by pixels x spp), the saving from reusing the clean capture and the
    ground truth across doses, 1 vs 2 workers, and the full twin's time on this machine."""
    from ..sweep import executors
    info = backend()
    scene = data_dir("scenes") / "mus_polar3d.toml"
    base = _default_scene()
    doses = list(base.medium.dose_levels_ml)
    spec = base.with_overrides({"render.width_px": args.width, "render.height_px": args.height,
                                "render.spp": args.spp})
    material = load_material(spec.object.material)
    _reuse(spec, material, doses[:2], 5)  # warm-up: kernels compiled, Mie tables cached
    naive, reused = _reuse(spec, material, doses, 5)
    n = len(doses)
    print(f"## Sweep benchmark ({info.variant}, {executors.cores()} cores)\n")
    print(f"### Reusing the clean capture and ground truth ({args.width}x{args.height}, {args.spp} spp, "
          f"one object-view, {n} doses)\n")
    print("| | seconds | per sample |\n|---|---|---|")
    print(f"| each dose renders its own clean reference and ground truth | {naive:.2f} | {naive / n:.2f} |")
    print(f"| clean + ground truth once, reused (sweep) | {reused:.2f} | {reused / n:.2f} |")
    print(f"\nsaving: **{1 - reused / naive:.0%}** of the object-view's time\n")
    qw, qh, qspp = args.quick_width, args.quick_height, args.quick_spp
    quick = dict(plain_render(qspp), **{"render.width_px": qw, "render.height_px": qh,
                                         "medium.dose_levels_ml": doses[:3]})
    rows = []
    with tempfile.TemporaryDirectory() as tmp:
        _sweep_run(scene, quick, executors.InProcess(), f"{tmp}/warm", "sphere", ("front",))
        for label, ex in (("1 worker, in-process, all cores to Dr.Jit", executors.InProcess()),
                          ("2 workers, process pool, cores/2 Dr.Jit threads each", executors.ProcessPool(2)),
                          ("2 workers, Dask LocalCluster, cores/2 threads each", executors.DaskExecutor(2))):
            try:
                sec, count = _sweep_run(scene, quick, ex, f"{tmp}/{len(rows)}")
            except Exception as exc:  # Dask not installed
                rows.append((label, None, str(exc)))
                continue
            rows.append((label, sec, count))
    print(f"### Workers (quick quality {qw}x{qh}, {qspp} spp; 2 objects x 2 views x {len(quick['medium.dose_levels_ml'])} "
          "doses; wall time including worker start-up and kernel compilation in each worker)\n")
    print("| executor | seconds | samples | captures / hour |\n|---|---|---|---|")
    for label, sec, count in rows:
        if sec is None:
            print(f"| {label} | - | - | {count} |")
        else:
            print(f"| {label} | {sec:.1f} | {count} | {3600 * count / sec:.0f} |")
    # per-sample time = fixed + per-(pixel x spp) cost, from the sweep path at two sizes (warm process)
    qspec = base.with_overrides({"render.width_px": qw, "render.height_px": qh, "render.spp": qspp})
    _reuse(qspec, material, doses[:2], 5)
    q_reused = _reuse(qspec, material, doses, 5)[1] / n
    per_sample = reused / n
    x1, x2 = qw * qh * qspp, args.width * args.height * args.spp
    slope = max((per_sample - q_reused) / max(x2 - x1, 1), 0.0)
    fixed = max(per_sample - slope * x2, 0.0)
    full_px = base.width_px * base.height_px * base.render.spp
    default_s = fixed + slope * full_px
    samples = 121 * 7
    print(f"\n### Full size ({base.width_px}x{base.height_px}, {base.render.spp} spp, undenoised), extrapolated\n")
    print(f"per sample on the sweep path (warm process, 7 doses): {q_reused:.3f} s at {qw}x{qh}, {qspp} spp "
          f"(**{3600 / q_reused:.0f} captures per hour**, quick quality) and {per_sample:.3f} s at "
          f"{args.width}x{args.height}, {args.spp} spp; a line through both (fixed {fixed:.3f} s + "
          f"{slope * 1e6:.3f} s per million pixel-samples) gives **{default_s:.0f} s per sample, "
          f"{3600 / default_s:.2f} captures per hour** at the default quality on this machine.\n")
    print(f"Full twin (121 object-views x 7 doses = {samples} samples): **{samples * default_s / 3600:.0f} h "
          f"({samples * default_s / 86400:.1f} days)** at the default quality on this machine; "
          f"{samples * q_reused / 3600:.2f} h at the quick quality ({qw}x{qh}, {qspp} spp).\n")


def _import(module: str):
    """A benchmark module of this package, imported when its mode runs (they import torch, render...)."""
    import importlib
    return importlib.import_module(f"{__package__}.{module}")


def parser() -> ArgumentParser:
    """The benchmarks' options: one mode flag (none: the capture benchmark) and its settings."""
    ap = ArgumentParser(prog="python -m simscatter.bench", description=__doc__.splitlines()[0])
    ap.add_argument("--width", type=int, default=256)
    ap.add_argument("--height", type=int, default=214)
    ap.add_argument("--spp", type=int, default=64)
    ap.add_argument("--dose-ml", type=float, default=30.0)
    ap.add_argument("--phase-child", choices=("hg", "mie"), help=argparse.SUPPRESS)
    ap.add_argument("--sweep", action="store_true", help="the sweep benchmark instead (reuse, workers, full twin)")
    ap.add_argument("--series", action="store_true",
                    help="a dose series (10-60 ml, or --doses) from one pass against a render per dose")
    ap.add_argument("--series-doses", type=lambda v: [float(x) for x in v.split(",")],
                    default=[10.0, 20.0, 30.0, 40.0, 50.0, 60.0], help="--series: the turbid doses [ml] of the pass")
    ap.add_argument("--strip-rows", type=int, default=0,
                    help="--series: also a full-width strip of this many rows at full pixel pitch (1224 px wide)")
    ap.add_argument("--integrator", action="store_true",
                    help="the integrator benchmark instead (simscatter_tank vs volpath, --doses)")
    ap.add_argument("--doses", type=lambda v: [float(x) for x in v.split(",")], default=[0.0, 30.0, 60.0])
    ap.add_argument("--seeds", type=int, default=4, help="--integrator: renders per integrator and dose (>= 2)")
    ap.add_argument("--quality", action="store_true",
                    help="the quality table instead: every setting and preset against the converged reference windows")
    ap.add_argument("--quality-reference", action="store_true",
                    help="render the converged reference windows (two halves each); with --record into render/data/, "
                         "else into --out")
    ap.add_argument("--windows", type=lambda v: [x for x in v.split(",") if x], default=None,
                    help="--quality, --quality-reference: the reference windows (default: all)")
    ap.add_argument("--quality-spps", type=lambda v: [int(x) for x in v.split(",")], default=None,
                    help="--quality: the sample counts tried (default 1,4,16,64,256), as the scene's sampler takes "
                         "them (stratified rounds 8 to 9)")
    ap.add_argument("--quality-probe-spp", type=int, default=4,
                    help="--quality: spp of the full-size capture that the time per capture is scaled from")
    ap.add_argument("--record", action="store_true",
                    help="--quality: write render/data/quality.json and denoise_bias.json (what later sidecars quote); "
                         "--quality-reference: write the windows into render/data/")
    ap.add_argument("--calibration", action="store_true",
                    help="calibrate on six twin-made sets with hidden constants (a sphere and a glazed sculpture)")
    ap.add_argument("--object-view", action="store_true",
                    help="one full-size object-view of the default rig (clean + 10-60 ml), stage by stage")
    ap.add_argument("--pretrain", action="store_true",
                    help="pretraining throughput instead: full frames against 256x256 crops (dataset preset)")
    ap.add_argument("--sheet", help="--pretrain: also write a contact sheet of 16 procedural objects' crops here (PNG)")
    ap.add_argument("--learn", action="store_true",
                    help="the learning benchmark instead: render, train and score the baseline U-Net (needs --out; "
                         "about 70-90 min on 2 cores)")
    ap.add_argument("--table3-sensitivity", action="store_true",
                    help="Table III's raw scores and DCP / Retinex margins against the rig's assumptions, one at a "
                         "time (textured objects, dataset preset, 160x134; ~1 min per setting on 2 cores)")
    ap.add_argument("--sensitivity-params",
                    help="--table3-sensitivity: the parameters moved, comma-separated (default: all of "
                         "ambient_share, backdrop, exposure, particle, phase, texture, size, frame)")
    ap.add_argument("--sensitivity-frame", metavar="WxH",
                    help="--table3-sensitivity: render and score every setting at this frame [px] instead of 160x134 "
                         "(the frame parameter is then left out unless named)")
    ap.add_argument("--match-raw", action="store_true",
                    help="--table3-sensitivity: also refit medium.concentration_scale per setting to the paper's raw "
                         "PSNR and give the margins there (a few sweeps more per setting)")
    ap.add_argument("--out", help="--learn: the folder for its data, weights and reports (rerun to resume); "
                                  "--quality-reference without --record: the folder for the windows' npz; "
                                  "--table3-sensitivity: keep the sweeps and the table there (rerun to resume)")
    ap.add_argument("--quick", action="store_true",
                    help="--learn, --object-view, --calibration, --table3-sensitivity: a tiny run (the tests')")
    ap.add_argument("--quick-width", type=int, default=64)
    ap.add_argument("--quick-height", type=int, default=54)
    ap.add_argument("--quick-spp", type=int, default=16)
    return ap


@exit_code_of_bad_input
def main(argv=None) -> int:
    args = parser().parse_args(argv)
    if args.seeds < 2:
        raise SpecError("--seeds must be at least 2 (the noise is the spread between seeds)")
    if args.quality_reference and not (args.record or args.out):
        raise SpecError("--quality-reference writes the shipped windows only with --record; else give --out DIR")
    if args.learn and not args.out:
        raise SpecError("--learn needs --out DIR (its data, weights and reports)")
    modes = {"sweep": lambda: _sweep_bench, "integrator": lambda: _integrator_bench, "series": lambda: _series_bench,
             "quality_reference": lambda: _import("quality").render_references, "quality": lambda: _import("quality").run,
             "object_view": lambda: _import("object_view").run, "calibration": lambda: _import("calibration").run,
             "pretrain": lambda: _import("pretrain").run, "learn": lambda: _import("learn").run,
             "table3_sensitivity": lambda: _import("table3_sensitivity").run}
    for flag, fn in modes.items():   # the first mode asked for
        if getattr(args, flag):
            fn()(args)
            return 0
    info = backend()
    spec = _default_scene().with_overrides(
        {"render.width_px": args.width, "render.height_px": args.height, "render.spp": args.spp})
    material = load_material(spec.object.material)
    seed = 5
    if args.phase_child:
        spec = spec.with_overrides({"medium.phase": args.phase_child})
        print(json.dumps(_phase_cost_child(spec, material, args.dose_ml, seed)))
        return 0
    with tempfile.TemporaryDirectory() as out:
        _ours(spec, material, args.dose_ml, seed, out)  # warm-up
        ours = _ours(spec, material, args.dose_ml, seed, out)
    _naive(spec, material, args.dose_ml, args.spp, seed)  # warm-up
    naive = _naive(spec, material, args.dose_ml, args.spp, seed)
    print(f"## Capture benchmark ({info.variant}, {info.threads} threads)\n")
    print(f"{args.width}x{args.height}, {args.spp} spp, default rig, {spec.object.shape} ({material.name}), "
          f"dose {args.dose_ml:g} ml, warm kernels\n")
    print("| stage | seconds | share |\n|---|---|---|")
    for k in ("scene_build", "stokes_render", "ground_truth", "write"):
        print(f"| {k} | {ours[k]:.3f} | {ours[k] / ours['total']:.1%} |")
    print(f"| **one capture** | {ours['total']:.3f} | |")
    print(f"| naive (4 polarizer renders + aov render) | {naive:.3f} | |")
    print(f"\nspeed-up: **{naive / ours['total']:.2f}x** (target >= 4x); "
          f"ground truth {ours['ground_truth'] / ours['total']:.1%} of the capture (target <= 5%)\n")
    n_ours, n_naive = _efficiency(spec, material, args.dose_ml, args.spp)
    eff = (naive / ours["total"]) * (n_naive / n_ours) ** 2
    print(f"noise of I_0 at {args.spp} spp: ours {n_ours:.3f}, through a polarizer {n_naive:.3f}; "
          f"at equal noise the speed-up is {eff:.2f}x (time x variance)\n")
    cost = _phase_cost(args)
    print(f"### Phase function cost ({args.dose_ml:g} ml; each model in its own process, fastest of 3 captures)\n")
    print("| phase | sample render s | clean render s | capture s |\n|---|---|---|---|")
    for model in ("hg", "mie"):
        c = cost[model]
        print(f"| {model} | {c['stokes_render']:.3f} | {c['clean_render']:.3f} | {c['total']:.3f} |")
    r_render = cost["mie"]["stokes_render"] / cost["hg"]["stokes_render"]
    r_cap = cost["mie"]["total"] / cost["hg"]["total"]
    print(f"\nMie / hg: capture (sample + clean reference) **{r_cap:.2f}x** (target <= 1.3x); "
          f"the turbid render alone **{r_render:.2f}x**\n")
    w, h, spp = max(4, args.width * 3 // 8), max(4, args.height * 3 // 8), 4 * args.spp
    vs = spec.with_overrides({"render.width_px": w, "render.height_px": h, "render.spp": spp})
    uniform = vs.with_overrides({"lighting.ceiling_radiance": 0.0, "lighting.radiance": 1.0})
    print(f"### Veiling light: DoP of the mean Stokes vector over object-free pixels ({w}x{h}, {spp} spp)\n")
    print("AoLP in degrees from image right; default stock, default rig (ceiling light) unless noted\n")
    print("| dose ml | NTU | mie | hg (unpolarized phase) | mie, uniform light only |\n|---|---|---|---|---|")
    for dose in vs.medium.dose_levels_ml[1:]:
        row = [_veiling_dop(vs, material, dose, seed), _veiling_dop(vs.with_overrides({"medium.phase": "hg"}),
               material, dose, seed), _veiling_dop(uniform, material, dose, seed)]
        print(f"| {dose:g} | {coefficients(vs, dose).ntu:.1f} | "
              + " | ".join(f"{d:.3f} (AoLP {a:+.0f})" for d, a in row) + " |")
    print()
    print(f"### Noise at {args.spp} spp (relative per-pixel std of S0, object / backdrop)\n")
    print("| sampler | clean water | " + f"{args.dose_ml:g} ml |\n|---|---|---|")
    for sampler in ("independent", "stratified"):
        c = _noise(spec, material, 0.0, sampler, args.spp)
        t = _noise(spec, material, args.dose_ml, sampler, args.spp)
        print(f"| {sampler} | {c[0]:.3f} / {c[1]:.3f} | {t[0]:.3f} / {t[1]:.3f} |")
    return 0
