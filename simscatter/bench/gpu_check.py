"""``make gpu-check``: one short run that proves a variant (the CUDA one on a GPU) against LLVM.

Stages, each timed, with Dr.Jit's kernel counts (launches, kernels compiled, kernels loaded from
its disk cache: ``drjit.detail.launch_stats``):

1. the integrator's tests against ``volpath`` and the white furnace (tests/test_tank.py, in a
   child pytest with ``SIMSCATTER_VARIANT`` set to this variant);
2. region means (S0, S1, S2 over the object and the backdrop) of a fixed small render against the
   LLVM values stored in ``render/data/gpu_check_reference.json``: each within 3 standard errors of
   the difference, the standard errors from the spread over 16 seeds on either side (other seeds
   than the reference's, so that the check is a test on LLVM too);
3. a second capture with another dose, pose, view and seed compiles no new kernel (Dr.Jit's kernel
   history: every kernel it launches was launched by the first);
4. the integrator benchmark at one dose (:func:`simscatter.bench.cli._integrator_runs`);
5. one full-size capture (clean reference, sample, ground truth, written in the dataset layout),
   timed end to end with its stage split, samples per second and peak memory (Dr.Jit's allocation
   watermark: GPU memory on CUDA, host memory on LLVM, and the process's peak RSS).

Writes ``gpu_check_<variant>.json`` and ``gpu_check_<variant>.md`` (a section for BENCHMARKS.md) to
``--out`` and ends with one line ``gpu-check: <variant>: PASS|FAIL, full-size capture N s``.
``--quick`` shrinks the tests, the benchmark and the capture (the test suite runs it that way);
``--record`` (LLVM only) renders the stored seeds and rewrites the stored values.
"""
from __future__ import annotations

import contextlib
import datetime
import gc
import json
import os
import platform
import re
import resource
import shutil
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

from .._errors import ArgumentParser, exit_code_of_bad_input
from ..config import SpecError
from . import code_commit

ROOT = Path(__file__).resolve().parents[2]
STORED = ROOT / "simscatter" / "render" / "data" / "gpu_check_reference.json"
#: the fixed small render of the region means: default rig, front view, camera noise off
REF_SIZE_PX, REF_SPP, REF_DOSE_ML = (64, 54), 16, 30.0
REF_SEEDS, CHECK_SEEDS = range(1001, 1017), range(1, 17)
REGIONS, CHANNELS = ("object", "backdrop"), ("S0", "S1", "S2")
Z_MAX = 3.0
#: the volpath comparison and the furnace; --quick: the furnace and the 30 ml comparison only
TESTS = "white_furnace or unbiased_against_volpath"
QUICK_TESTS = "white_furnace or (unbiased_against_volpath and 30)"


def _default_spec(overrides: dict | None = None):
    from .._paths import data_dir
    from ..config import load_scene, plain_render
    spec = load_scene(data_dir("scenes") / "mus_polar3d.toml").with_overrides(plain_render(64))
    return spec.with_overrides(overrides) if overrides else spec


@contextlib.contextmanager
def kernel_counts(out: dict):
    """Fill ``out`` with the Dr.Jit launches, compiled kernels (hard misses), kernels loaded from
    the disk cache (soft misses) and wall seconds of the block."""
    from ..render.jitstats import launch_stats
    a, t0 = launch_stats(), time.perf_counter()
    try:
        yield out
    finally:
        b = launch_stats()
        out.update(seconds=time.perf_counter() - t0, launches=b[0] - a[0], loaded_from_disk=b[1] - a[1],
                   compiled=b[2] - a[2])


