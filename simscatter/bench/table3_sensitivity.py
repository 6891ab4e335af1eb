"""``python -m simscatter.bench --table3-sensitivity``: what moves the twin's Table III margins.

Table III of the MuS-Polar3D paper scores raw data, DCP and Retinex against the clear-water image
(``simscatter table3``). The twin's margins (method minus raw) depend on assumptions of the rig that
the paper does not publish. This benchmark moves them one at a time from the default rig
(``scenes/mus_polar3d.toml``) and scores each setting as ``table3`` does:

- ``ambient_share``: the share of the clean-water object's mean image value that the uniform ambient
  (``lighting.radiance``) gives; the ceiling panel (``lighting.ceiling_radiance``) gives the rest and
  the sum is kept at the default rig's. The two lights' contributions per unit radiance are measured
  on a clean render of the vase before the settings run (the image is linear in both radiances);
- ``backdrop``: ``backdrop.reflectance``;
- ``exposure``: ``camera.exposure_gain``;
- ``particle``: ``medium.stock``, another Intralipid (Michels, Foschum & Kienle 2008; droplet sizes in
  :mod:`simscatter.optics.stocks`), with ``medium.concentration_scale`` set so that sigma_s at 550 nm
  and 60 ml is the default's: the particle size and its phase matrix change, the extinction does not;
- ``phase``: ``medium.phase`` (``hg``: Henyey-Greenstein with the Mie g, unpolarized);
- ``texture``: ``object.texture`` (the paper's LBP levels, :mod:`simscatter.texture`);
- ``size``: ``object.size_m``;
- ``frame``: the frame scored: 320 x 268, 640 x 536 and the dataset's 1224 x 1024. DCP's patch
  (15 px) and guided filter (30 px) are fixed in pixels while Retinex's scales are fixed in frame
  widths (:mod:`simscatter.descatter.methods`), so the frame's size moves DCP by itself.

Each setting is a sweep (:mod:`simscatter.sweep`, in this process) of two textured objects (the vase
as resin, a procedural sculpture as glazed ceramic), front view, the ``dataset`` quality preset, then
scored by :func:`simscatter.table3.rows_from` over its 10-60 ml samples. Seeds: the sweeps' global seed
``SEED`` (every setting renders with the same paths), the sculpture ``FIGURINE``, the light-share
render ``LIGHT_SEED``. With ``--out`` the sweeps are kept there and a rerun resumes them; the table is
also written there as ``table3_sensitivity.md`` and ``.json``.

Most of these settings move the raw PSNR too, and a margin follows raw: Retinex stretches every frame
to the same range, so its PSNR hardly moves and its margin falls as raw rises. ``--match-raw`` also
refits ``medium.concentration_scale`` per setting until raw is the paper's 15.48 dB (secant steps,
one sweep each) and gives the margins there: what the setting does at the paper's turbidity.
"""
from __future__ import annotations

import json
import math
import tempfile
import time
from dataclasses import dataclass, replace
from pathlib import Path

import numpy as np

from .._paths import data_dir
from ..config import SpecError, load_scene, plain_render

SEED = 1
LIGHT_SEED = 3
#: the glazed-ceramic object: (procedural generator, seed)
FIGURINE = ("sculpture", 7)
METHODS = ("identity", "dcp", "retinex")
#: what ``--out`` receives besides the sweeps
MD_NAME, JSON_NAME = "table3_sensitivity.md", "table3_sensitivity.json"

#: parameter -> (what it moves, its low and high values); the defaults are the scene's
PARAMS = {
    "ambient_share": ("share of the clean object's image value from the uniform ambient, total kept", (0.1, 0.8)),
    "backdrop": ("backdrop.reflectance", (0.01, 0.04)),
    "exposure": ("camera.exposure_gain", (1.5, 3.0)),
    "particle": ("medium.stock at the default's sigma_s(550 nm)", ("intralipid10", "intralipid30")),
    "phase": ("medium.phase", ("hg",)),
    "texture": ("object.texture", ("dull", "rich")),
    "size": ("object.size_m", (0.08, 0.16)),
    "frame": ("render.width_px x render.height_px", ("320x268", "640x536", "1224x1024")),
}


