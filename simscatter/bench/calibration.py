"""``python -m simscatter.bench --calibration``: ``simscatter calibrate`` on three twin-made "real" sets
whose constants are hidden (BENCHMARKS.md "Calibration").

Each set is a sweep of a resin sphere and a procedural sculpture (``procedural:sculpture:7``, standing
in for a scanned mesh) as glazed ceramic, front and left, 0/20/40/60 ml, 96x80 px, the ``dataset``
preset, sensor noise on, rendered with the set's concentration_scale, radiance and ceiling_radiance;
its sidecars are removed and it is fitted with ``--doses real`` and ``--materials``.
"""
from __future__ import annotations

import tempfile
from pathlib import Path

#: hidden constants per set (the scene's: concentration_scale 0.04, radiance 0.3, ceiling_radiance 5.0)
SETS = {"A": {"medium.concentration_scale": 0.052, "lighting.radiance": 0.39, "lighting.ceiling_radiance": 3.8},
        "B": {"medium.concentration_scale": 0.031, "lighting.radiance": 0.22, "lighting.ceiling_radiance": 6.3},
        "C": {"medium.concentration_scale": 0.047, "lighting.radiance": 0.24, "lighting.ceiling_radiance": 4.2}}
SCAN = "procedural:sculpture:7"
DATA_SEED = 11


def _sweep(out: Path, hidden: dict, quick: bool, quick_px: tuple) -> None:
    """One "real" set: the sweep of the sphere and the sculpture with the constants hidden, sidecars removed."""
    from .._paths import data_dir
    from ..sweep.executors import InProcess
    from ..sweep.plan import ObjectEntry, plan_sweep
    from ..sweep.run import run_plan
    size = ({"render.width_px": quick_px[0], "render.height_px": quick_px[1], "render.spp": 4} if quick
            else {"render.width_px": 96, "render.height_px": 80, "render.quality": "dataset"})
    overrides = dict(hidden, **size, **{"camera.noise": "sensor", "medium.dose_levels_ml": [0.0, 20.0, 40.0, 60.0]})
    objects = [ObjectEntry("Sphere", "sphere", "resin"), ObjectEntry("Scan", SCAN, "glazed_ceramic")]
    plan = plan_sweep(str(data_dir("scenes") / "mus_polar3d.toml"), objects, views=["front", "left"],
                      base_overrides=overrides, global_seed=DATA_SEED)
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
    rows = []
    spec = unbiased(load_scene(data_dir("scenes") / "mus_polar3d.toml"), "calibrate")
    with tempfile.TemporaryDirectory() as tmp:
        tmp = Path(tmp)
        (tmp / "materials.csv").write_text("object,material\nSphere,resin\nScan,glazed_ceramic\n")
        for name in names:
            hidden, data = SETS[name], tmp / f"real_{name}"
            _sweep(data, hidden, args.quick, (args.quick_width, args.quick_height))
            kw = dict(n_nodes=4, width_px=24, height_px=20, spp=4) if args.quick else {}
            f = cal.calibrate(spec, data, doses="real", materials=tmp / "materials.csv", log=lambda m: None, **kw)
            for key, true in hidden.items():
                rows.append((name, key, true, f.values[key], 100.0 * (f.values[key] / true - 1.0),
                             100.0 * f.sigma_rel[key], f.chi2_reduced))
    print("| set | parameter | hidden | fitted | error % | 1-sigma % | within 1-sigma | reduced chi^2 |\n"
          "|---|---|---|---|---|---|---|---|")
    for name, key, true, got, err, sig, chi2 in rows:
        print(f"| {name} | {key} | {true:.4g} | {got:.4g} | {err:+.2f} | {sig:.2f} | "
              f"{'yes' if abs(err) <= sig else 'no'} | {chi2:.3g} |")
    worst = max(abs(r[4]) for r in rows)
    print(f"calibration: worst error {worst:.1f}%, {sum(abs(r[4]) <= r[5] for r in rows)}/{len(rows)} within 1-sigma")
    return rows