# -- 1. the integrator's tests -----------------------------------------------------------------
def run_tests(variant: str, quick: bool) -> dict:
    """tests/test_tank.py's volpath comparison and white furnace in a child pytest on ``variant``."""
    expr = QUICK_TESTS if quick else TESTS
    expected = 2 if quick else 5
    if not (ROOT / "tests" / "test_tank.py").is_file():
        return {"ok": False, "summary": f"no tests/test_tank.py under {ROOT} (run from a source checkout)"}
    cmd = [sys.executable, "-m", "pytest", "-q", "-p", "no:cacheprovider", "-p", "no:xdist",
           "tests/test_tank.py", "-k", expr]
    t0 = time.perf_counter()
    r = subprocess.run(cmd, cwd=ROOT, env=dict(os.environ, SIMSCATTER_VARIANT=variant),
                       capture_output=True, text=True)
    lines = [ln for ln in r.stdout.splitlines() if ln.strip()]
    summary = lines[-1] if lines else r.stderr.strip()[-200:]
    counts = {k: int(n) for n, k in re.findall(r"(\d+) (passed|failed|skipped|error|errors)", summary)}
    ok = r.returncode == 0 and counts.get("passed", 0) == expected and not counts.get("skipped")
    out = {"ok": ok, "selection": expr, "expected": expected, "counts": counts, "summary": summary,
           "seconds": time.perf_counter() - t0}
    if not ok:
        out["output_tail"] = r.stdout[-3000:]
    return out


# -- 2. region means against the LLVM reference ------------------------------------------------
def region_means(seeds) -> np.ndarray:
    """(len(seeds), regions, channels) means of S0, S1, S2 over the object and the backdrop of the
    fixed small render, one row per seed."""
    from ..materials import load_material
    from ..simulate import Shot
    spec = _default_spec({"render.width_px": REF_SIZE_PX[0], "render.height_px": REF_SIZE_PX[1],
                          "camera.noise": "off"})
    shot = Shot(spec, load_material(spec.object.material), "front", REF_DOSE_ML)
    scene = shot.scene(spp=REF_SPP)
    mask = shot.trace(scene).mask
    rows = []
    for seed in seeds:
        s = shot.render(scene, int(seed), REF_SPP)
        rows.append([[float(s[..., c][m].mean()) for c in range(len(CHANNELS))] for m in (mask, ~mask)])
    return np.array(rows)


def compare_means(values: np.ndarray, ref: dict) -> dict:
    """z = (mean - reference mean) / standard error of the difference, per region and channel."""
    m, se = values.mean(0), values.std(0, ddof=1) / np.sqrt(len(values))
    rm, rse = np.array(ref["mean"]), np.array(ref["standard_error"])
    z = (m - rm) / np.sqrt(se ** 2 + rse ** 2)
    table = {f"{r} {c}": {"mean": float(m[i, j]), "se": float(se[i, j]), "reference": float(rm[i, j]),
                          "reference_se": float(rse[i, j]), "z": float(z[i, j])}
             for i, r in enumerate(REGIONS) for j, c in enumerate(CHANNELS)}
    return {"ok": bool(np.all(np.isfinite(z)) and np.all(np.abs(z) < Z_MAX)), "max_abs_z": float(np.max(np.abs(z))),
            "regions": table}


def record_stored(info) -> dict:
    values = region_means(REF_SEEDS)
    ref = {"what": "region means of S0, S1, S2 (rows: object, backdrop) of simscatter.bench.gpu_check's fixed render",
           "scene": "scenes/mus_polar3d.toml, front view, camera noise off", "width_px": REF_SIZE_PX[0],
           "height_px": REF_SIZE_PX[1], "spp": REF_SPP, "dose_ml": REF_DOSE_ML, "seeds": list(REF_SEEDS),
           "variant": info.variant, "mitsuba": info.mitsuba_version, "drjit": info.drjit_version,
           "commit": code_commit(), "date": datetime.date.today().isoformat(),
           "mean": values.mean(0).tolist(), "standard_error": (values.std(0, ddof=1) / np.sqrt(len(values))).tolist(),
           "per_seed": values.tolist()}
    STORED.write_text(json.dumps(ref, indent=1) + "\n")
    return ref