@dataclass(frozen=True)
class Run:
    """The size of a run: frame [px], doses [ml], the parameters and values tried."""
    width_px: int = 160
    height_px: int = 134
    doses_ml: tuple = (0.0, 10.0, 20.0, 30.0, 40.0, 50.0, 60.0)
    params: tuple = tuple((k, v[1]) for k, v in PARAMS.items())
    light_spp: int = 64            # the light-share render (plain, never denoised)


FULL = Run()
#: the tests': a tiny frame, three doses, the baseline and one more setting
QUICK = Run(width_px=48, height_px=40, doses_ml=(0.0, 30.0, 60.0), params=(("backdrop", (0.04,)),), light_spp=4)


def _params(text: str | None, run: Run) -> tuple:
    """``--sensitivity-params a,b``: those parameters of ``run`` (all when None); SpecError names an unknown one."""
    if text is None:
        return run.params
    names = [x.strip() for x in text.split(",") if x.strip()]
    if not names:
        raise SpecError("--sensitivity-params: no parameter named")
    for n in names:
        if n not in PARAMS:
            raise SpecError(f"--sensitivity-params: unknown parameter '{n}' (parameters: {', '.join(PARAMS)})")
    have = dict(run.params)
    return tuple((n, have.get(n, PARAMS[n][1])) for n in dict.fromkeys(names))


def _scene() -> Path:
    return data_dir("scenes") / "mus_polar3d.toml"


def base_overrides(run: Run) -> dict:
    """The overrides every setting shares: the frame, the doses, the preset, a balanced texture."""
    return {"render.quality": "dataset", "render.width_px": run.width_px, "render.height_px": run.height_px,
            "medium.dose_levels_ml": list(run.doses_ml), "object.texture": "balanced"}


def objects():
    """The vase as resin and a procedural sculpture as glazed ceramic (no mesh files needed)."""
    from ..procedural import shape_string
    from ..sweep.plan import ObjectEntry, parse_objects
    return parse_objects("vase:resin", "resin") + [ObjectEntry("Figurine", shape_string(*FIGURINE), "glazed_ceramic")]


def light_units(spec, spp: int, seed: int = LIGHT_SEED) -> tuple[float, float]:
    """Mean clean-water S0 over the object (the vase, front) per unit ambient radiance and per unit
    ceiling-panel radiance: two plain renders with one light each."""
    from ..materials import load_material
    from ..simulate import Shot
    material = load_material(spec.object.material)
    out = []
    for ambient, panel in ((1.0, 0.0), (0.0, 1.0)):
        s = spec.with_overrides({**plain_render(spp), "lighting.radiance": ambient, "lighting.ceiling_radiance": panel})
        shot = Shot(s, material, "front", 0.0)
        scene = shot.scene(albedo=False, spp=spp)
        s0 = shot.render(scene, seed)[..., 0]
        out.append(float(s0[shot.trace(scene).mask].mean()))
    return out[0], out[1]


def ambient_share_overrides(spec, share: float, units: tuple[float, float]) -> dict:
    """Radiances that give the clean object ``share`` of its image value from the ambient, the
    total being the default rig's."""
    a, b = units
    total = spec.lighting.radiance * a + spec.lighting.ceiling_radiance * b
    return {"lighting.radiance": _sig4(share * total / a), "lighting.ceiling_radiance": _sig4((1.0 - share) * total / b)}


def _sig4(x: float) -> float:
    """``x`` to 4 significant digits: a rerun's measured values then name the same sweep (it resumes)."""
    return float(f"{x:.4g}")


def sigma_s_550_per_m(spec, dose_ml: float) -> float:
    from ..medium import coefficients
    c = coefficients(spec, dose_ml)
    return float(np.interp(550.0, c.wavelength_nm, c.sigma_s_per_m))


def particle_overrides(spec, stock: str) -> dict:
    """``stock`` at the concentration scale that keeps sigma_s(550 nm) of the last dose."""
    dose = spec.medium.dose_levels_ml[-1]
    other = spec.with_overrides({"medium.stock": stock})
    scale = spec.medium.concentration_scale * sigma_s_550_per_m(spec, dose) / sigma_s_550_per_m(other, dose)
    return {"medium.stock": stock, "medium.concentration_scale": _sig4(scale)}


