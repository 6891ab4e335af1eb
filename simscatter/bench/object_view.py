"""``python -m simscatter.bench --object-view``: one full-size object-view of the default rig (clean +
10-60 ml, the scene's preset), stage by stage, its samples written one after the other (a sweep
overlaps each write with the next sample; BENCHMARKS.md "The full twin, measured")."""
from __future__ import annotations

import resource
import tempfile
import time

DOSES_ML = (10.0, 20.0, 30.0, 40.0, 50.0, 60.0)
#: the captures' ``timings_s`` keys, as the table names them
STAGES = {"scene_build": "scene build", "stokes_render": "renders (clean + the pass)", "clean_render": None,
          "ground_truth": "ground truth", "denoise": "denoise"}


def _cpu_s() -> float:
    r = resource.getrusage(resource.RUSAGE_SELF)
    return r.ru_utime + r.ru_stime


def run(args) -> dict:
    from .._paths import data_dir
    from ..config import load_scene
    from ..materials import load_material
    from ..object_view import Dose, render_object_view
    from ..writers.mus_polar3d import write_sample
    spec = load_scene(data_dir("scenes") / "mus_polar3d.toml")
    if args.quick:   # the tests': a tiny frame
        spec = spec.with_overrides({"render.width_px": args.quick_width, "render.height_px": args.quick_height,
                                    "render.spp": 4})
    material = load_material(spec.object.material)
    timings, write_s, write_cpu_s = {}, 0.0, 0.0
    t0, c0 = time.perf_counter(), _cpu_s()
    with tempfile.TemporaryDirectory() as out:
        for item in render_object_view(spec, material, "front", label=None, clean_seed=1,
                                       doses=[Dose(k + 1, d, 2) for k, d in enumerate(DOSES_ML)]):
            if item.error is not None:
                raise item.error
            timings[id(item.capture.timings_s)] = item.capture.timings_s
            a, b = time.perf_counter(), _cpu_s()
            write_sample(out, item.capture)
            write_s, write_cpu_s = write_s + time.perf_counter() - a, write_cpu_s + _cpu_s() - b
    wall_s, cpu_s = time.perf_counter() - t0, _cpu_s() - c0
    stage = {}
    for d in timings.values():   # the clean capture's and the pass's
        for key, v in d.items():
            name = STAGES.get(key, key) or STAGES["stokes_render"]
            stage[name] = stage.get(name, 0.0) + v
    stage["camera model, sidecars, rest"] = wall_s - sum(stage.values()) - write_s
    print(f"one object-view, {spec.width_px}x{spec.height_px}, preset {spec.render.quality}, clean + "
          f"{', '.join(f'{d:g}' for d in DOSES_ML)} ml, written in turn\n\n| stage | wall s |\n|---|---|")
    for name, v in stage.items():
        print(f"| {name} | {v:.1f} |")
    print(f"| write ({len(DOSES_ML) + 1} samples; CPU s) | {write_s:.1f} ({write_cpu_s:.1f}) |")
    print(f"| **total (CPU s)** | **{wall_s:.1f} ({cpu_s:.1f})** |")
    return {"stages_s": stage, "write_s": write_s, "wall_s": wall_s, "cpu_s": cpu_s}