# -- 3. no new kernel on a second capture ------------------------------------------------------
def second_capture_kernels(width_px: int = 32, height_px: int = 27, spp: int = 4, also: dict | None = None) -> dict:
    """Two captures of the default rig at a small frame, the second with another dose (30 -> 10 ml),
    object pose (yaw 0 -> 25 deg), view (front -> left) and seed (1 -> 2), and the spec overrides
    ``also`` (tests: a change that must compile). Returns the JIT kernels the second launched that
    the first did not (hash, operations): each would be a compile.
    Garbage is collected before each capture so that both see the same live Mitsuba objects (shape
    pointers reach simscatter_tank's kernel as literals: render/tank.py)."""
    from ..capture import capture
    from ..materials import load_material
    from ..render.jitstats import jit_kernels
    spec = _default_spec({"render.width_px": width_px, "render.height_px": height_px, "render.spp": spp})
    material = load_material(spec.object.material)
    runs = []
    for sp, view, dose, seed in ((spec, "front", 30.0, 1),
                                 (spec.with_overrides({"object.yaw_deg": 25.0, **(also or {})}), "left", 10.0, 2)):
        gc.collect()
        kernels = []
        with jit_kernels(kernels):
            capture(sp, material, view, dose, k=1, seed=seed)
        runs.append(kernels)
    first = {h for h, _ in runs[0]}
    new = sorted({(h, n) for h, n in runs[1] if h not in first})
    return {"ok": not new, "kernels_first": len(runs[0]), "kernels_second": len(runs[1]),
            "new_kernels": [{"hash": h, "operations": n} for h, n in new]}


# -- 4. the integrator benchmark ---------------------------------------------------------------
def integrator_bench(quick: bool, dose_ml: float = 30.0) -> dict:
    from .cli import INTEGRATORS, _integrator_runs
    from ..materials import load_material
    w, h, spp, n_seeds = (64, 54, 16, 2) if quick else (128, 107, 64, 4)
    spec = _default_spec({"render.width_px": w, "render.height_px": h, "camera.noise": "off"})
    runs = _integrator_runs(spec, load_material(spec.object.material), dose_ml, INTEGRATORS, spp,
                            tuple(range(11, 11 + n_seeds)))
    ref = runs["volpath"]
    for r in runs.values():   # on a GPU the CPU time says nothing: efficiency by wall-clock time
        r["m_samples_per_s"] = w * h * spp / r["s"] / 1e6
        for k in REGIONS:
            r[f"efficiency_{k}"] = (ref["s"] * ref[k] ** 2) / (r["s"] * r[k] ** 2)
    return {"width_px": w, "height_px": h, "spp": spp, "seeds": n_seeds, "dose_ml": dose_ml, "runs": runs}


# -- 5. the full-size capture ------------------------------------------------------------------
def full_capture(info, quick: bool, dose_ml: float = 30.0, seed: int = 5) -> dict:
    from ..capture import capture
    from ..render.jitstats import peak_memory_mib, reset_peak_memory
    from ..materials import load_material
    from ..writers.mus_polar3d import write_sample
    spec = _default_spec({"render.width_px": 128, "render.height_px": 107, "render.spp": 16} if quick else None)
    material = load_material(spec.object.material)
    reset_peak_memory()
    counts = {}
    with tempfile.TemporaryDirectory() as out, kernel_counts(counts):
        sample, clean = capture(spec, material, "front", dose_ml, k=3, seed=seed)
        t0 = time.perf_counter()
        for cap in (sample, clean):
            write_sample(out, cap)
        write_s = time.perf_counter() - t0
    stages = dict(sample.timings_s, write=write_s)
    stages["develop_and_rest"] = counts["seconds"] - sum(stages.values())
    w, h, spp = spec.width_px, spec.height_px, sample.metadata.get("spp", spec.render.spp)
    render_s = stages["clean_render"] + stages["stokes_render"]
    peak_mib, where = peak_memory_mib(info.variant)
    finite = all(np.all(np.isfinite(a)) for a in (sample.stokes, clean.stokes, sample.images, clean.images))
    return {"ok": bool(finite), "width_px": w, "height_px": h, "spp": int(spp), "dose_ml": dose_ml, "seed": seed,
            "total_s": counts["seconds"], "stages_s": stages, "samples": 2 * w * h * int(spp),
            "m_samples_per_s": 2 * w * h * int(spp) / render_s / 1e6,
            "peak_jit_memory_mib": peak_mib, "jit_memory": where,
            "peak_rss_mib": resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024,
            "kernels": {k: counts[k] for k in ("launches", "compiled", "loaded_from_disk")}}