def _droplet_um(stock: str) -> float:
    from ..optics import stock as builtin
    return builtin(stock).components[0].distribution.median_diameter_um


def settings(spec, run: Run, params: tuple, units) -> list[tuple[str, str, dict]]:
    """(key, label, overrides) per setting: the baseline, then each parameter's values."""
    a, b = units
    base_share = spec.lighting.radiance * a / (spec.lighting.radiance * a + spec.lighting.ceiling_radiance * b)
    out = [("baseline", f"baseline (ambient share {base_share:.2f}, backdrop {spec.backdrop.reflectance:g}, gain "
                        f"{spec.camera.exposure_gain:g}, {spec.medium.stock} {_droplet_um(spec.medium.stock):g} um, "
                        f"{spec.medium.phase}, balanced, {spec.object.size_m:g} m)", {})]
    for name, values in params:
        for v in values:
            if name == "ambient_share":
                o = ambient_share_overrides(spec, float(v), units)
                label = (f"ambient share {float(v):.2f} (radiance {o['lighting.radiance']:.3g}, ceiling "
                         f"{o['lighting.ceiling_radiance']:.3g})")
            elif name == "frame":
                w, _, h = str(v).partition("x")
                o = {"render.width_px": int(w), "render.height_px": int(h)}
                label = f"frame {v} px"
            elif name == "particle":
                o = particle_overrides(spec, str(v))
                label = f"{v} ({_droplet_um(str(v)):g} um droplets) at the baseline's sigma_s(550 nm)"
            else:
                key = PARAMS[name][0]
                o = {key: v}
                label = f"{key} = {v}"
            out.append((f"{name}-{v}", label, o))
    return out


def score(dataset: Path) -> dict:
    """{method: (PSNR dB, SSIM)} over the 10-60 ml samples, as ``simscatter table3`` averages."""
    from ..descatter import evaluate as ev
    from ..descatter.methods import load_method
    from ..table3 import rows_from
    ms = [load_method(m) for m in METHODS]
    res = ev.evaluate(dataset, ms, [], dataset / "report", heatmaps=0, log=lambda m: None)
    rows, _, _ = rows_from(res.image_rows, list(METHODS))
    return {r.method: (r.psnr_db, r.ssim) for r in rows}


def mask_fractions(dataset: Path) -> dict:
    """{object: share of the frame its mask covers} in its first turbid sample: the paper's
    effective pixel ratio R_eff (its Data Analysis: 0.05-0.25 over the dataset)."""
    import scipy.io
    from ..descatter.evaluate import sample_paths
    out = {}
    for p in sample_paths(dataset):
        obj = p.stem.rsplit("_", 2)[0]
        if obj not in out:
            out[obj] = float(np.asarray(scipy.io.loadmat(p, variable_names=["mask"])["mask"], bool).mean())
    return out


def sweep(folder: Path, overrides: dict) -> float:
    """The setting's sweep into ``folder`` (resumed if there); seconds."""
    from ..sweep.executors import InProcess
    from ..sweep.plan import plan_sweep
    from ..sweep.run import run_plan
    t0 = time.perf_counter()
    plan = plan_sweep(str(_scene()), objects(), views=["front"], base_overrides=overrides, global_seed=SEED)
    s = run_plan(plan, folder, InProcess(), progress=False)
    if s.failed:
        raise RuntimeError(f"{s.failed} of {s.total} samples failed: see {folder / 'manifest.csv'}")
    return time.perf_counter() - t0


def margins(scores: dict) -> dict:
    raw = scores["identity"]
    return {"raw_psnr_db": raw[0], "raw_ssim": raw[1],
            "dcp_margin_db": scores["dcp"][0] - raw[0], "dcp_margin_ssim": scores["dcp"][1] - raw[1],
            "retinex_margin_db": scores["retinex"][0] - raw[0], "retinex_margin_ssim": scores["retinex"][1] - raw[1]}


def paper_row() -> dict:
    """The paper's Table III (:data:`simscatter.table3.PAPER`) as raw scores and margins."""
    from ..table3 import PAPER
    return margins(PAPER)


