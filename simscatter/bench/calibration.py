"""``python -m simscatter.bench --calibration``: ``simscatter calibrate`` on six twin-made "real" sets
whose constants are hidden (BENCHMARKS.md "Calibration").

Each set is a sweep of a resin sphere and a procedural sculpture (``procedural:sculpture:7``, standing
in for a scanned mesh) as glazed ceramic, front and left, 0/20/40/60 ml, sensor noise on, rendered
with the set's concentration_scale, radiance and ceiling_radiance and its own data seed; its
sidecars are removed and it is fitted with ``--doses real`` and ``--materials``, with a surrogate of
the set's own seed. Each set is rendered three times (:data:`DATA`): at the ``dataset`` preset (16
spp, denoised: what the twin ships) at 96x80 and at 288x240, and converged at 96x80 (256 spp, not
denoised: as a real capture, which has no render error). The denoiser darkens the sculpture's
highlights in turbid water the more, the fewer pixels it covers; the larger frame is nearer the
scale of the dataset's 1224x1024, where the preset's quality is measured. One surrogate per set
fits all three.
"""
from __future__ import annotations

import tempfile
from pathlib import Path

#: hidden constants per set (the scene's: concentration_scale 0.04, radiance 0.3, ceiling_radiance 5.0).
#: The fit's loss scale (``calibrate.LOSS_SCALE``) was chosen on A-C; D-F were made afterwards to check it
SETS = {"A": {"medium.concentration_scale": 0.052, "lighting.radiance": 0.39, "lighting.ceiling_radiance": 3.8},
        "B": {"medium.concentration_scale": 0.031, "lighting.radiance": 0.22, "lighting.ceiling_radiance": 6.3},
        "C": {"medium.concentration_scale": 0.047, "lighting.radiance": 0.24, "lighting.ceiling_radiance": 4.2},
        "D": {"medium.concentration_scale": 0.036, "lighting.radiance": 0.34, "lighting.ceiling_radiance": 5.6},
        "E": {"medium.concentration_scale": 0.058, "lighting.radiance": 0.27, "lighting.ceiling_radiance": 4.6},
        "F": {"medium.concentration_scale": 0.043, "lighting.radiance": 0.41, "lighting.ceiling_radiance": 3.4}}
#: per set: the data's global seed and the surrogate's (it renders with that one and the next): no two
#: sets share their Monte Carlo or sensor noise
SEEDS = {"A": (11, 0), "B": (21, 10), "C": (31, 20), "D": (41, 30), "E": (51, 40), "F": (61, 50)}
#: how the "real" data is rendered: the twin's shipped preset at two frame sizes, and converged
#: without a denoiser
SMALL_PX, LARGE_PX = {"render.width_px": 96, "render.height_px": 80}, {"render.width_px": 288, "render.height_px": 240}
DATA = {"dataset": dict(SMALL_PX, **{"render.quality": "dataset"}),
        "dataset-288x240": dict(LARGE_PX, **{"render.quality": "dataset"}),
        "converged": dict(SMALL_PX, **{"render.quality": "reference", "render.spp": 256})}
SCAN = "procedural:sculpture:7"


def _sweep(out: Path, hidden: dict, quality: dict, seed: int, quick: bool, quick_px: tuple) -> None:
    """One "real" set: the sweep of the sphere and the sculpture with the constants hidden, sidecars removed."""
    from .._paths import data_dir
    from ..sweep.executors import InProcess
    from ..sweep.plan import ObjectEntry, plan_sweep
    from ..sweep.run import run_plan
    size = ({"render.width_px": quick_px[0], "render.height_px": quick_px[1], "render.spp": 4} if quick
            else quality)
    overrides = dict(hidden, **size, **{"camera.noise": "sensor", "medium.dose_levels_ml": [0.0, 20.0, 40.0, 60.0]})
    objects = [ObjectEntry("Sphere", "sphere", "resin"), ObjectEntry("Scan", SCAN, "glazed_ceramic")]
    plan = plan_sweep(str(data_dir("scenes") / "mus_polar3d.toml"), objects, views=["front", "left"],
                      base_overrides=overrides, global_seed=seed)
    summary = run_plan(plan, out, InProcess(), progress=False)
    if summary.failed:
        raise RuntimeError(f"{summary.failed} of {summary.total} samples failed: see {out / 'manifest.csv'}")
    for p in (out / "MuS-Polar3D_Mat").glob("*.json"):
        p.unlink()   # as real captures: no sidecars


def run(args) -> list:
    from .. import calibrate as cal
    from .._paths import data_dir
    from ..config import load_scene, unbiased
    names = ["A"] if args.quick else list(SETS)
    kinds = ["dataset"] if args.quick else list(DATA)
    rows = []
    spec = unbiased(load_scene(data_dir("scenes") / "mus_polar3d.toml"), "calibrate")
    with tempfile.TemporaryDirectory() as tmp:
        tmp = Path(tmp)
        (tmp / "materials.csv").write_text("object,material\nSphere,resin\nScan,glazed_ceramic\n")
        for name in names:
            hidden, (data_seed, surrogate_seed) = SETS[name], SEEDS[name]
            kw = (dict(n_nodes=4, width_px=24, height_px=20, spp=4) if args.quick else dict(spp=cal.SURROGATE_SPP))
            table = None
            for kind in kinds:
                data = tmp / f"real_{name}_{kind}"
                _sweep(data, hidden, DATA[kind], data_seed, args.quick, (args.quick_width, args.quick_height))
                f = cal.calibrate(spec, data, doses="real", materials=tmp / "materials.csv", seed=surrogate_seed,
                                  table=table, log=lambda m: None, **kw)
                table = f.table
                for key, true in hidden.items():
                    rows.append((name, kind, key, true, f.values[key], 100.0 * (f.values[key] / true - 1.0),
                                 100.0 * f.sigma_rel[key], f.chi2_reduced))
    print(f"Surrogate: {table.width_px}x{table.height_px} px, {table.spp} spp, seeds per set "
          + ", ".join(f"{n} {SEEDS[n][1]} and {SEEDS[n][1] + 1}" for n in names) + "; data seeds "
          + ", ".join(f"{n} {SEEDS[n][0]}" for n in names) + "\n")
    print("| set | data | parameter | hidden | fitted | error % | 1-sigma % | within 1-sigma | reduced chi^2 |\n"
          "|---|---|---|---|---|---|---|---|---|")
    for name, kind, key, true, got, err, sig, chi2 in rows:
        print(f"| {name} | {kind} | {key} | {true:.4g} | {got:.4g} | {err:+.2f} | {sig:.2f} | "
              f"{'yes' if abs(err) <= sig else 'no'} | {chi2:.3g} |")
    for kind in kinds:
        rs = [r for r in rows if r[1] == kind]
        worst = max(abs(r[5]) for r in rs)
        within = [sum(abs(r[5]) <= m * r[6] for r in rs) for m in (1, 2)]
        print(f"calibration ({kind} data): worst error {worst:.1f}%, {within[0]}/{len(rs)} within 1-sigma, "
              f"{within[1]}/{len(rs)} within 2-sigma (a Gaussian error: 68% and 95%)")
    return rows