# -- the report --------------------------------------------------------------------------------
def _device(info) -> str:
    if info.variant.startswith("cuda") and shutil.which("nvidia-smi"):
        r = subprocess.run(["nvidia-smi", "--query-gpu=name,memory.total", "--format=csv,noheader"],
                           capture_output=True, text=True)
        if r.returncode == 0 and r.stdout.strip():
            return r.stdout.strip().splitlines()[0]
    model = platform.processor() or platform.machine()
    with contextlib.suppress(OSError):
        for line in Path("/proc/cpuinfo").read_text().splitlines():
            if line.startswith("model name"):
                model = line.split(":", 1)[1].strip()
                break
    return f"{model}, {os.cpu_count()} cores, {info.threads} Dr.Jit threads"


def markdown(r: dict) -> str:
    t, m, k, b, c = r["tests"], r["region_means"], r["second_capture"], r["integrator_bench"], r["capture"]
    out = [f"### GPU check: {r['variant']} ({r['date']}, commit {r['commit']})\n",
           f"{r['device']}; Mitsuba {r['mitsuba']}, Dr.Jit {r['drjit']}; `{r['command']}`"
           f"{' (--quick: shrunk)' if r['quick'] else ''}, {r['total_s']:.0f} s in all: **{r['verdict']}**\n",
           "| check | result | s | launches / compiled / from disk |", "|---|---|---|---|"]

    def kc(x):
        return f"{x['launches']} / {x['compiled']} / {x['loaded_from_disk']}" if "launches" in x else ""
    out.append(f"| tests/test_tank.py: {t.get('selection', '')} | {t['summary']} | {t.get('seconds', 0):.0f} | |")
    if "regions" in m:
        worst = max(m["regions"].items(), key=lambda kv: abs(kv[1]["z"]))
        out.append(f"| region means vs LLVM ({REF_SIZE_PX[0]}x{REF_SIZE_PX[1]}, {REF_SPP} spp, {REF_DOSE_ML:g} ml, "
                   f"{len(CHECK_SEEDS)} seeds) | max abs z {m['max_abs_z']:.2f} ({worst[0]}: {worst[1]['mean']:.5f} vs "
                   f"{worst[1]['reference']:.5f}), {'PASS' if m['ok'] else 'FAIL'} | {m['kernels']['seconds']:.0f} | "
                   f"{kc(m['kernels'])} |")
    out.append(f"| second capture, other dose, pose, view, seed | {len(k['new_kernels'])} new kernels "
               f"({k['kernels_second']} launched) | {k['kernels']['seconds']:.0f} | {kc(k['kernels'])} |")
    for label, x in b["runs"].items():
        out.append(f"| integrator bench {b['dose_ml']:g} ml, {b['width_px']}x{b['height_px']}, {b['spp']} spp: {label} | "
                   f"{x['s']:.2f} s per render ({x['cpu_s']:.2f} CPU s), {x['m_samples_per_s']:.2f} M samples/s, efficiency vs volpath "
                   f"{x['efficiency_object']:.2f}x object / {x['efficiency_backdrop']:.2f}x backdrop | | |")
    out.append(f"| (integrator bench, all renders) | | {b['kernels']['seconds']:.0f} | {kc(b['kernels'])} |")
    split = ", ".join(f"{s} {v:.1f}" for s, v in c["stages_s"].items())
    out.append(f"| full-size capture {c['width_px']}x{c['height_px']}, {c['spp']} spp, {c['dose_ml']:g} ml "
               f"(clean + sample + ground truth + write) | {c['total_s']:.1f} s ({split}); "
               f"{c['m_samples_per_s']:.2f} M samples/s; peak {c['jit_memory']} memory (Dr.Jit) "
               f"{c['peak_jit_memory_mib']:.0f} MiB, process peak RSS {c['peak_rss_mib']:.0f} MiB | {c['total_s']:.0f} | "
               f"{kc(c['kernels'])} |")
    return "\n".join(out) + "\n"