COLUMNS = ("raw_psnr_db", "raw_ssim", "dcp_margin_db", "dcp_margin_ssim", "retinex_margin_db", "retinex_margin_ssim")


def markdown(rows: list[tuple[str, dict]], within_db: float = 1.0, scale_column: bool = False) -> str:
    """The table (setting | raw PSNR | raw SSIM | margins; with ``scale_column`` the concentration
    scale after the setting), the paper's row last, and the settings whose DCP and Retinex margins
    both lie within ``within_db`` of the paper's."""
    fmt = {"raw_psnr_db": "{:.2f}", "raw_ssim": "{:.4f}", "dcp_margin_db": "{:+.2f}", "dcp_margin_ssim": "{:+.4f}",
           "retinex_margin_db": "{:+.2f}", "retinex_margin_ssim": "{:+.4f}"}
    head = ["setting"] + (["concentration scale"] if scale_column else []) + [
        "raw PSNR [dB]", "raw SSIM", "DCP margin [dB]", "DCP margin SSIM", "Retinex margin [dB]", "Retinex margin SSIM"]
    lines = ["| " + " | ".join(head) + " |", "|" + "---|" * len(head)]
    paper = paper_row()
    for label, m in rows + [("paper (MuS-Polar3D, Table III)", paper)]:
        scale = ([f"{m['concentration_scale']:.4g}" if "concentration_scale" in m else "-"] if scale_column else [])
        lines.append("| " + " | ".join([label] + scale + [fmt[c].format(m[c]) for c in COLUMNS]) + " |")
    close = [label for label, m in rows
             if abs(m["dcp_margin_db"] - paper["dcp_margin_db"]) <= within_db
             and abs(m["retinex_margin_db"] - paper["retinex_margin_db"]) <= within_db]
    lines += ["", f"DCP and Retinex margins both within {within_db:g} dB of the paper's: "
              + ("; ".join(close) if close else "none")]
    return "\n".join(lines) + "\n"


#: ``--match-raw``: d(raw PSNR) / d ln(concentration_scale) [dB] to start from (the default rig over
#: 10-60 ml: doubling the stock costs ~6 dB), the tolerance on the paper's raw PSNR [dB], sweeps at most
SLOPE_DB_PER_LN = -8.7
MATCH_TOL_DB = 0.1
MATCH_SWEEPS = 5


def match_raw(root: Path, key: str, overrides: dict, scale0: float, raw0_db: float, target_db: float):
    """The concentration scale at which the setting's raw PSNR is ``target_db`` (secant steps in
    ln(scale) from ``scale0``, whose raw PSNR is ``raw0_db``), and the setting's margins there;
    the closest sweep when none lands within MATCH_TOL_DB. Returns (scale, margins, sweeps)."""
    xs, ys = [math.log(scale0)], [raw0_db]
    best = None
    x = xs[0] + (target_db - raw0_db) / SLOPE_DB_PER_LN
    for n in range(1, MATCH_SWEEPS + 1):
        scale = _sig4(min(max(math.exp(x), 1e-6), 1e3))
        folder = root / f"{key}~cs{scale:g}"
        sweep(folder, {**overrides, "medium.concentration_scale": scale})
        m = margins(score(folder))
        if best is None or abs(m["raw_psnr_db"] - target_db) < abs(best[1]["raw_psnr_db"] - target_db):
            best = (scale, m, n)
        if abs(m["raw_psnr_db"] - target_db) <= MATCH_TOL_DB:
            break
        slope = (m["raw_psnr_db"] - ys[-1]) / (math.log(scale) - xs[-1]) if math.log(scale) != xs[-1] else 0.0
        xs.append(math.log(scale))
        ys.append(m["raw_psnr_db"])
        x = xs[-1] + (target_db - ys[-1]) / (slope if slope < 0 else SLOPE_DB_PER_LN)
    return best[0], best[1], n


