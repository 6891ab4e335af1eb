"""``python -m simscatter.bench --calibration``: ``simscatter calibrate`` on three twin-made "real" sets
whose constants are hidden (BENCHMARKS.md "Calibration").

Each set is a sweep of a resin sphere and a procedural sculpture (``procedural:sculpture:7``, standing
in for a scanned mesh) as glazed ceramic, front and left, 0/20/40/60 ml, 96x80 px, the ``dataset``
preset, sensor noise on, rendered with the set's concentration_scale, radiance and ceiling_radiance;
its sidecars are removed and it is fitted with ``--doses real`` and ``--materials``.
"""
from __future__ import annotations

import subprocess
import sys
import tempfile
from pathlib import Path

#: hidden constants per set (the scene's: concentration_scale 0.04, radiance 0.3, ceiling_radiance 5.0)
SETS = {"A": {"medium.concentration_scale": 0.052, "lighting.radiance": 0.39, "lighting.ceiling_radiance": 3.8},
        "B": {"medium.concentration_scale": 0.031, "lighting.radiance": 0.22, "lighting.ceiling_radiance": 6.3},
        "C": {"medium.concentration_scale": 0.047, "lighting.radiance": 0.24, "lighting.ceiling_radiance": 4.2}}
SCAN = "procedural:sculpture:7"
DATA_SEED = 11


def _hidden_scene(path: Path, base: Path, hidden: dict) -> None:
    tables = {}
    for key, v in hidden.items():
        sec, name = key.split(".")
        tables.setdefault(sec, []).append(f"{name} = {v!r}")
    tables.setdefault("camera", []).append('noise = "sensor"')
    path.write_text(f'base = "{base}"\nname = "hidden"\n' + "".join(
        f"[{sec}]\n" + "\n".join(lines) + "\n" for sec, lines in tables.items()))


def run(args) -> list:
    from .._paths import data_dir
    from .. import calibrate as cal
    from ..config import load_scene, unbiased
    from ..shapes import resolve
    base = data_dir("scenes") / "mus_polar3d.toml"
    size = (["--width", str(args.quick_width), "--height", str(args.quick_height), "--spp", "4"] if args.quick
            else ["--width", "96", "--height", "80", "--quality", "dataset"])
    names = ["A"] if args.quick else list(SETS)
    rows = []
    with tempfile.TemporaryDirectory() as tmp:
        tmp = Path(tmp)
        scan = tmp / "Scan.obj"
        resolve(SCAN)[0].export(scan)
        (tmp / "materials.csv").write_text("object,material\nSphere,resin\nScan,glazed_ceramic\n")
        spec = unbiased(load_scene(base), "calibrate")
        for name in names:
            hidden, data = SETS[name], tmp / f"real_{name}"
            _hidden_scene(tmp / f"hidden_{name}.toml", base, hidden)
            subprocess.run([sys.executable, "-m", "simscatter.cli", "sweep", "--scene", str(tmp / f"hidden_{name}.toml"),
                            "--objects", f"sphere:resin:Sphere,{scan}:glazed_ceramic:Scan", "--views", "front,left",
                            "--doses", "0,20,40,60", "--seed", str(DATA_SEED), "--out", str(data), *size],
                           check=True, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
            for p in (data / "MuS-Polar3D_Mat").glob("*.json"):
                p.unlink()   # as real captures: no sidecars
            kw = dict(n_nodes=4, width_px=24, height_px=20, spp=4) if args.quick else {}
            f = cal.calibrate(spec, data, doses="real", materials=tmp / "materials.csv", log=lambda m: None, **kw)
            for key, true in hidden.items():
                err = 100.0 * (f.values[key] / true - 1.0)
                sig = 100.0 * f.sigma_rel[key]
                rows.append((name, key, true, f.values[key], err, sig, f.chi2_reduced))
    print("| set | parameter | hidden | fitted | error % | 1-sigma % | within 1-sigma | reduced chi^2 |\n"
          "|---|---|---|---|---|---|---|---|")
    for name, key, true, got, err, sig, chi2 in rows:
        print(f"| {name} | {key} | {true:.4g} | {got:.4g} | {err:+.2f} | {sig:.2f} | "
              f"{'yes' if abs(err) <= sig else 'no'} | {chi2:.3g} |")
    worst = max(abs(r[4]) for r in rows)
    print(f"calibration: worst error {worst:.1f}%, {sum(abs(r[4]) <= r[5] for r in rows)}/{len(rows)} within 1-sigma")
    return rows