@exit_code_of_bad_input
def main(argv=None) -> int:
    ap = ArgumentParser(prog="python -m simscatter.bench.gpu_check", description=__doc__.splitlines()[0])
    ap.add_argument("--quick", action="store_true", help="shrink the tests, the benchmark and the capture")
    ap.add_argument("--out", default="out/gpu-check", help="folder for the JSON and the Markdown table")
    ap.add_argument("--record", action="store_true",
                    help="render the reference seeds (LLVM only) and rewrite render/data/gpu_check_reference.json")
    args = ap.parse_args(argv)
    out = Path(args.out)
    if out.exists() and not out.is_dir():
        raise SpecError(f"--out {out} is not a folder")
    from ..render import variant
    try:
        info = variant.setup()
    except RuntimeError as exc:
        raise SpecError(str(exc)) from None
    if not info.is_jit:
        raise SpecError(f"the {info.variant} variant cannot run simscatter_tank; the check needs LLVM or CUDA")
    if args.record and not info.variant.startswith("llvm"):
        raise SpecError(f"--record stores LLVM values; this process runs {info.variant}")
    if not args.record and not STORED.is_file():
        raise SpecError(f"no stored values at {STORED}; record them with --record on LLVM")
    if args.record:
        ref = record_stored(info)
        print(f"recorded {STORED} ({ref['variant']}, seeds {ref['seeds'][0]}-{ref['seeds'][-1]}, commit {ref['commit']})")
        return 0

    t0 = time.perf_counter()
    r = {"variant": info.variant, "reason": info.reason, "mitsuba": info.mitsuba_version, "drjit": info.drjit_version,
         "device": _device(info), "date": datetime.datetime.now().strftime("%Y-%m-%d %H:%M"), "commit": code_commit(),
         "quick": args.quick, "command": "make gpu-check" if not args.quick else "python -m simscatter.bench.gpu_check --quick"}
    print(f"gpu-check: {info.variant} on {r['device']}", file=sys.stderr)
    print("gpu-check: 1/5 tests against volpath and the white furnace", file=sys.stderr)
    r["tests"] = run_tests(info.variant, args.quick)
    print("gpu-check: 2/5 region means against the LLVM reference", file=sys.stderr)
    ref = json.loads(STORED.read_text())
    counts = {}
    with kernel_counts(counts):
        values = region_means(CHECK_SEEDS)
    r["region_means"] = dict(compare_means(values, ref), kernels=counts,
                             reference={k: ref[k] for k in ("variant", "commit", "date", "seeds")})
    print("gpu-check: 3/5 a second capture compiles no new kernel", file=sys.stderr)
    counts = {}
    with kernel_counts(counts):
        r["second_capture"] = second_capture_kernels()
    r["second_capture"]["kernels"] = counts
    print("gpu-check: 4/5 the integrator benchmark", file=sys.stderr)
    counts = {}
    with kernel_counts(counts):
        r["integrator_bench"] = integrator_bench(args.quick)
    r["integrator_bench"]["kernels"] = counts
    print("gpu-check: 5/5 a full-size capture" + (" (--quick: 128x107, 16 spp)" if args.quick else ""), file=sys.stderr)
    r["capture"] = full_capture(info, args.quick)
    ok = all(r[k]["ok"] for k in ("tests", "region_means", "second_capture", "capture"))
    r["verdict"] = "PASS" if ok else "FAIL"
    r["total_s"] = time.perf_counter() - t0
    out.mkdir(parents=True, exist_ok=True)
    (out / f"gpu_check_{info.variant}.json").write_text(json.dumps(r, indent=1) + "\n")
    md = markdown(r)
    (out / f"gpu_check_{info.variant}.md").write_text(md)
    print(md)
    print(f"(written to {out}/gpu_check_{info.variant}.json and .md)")
    print(f"gpu-check: {info.variant}: {r['verdict']}, full-size capture {r['capture']['total_s']:.0f} s")
    return 0 if ok else 1


if __name__ == "__main__":
    sys.exit(main())