def frame_run(text: str | None, run: Run) -> Run:
    """``--sensitivity-frame WxH``: ``run`` at that frame [px], without the frame parameter (it would
    only repeat the baseline at other sizes); SpecError for a malformed or too small frame."""
    if text is None:
        return run
    w, sep, h = text.strip().lower().partition("x")
    if not (sep and w.isdigit() and h.isdigit()) or int(w) < 16 or int(h) < 16:
        raise SpecError(f"--sensitivity-frame: '{text}' is not WxH in pixels, each at least 16 (e.g. 1224x1024)")
    return replace(run, width_px=int(w), height_px=int(h), params=tuple(p for p in run.params if p[0] != "frame"))


def run(args) -> list:
    cfg = frame_run(getattr(args, "sensitivity_frame", None), QUICK if args.quick else FULL)
    params = _params(args.sensitivity_params, cfg)
    spec = load_scene(_scene()).with_overrides(base_overrides(cfg))
    log = (lambda m: print(m, flush=True))
    t0 = time.perf_counter()
    units = light_units(spec, cfg.light_spp)
    todo = settings(spec, cfg, params, units)
    names = ", ".join(o.name for o in objects())
    log(f"## Table III: what moves the margins\n\n{cfg.width_px}x{cfg.height_px} px, the dataset preset "
        f"({spec.render.spp} spp + {spec.render.denoise}), {names} (balanced texture), front, "
        f"{', '.join(f'{d:g}' for d in cfg.doses_ml)} ml, sweep seed {SEED}; {len(todo)} settings; "
        f"light units (clean object S0 per unit radiance): ambient {units[0]:.4g}, panel {units[1]:.4g}\n")
    from ..table3 import PAPER
    target_db = PAPER["identity"][0]
    rows, matched, record = [], [], []
    with tempfile.TemporaryDirectory() as tmp:
        root = Path(args.out) if args.out else Path(tmp)
        for key, label, ovr in todo:
            setting = {**base_overrides(cfg), **ovr}  # a setting's keys win
            seconds = sweep(root / key, setting)
            m = margins(score(root / key))
            cover = mask_fractions(root / key)
            log(f"  {key}: {seconds:.0f} s, raw {m['raw_psnr_db']:.2f} dB, DCP {m['dcp_margin_db']:+.2f}, "
                f"Retinex {m['retinex_margin_db']:+.2f}; mask share of the frame "
                + ", ".join(f"{o} {v:.3f}" for o, v in cover.items()))
            rows.append((label, m))
            rec = {"key": key, "label": label, "overrides": ovr, "seconds": seconds, **m, "mask_fraction": cover}
            if args.match_raw:
                scale0 = ovr.get("medium.concentration_scale", spec.medium.concentration_scale)
                scale, mm, n = match_raw(root, key, setting, scale0, m["raw_psnr_db"], target_db)
                log(f"    at concentration scale {scale:.4g} ({n} sweeps): raw {mm['raw_psnr_db']:.2f} dB, "
                    f"DCP {mm['dcp_margin_db']:+.2f}, Retinex {mm['retinex_margin_db']:+.2f}")
                matched.append((label, {**mm, "concentration_scale": scale}))
                rec["matched_raw"] = {"concentration_scale": scale, "sweeps": n, **mm}
            bad = [k for k, v in {**m, **rec.get("matched_raw", {})}.items() if not math.isfinite(v)]
            if bad:
                raise RuntimeError(f"{key}: not finite: {', '.join(bad)}")
            record.append(rec)
    table = markdown(rows)
    if args.match_raw:
        table += (f"\nAt the paper's raw PSNR ({target_db:g} dB, within {MATCH_TOL_DB:g} dB where the secant "
                  "converged): medium.concentration_scale refitted per setting\n\n" + markdown(matched, scale_column=True))
    total_s = time.perf_counter() - t0
    print("\n" + table + f"\n{len(todo)} settings in {total_s / 60:.1f} min\n", flush=True)
    if args.out:
        from .._atomic import atomic_write
        from . import code_commit
        atomic_write(Path(args.out) / MD_NAME, table.encode())
        atomic_write(Path(args.out) / JSON_NAME, (json.dumps(
            {"commit": code_commit(), "run": {"width_px": cfg.width_px, "height_px": cfg.height_px,
                                               "doses_ml": list(cfg.doses_ml), "seed": SEED},
             "light_units": units, "settings": record, "paper": paper_row(), "seconds": total_s},
            indent=1) + "\n").encode())
    return record
