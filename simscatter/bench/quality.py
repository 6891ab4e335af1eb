"""``python -m simscatter.bench --quality``: how far a capture is from the converged image, per
setting (samples per pixel, denoiser and its options, the quality presets), window, dose and region,
next to the time of a full-size capture; and ``--quality-reference``, which renders the references.

Every setting is rendered once per window with its own seed: clean water on its own and the turbid
doses in one pass over the sweep's 10-60 ml (what a sweep renders), on a crop of the full frame
that holds the reference window plus a margin (the denoiser sees context, as in a full frame); the
window is then cut out and compared with the reference's halves (:func:`simscatter.quality.region_quality`).
The preview renders its whole (smaller) frame and is compared with the references' block means.
"x sensor" = the error over the camera's own relative noise (shot, read, dark, quantization) of one
analyzer image at the region's mean value (gain x S0 / 2): the noise a real capture of it carries.

Time per full-size capture (one ``simscatter render --dose-ml 30``: clean reference, the sample,
ground truth, the camera model and the files) is measured at full size and a low sample count and
scaled by samples per pixel (render time is linear in samples; the rest is fixed), plus the
denoiser's time on full-size frames.
"""
from __future__ import annotations

import json
import tempfile
import time
from importlib import resources
from pathlib import Path

import numpy as np

from .. import reference as R
from . import references
from ..config import QUALITY_PRESETS, SpecError
from ..quality import preset_line, region_quality, sensor_relative_noise

#: the crop's margin around the window [px] at full pitch (context for the denoiser)
MARGIN_X_PX, MARGIN_Y_PX = 32, 28
#: the turbid doses of the test pass (a sweep's default pass) [ml]
PASS_DOSES_ML = (10.0, 20.0, 30.0, 40.0, 50.0, 60.0)
#: the test renders' seeds: every figure is their mean, with its standard error over them
TEST_SEEDS = (77, 78)
#: the sample counts tried; each render is then taken as it is and through each denoiser variant
SPPS = (1, 4, 16, 64, 256)
#: (OIDN 2.5.1 on the CPU gives "balanced" the same output as "high", bit for bit: not listed)
DENOISERS = ("off", "oidn four high", "oidn four fast", "oidn three high", "oidn three fast")
#: the "dataset" bar: S0 error on the object <= 3x sensor at every dose, DoP error, AoP bias
BAR_S0_X_SENSOR, BAR_DOP, BAR_AOP_BIAS_DEG = 3.0, 0.02, 3.0
RECORD = "quality.json"


def _options(den: str) -> tuple[str, str] | None:
    """A denoiser label ("off", "oidn <images> <quality>") -> (images, quality), None for "off"."""
    if den == "off":
        return None
    method, images, quality = den.split()
    return images, quality


def _denoise(img: np.ndarray, den: str) -> np.ndarray:
    from ..denoise import denoise_stokes
    d = _options(den)
    return img if d is None else denoise_stokes(img, "oidn", *d)


def _crop_renders(win, spp: int, seed: int, overrides: dict | None = None, full_frame: bool = False,
                  mixture: str | None = None):
    """{dose: (h, w, 4)} of the references' doses (clean water alone, the test pass over
    PASS_DOSES_ML, with the hero-dose ``mixture``), the CPU seconds, and the window's place (x, y)
    in the rendered crop."""
    doses = (0.0,) + PASS_DOSES_ML
    if full_frame:
        spec = references.spec_of(win).with_overrides(overrides or {})
        imgs, cpu = references.render_window(win, spp, seed, doses, overrides, 0, 0, spec.width_px, spec.height_px,
                                             mixture=mixture)
        at = (win.x_px // R.PREVIEW_BLOCK, win.y_px // R.PREVIEW_BLOCK)
    else:
        imgs, cpu = references.render_window(win, spp, seed, doses, overrides, win.x_px - MARGIN_X_PX,
                                    win.y_px - MARGIN_Y_PX, R.WINDOW_W_PX + 2 * MARGIN_X_PX,
                                    R.WINDOW_H_PX + 2 * MARGIN_Y_PX, mixture=mixture)
        at = (MARGIN_X_PX, MARGIN_Y_PX)
    return {d: imgs[doses.index(d)] for d in R.DOSES_ML}, cpu, at


def _figures(test, ref, di: int, gain: float, noise) -> dict:
    """region_quality per region, with the errors over the camera's own noise at the region's value:
    ``s0_x_sensor`` S0's relative error over one analyzer image's relative noise at S0 / 2 (the
    figure the presets were first chosen on); ``img_x_sensor`` the worst of the four analyzer images'
    relative errors (S1, S2 included) over each image's own relative noise; ``s0_x_s0_sensor`` S0's
    over the noise of S0 as the dataset computes it, I0 + I90 (two independent images' noise)."""
    out = {}
    obj, bd = ref.regions()
    for name, m in (("object", obj), ("backdrop", bd)):
        q = region_quality(test, ref.a[di], ref.b[di], m)
        s0 = float(0.5 * (ref.a[di] + ref.b[di])[m][:, 0].mean())
        q["sensor_rel_noise"] = sensor_relative_noise(noise, min(gain * s0 / 2.0, 1.0))
        q["s0_x_sensor"] = q["s0_rel_rmse"] / q["sensor_rel_noise"]
        q["img_x_sensor"] = max(q[f"i{t}_rel_rmse"] / sensor_relative_noise(noise, min(gain * q[f"i{t}_mean"], 1.0))
                                for t in (0, 45, 90, 135))
        v0, v90 = (noise.expected(np.asarray(min(gain * q[f"i{t}_mean"], 1.0)))[1] for t in (0, 90))
        s0_noise = float(np.sqrt(v0 + v90) / (gain * (q["i0_mean"] + q["i90_mean"])))
        q["s0_x_s0_sensor"] = q["s0_rel_rmse"] / s0_noise
        out[name] = q
    return out


def _mean_and_se(runs: list[dict]) -> dict:
    """Figures of several test seeds -> their mean, with ``<key>_se`` its standard error over the seeds."""
    out = {}
    for k, v in runs[0].items():
        vals = [r[k] for r in runs]
        if isinstance(v, float) and all(x is not None for x in vals):
            out[k] = float(np.mean(vals))
            out[k + "_se"] = float(np.std(vals, ddof=1) / np.sqrt(len(vals))) if len(vals) > 1 else None
        else:
            out[k] = v
    return out


def _evaluate(windows, settings, gain, noise, log, seeds=TEST_SEEDS) -> dict:
    """{setting label: {window: {dose: {region: figures}}}}: each figure the mean over ``seeds``
    with its standard error (``*_se``)."""
    refs = {w.name: R.load(w.name) for w in windows}
    runs = {label: {} for label in settings}
    by_spp = {}
    for label, (spp, den, preview) in settings.items():
        # the pass a denoised setting is made from takes the mixture a denoised scene takes
        mixture = "regions" if den == "off" else "uniform"
        by_spp.setdefault((spp, preview, mixture), []).append((label, den))
    size = {f"render.{k}": v for k, v in QUALITY_PRESETS["preview"].items() if k in ("width_px", "height_px")}
    for (spp, preview, mixture), labels in by_spp.items():
        for w in windows:
            ref = refs[w.name].blocks() if preview else refs[w.name]
            hh, ww = ref.a.shape[1:3]
            for seed in seeds:
                raw, cpu, (x, y) = _crop_renders(w, spp, seed, size if preview else None, full_frame=preview,
                                                 mixture=mixture)
                log(f"  {w.name}: {spp} spp{' (preview size)' if preview else ''}, {mixture} mixture, seed {seed}: "
                    f"{cpu:.0f} CPU s")
                for label, den in labels:
                    per = runs[label].setdefault(w.name, {})
                    for d, img in raw.items():
                        test = _denoise(img, den)[y: y + hh, x: x + ww]
                        per.setdefault(f"{d:g}", []).append(_figures(test, ref, ref.dose_index(d), gain, noise))
    return {label: {w: {d: {r: _mean_and_se([f[r] for f in fs]) for r in ("object", "backdrop")}
                        for d, fs in per.items()} for w, per in by_w.items()} for label, by_w in runs.items()}


def _worst(per_window: dict) -> dict:
    """The worst figures over windows, doses and (for DoP and the biases) regions, each with the
    standard error of the entry it came from (``*_se``): what the preset line reports."""
    cells = [f for w in per_window.values() for f in w.values()]

    def pick(key, regions, absolute=False):
        entries = [(abs(c[r][key]) if absolute else c[r][key], c[r].get(key + "_se"))
                   for c in cells for r in regions if c[r][key] is not None]
        return max(entries, key=lambda e: e[0]) if entries else (0.0, None)
    out = {}
    for name, key, regions, absolute in (("s0_object_x_sensor", "s0_x_sensor", ("object",), False),
                                         ("s0_backdrop_x_sensor", "s0_x_sensor", ("backdrop",), False),
                                         ("img_object_x_sensor", "img_x_sensor", ("object",), False),
                                         ("img_backdrop_x_sensor", "img_x_sensor", ("backdrop",), False),
                                         ("s0_object_x_s0_sensor", "s0_x_s0_sensor", ("object",), False),
                                         ("dop_rmse", "dop_rmse", ("object", "backdrop"), False),
                                         ("aop_bias_deg", "aop_bias_deg", ("object", "backdrop"), True),
                                         ("s0_bias", "s0_bias", ("object", "backdrop"), True)):
        out[name], out[name + "_se"] = pick(key, regions, absolute)
    return out


def meets_dataset_bar(w: dict) -> bool:
    """Every analyzer image's error on the object within BAR_S0_X_SENSOR of its camera noise at every
    dose (what one of the images a network reads holds), DoP error and AoP bias within theirs."""
    return (w["img_object_x_sensor"] <= BAR_S0_X_SENSOR and w["dop_rmse"] <= BAR_DOP
            and w["aop_bias_deg"] <= BAR_AOP_BIAS_DEG)


def _full_size_costs(spp_probe: int, log) -> dict:
    """Seconds of a full-size capture's parts at ``spp_probe`` (warm kernels), and the denoiser's
    seconds per full-size render for each variant: {"clean_s", "turbid_s", "pass_s", "fixed_s",
    "denoise_s": {label: s}}; render seconds scale with spp, the rest does not."""
    from .._paths import data_dir
    from ..config import load_scene, plain_render
    from ..materials import load_material
    from ..simulate import Shot
    spec = load_scene(data_dir("scenes") / f"{R.SCENE}.toml").with_overrides(plain_render(spp_probe))
    material = load_material(spec.object.material)
    sample, total, write_s = _timed_capture(spec, material, warm=spec.with_overrides({"render.spp": 1}))
    t = sample.timings_s
    out = {"spp_probe": spp_probe, "clean_s": t["clean_render"], "turbid_s": t["stokes_render"]}
    out["fixed_s"] = total - out["clean_s"] - out["turbid_s"]
    out["write_s"] = write_s
    log(f"  full-size capture at {spp_probe} spp: {total:.1f} s (clean {out['clean_s']:.1f}, 30 ml "
        f"{out['turbid_s']:.1f}, the rest {out['fixed_s']:.1f})")
    shot = Shot(spec, material, "front", PASS_DOSES_ML[0])
    scene = shot.series_scene(PASS_DOSES_ML, spp=spp_probe)
    Shot.render_series(scene, 2, 1)
    t2 = time.perf_counter()
    Shot.render_series(scene, 3, spp_probe)
    out["pass_s"] = time.perf_counter() - t2
    del scene
    log(f"  full-size pass over {', '.join(f'{d:g}' for d in PASS_DOSES_ML)} ml: {out['pass_s']:.1f} s")
    img = np.asarray(sample.stokes, np.float64)
    out["denoise_s"] = {}
    for den in DENOISERS + tuple(_preset_setting(n)[1] for n in ("preview", "dataset")):
        if den == "off" or den in out["denoise_s"]:
            continue
        _denoise(img[:64, :64], den)
        t3 = time.perf_counter()
        _denoise(img, den)
        out["denoise_s"][den] = time.perf_counter() - t3
    log("  denoiser per full-size render: " + ", ".join(f"{k} {v:.1f} s" for k, v in out["denoise_s"].items()))
    return out


def _timed_capture(spec, material, warm=None):
    """A 30 ml capture with its clean reference, written to a temporary folder, after a warm-up
    capture of ``warm`` (default ``spec``): (the sample, its seconds in all, the writing's seconds)."""
    from ..capture import capture
    from ..writers.mus_polar3d import write_samples
    capture(warm or spec, material, "front", 30.0, k=3, seed=1)
    t0 = time.perf_counter()
    sample, clean = capture(spec, material, "front", 30.0, k=3, seed=2)
    with tempfile.TemporaryDirectory() as tmp:
        t1 = time.perf_counter()
        write_samples(tmp, [clean, sample])
        write_s = time.perf_counter() - t1
    return sample, time.perf_counter() - t0, write_s


def capture_minutes(costs: dict, spp: int, den: str) -> float:
    """Minutes of one full-size capture (clean + 30 ml sample + the rest, two denoiser calls)."""
    scale = spp / costs["spp_probe"]
    s = (costs["clean_s"] + costs["turbid_s"]) * scale + costs["fixed_s"]
    if den != "off":
        s += 2 * costs["denoise_s"][den]
    return s / 60.0


def twin_hours(costs: dict, spp: int, den: str, object_views: int = 121, doses: int = 7) -> float:
    """Hours of the full twin: per object-view a clean render and one pass over the turbid doses; per
    sample half the fixed part of a (two-sample) capture and one denoiser call."""
    scale = spp / costs["spp_probe"]
    per_view = (costs["clean_s"] + costs["pass_s"]) * scale + doses * costs["fixed_s"] / 2
    if den != "off":
        per_view += doses * costs["denoise_s"][den]
    return object_views * per_view / 3600.0


def _preset_setting(name: str) -> tuple[int, str, bool]:
    p = QUALITY_PRESETS[name]
    den = "off" if p.get("denoise", "off") == "off" else f"oidn {p['denoise_images']} {p['denoise_quality']}"
    return p["spp"], den, p.get("width_px", 0) > 0


def run(args, log=print) -> dict:
    """The quality benchmark; prints Markdown; with ``args.record`` writes render/data/quality.json
    and denoise_bias.json."""
    from .._paths import data_dir
    from ..config import load_scene
    from ..camera import sensor_noise
    from ..simulate import backend
    info = backend()
    names = args.windows or R.available()
    missing = [n for n in names if n not in R.available()]
    if missing or not names:
        raise SpecError(f"bench --quality: no reference for {', '.join(missing) or 'any window'}; render them "
                        "first: python -m simscatter.bench --quality-reference --record")
    windows = [R.window(n) for n in names]
    base = load_scene(data_dir("scenes") / f"{R.SCENE}.toml")
    noise = sensor_noise(base.with_overrides({"camera.noise": "sensor"}))
    gain = base.camera.exposure_gain
    from ..render.scene import sampler_spp
    # the counts the scene's sampler takes (stratified rounds 8 to 9, 12 to 16): what is rendered is named
    spps = sorted({sampler_spp(base.render.sampler, s) for s in (args.quality_spps or SPPS)})
    settings = {f"{spp} spp, {den}": (spp, den, False) for spp in spps for den in DENOISERS}
    for name in ("preview", "dataset", "reference"):
        spp, den, preview = _preset_setting(name)
        label = f"{spp} spp, {den}" + (" (preview size)" if preview else "")
        settings.setdefault(label, (spp, den, preview))
    log(f"## Quality against converged references ({info.variant}, {info.threads} threads)\n")
    res = _evaluate(windows, settings, gain, noise, lambda m: log(m))
    costs = _full_size_costs(args.quality_probe_spp, lambda m: log(m))
    refs = {w.name: R.load(w.name).meta for w in windows}
    log("")
    log(f"Windows ({R.WINDOW_W_PX}x{R.WINDOW_H_PX} at full pixel pitch): " + "; ".join(
        f"{n} ({_depth(m)}, {m['window']['what']})" for n, m in refs.items()))
    log(f"Test renders: seeds {', '.join(map(str, TEST_SEEDS))} (each figure their mean), clean water alone and one pass over {', '.join(f'{d:g}' for d in PASS_DOSES_ML)} ml, "
        f"on a crop with a {MARGIN_X_PX}x{MARGIN_Y_PX} px margin; worst of the windows per dose; S0 error = per-pixel "
        "relative RMSE with the reference's own variance subtracted, x sensor = over one analyzer image's sensor noise "
        "at the region's mean; image error = the worst of I0, I45, I90, I135 (S1, S2 included) over each image's own "
        "sensor noise; x S0 noise = S0's error over the noise of I0 + I90; DoP error = per-pixel RMSE; AoP over the pixels whose reference DoP >= 0.05 (- where "
        "fewer than 100), its bias = the angle of the mean S1, S2 against the reference's\n")
    log("| setting | dose ml | S0 error object (x sensor) | S0 error backdrop (x sensor) | image error obj / bd (x sensor) | "
        "S0 obj x S0 noise | DoP error obj / bd | AoP RMSE obj / bd deg | S0 bias obj / bd | DoP bias obj / bd | "
        "AoP bias obj / bd deg | min per full-size capture |")
    log("|---|---|---|---|---|---|---|---|---|---|---|---|")
    summary = {}
    for label, (spp, den, preview) in settings.items():
        minutes = (None if preview else capture_minutes(costs, spp, den))
        for d in R.DOSES_ML:
            key = f"{d:g}"
            fs = [res[label][w.name][key] for w in windows]

            def worst(region, k, spec, absolute=False, scale=1.0):
                vals = [f[region][k] for f in fs if f[region][k] is not None]
                if not vals:
                    return "-"
                return format(scale * (max(vals, key=abs) if absolute else max(vals)), spec)
            mcell = f"{minutes:.1f}" if minutes is not None else "see preview"
            log(f"| {label} | {key} | {worst('object', 's0_rel_rmse', '.3f')} ({worst('object', 's0_x_sensor', '.2f')}x) | "
                f"{worst('backdrop', 's0_rel_rmse', '.3f')} ({worst('backdrop', 's0_x_sensor', '.2f')}x) | "
                f"{worst('object', 'img_x_sensor', '.2f')}x / {worst('backdrop', 'img_x_sensor', '.2f')}x | "
                f"{worst('object', 's0_x_s0_sensor', '.2f')}x | "
                f"{worst('object', 'dop_rmse', '.4f')} / {worst('backdrop', 'dop_rmse', '.4f')} | "
                f"{worst('object', 'aop_rmse_deg', '.1f')} / {worst('backdrop', 'aop_rmse_deg', '.1f')} | "
                f"{worst('object', 's0_bias', '+.2f', True, 100)}% / {worst('backdrop', 's0_bias', '+.2f', True, 100)}% | "
                f"{worst('object', 'dop_bias', '+.4f', True)} / {worst('backdrop', 'dop_bias', '+.4f', True)} | "
                f"{worst('object', 'aop_bias_deg', '+.1f', True)} / {worst('backdrop', 'aop_bias_deg', '+.1f', True)} | {mcell} |")
        summary[label] = {"spp": spp, "denoise": den, "preview": preview, "worst": _worst(res[label]),
                          "minutes_per_full_size_capture": minutes,
                          "twin_hours": None if preview else twin_hours(costs, spp, den)}
    log("")
    ok = [(s["minutes_per_full_size_capture"], lab) for lab, s in summary.items()
          if not s["preview"] and meets_dataset_bar(s["worst"])]
    if ok:
        m, lab = min(ok)
        log(f"cheapest setting that meets the dataset bar (every analyzer image's error on the object <= "
            f"{BAR_S0_X_SENSOR:g}x its sensor noise at every dose, DoP "
            f"error <= {BAR_DOP:g}, AoP bias <= {BAR_AOP_BIAS_DEG:g} deg): {lab}, {m:.1f} min per full-size capture, "
            f"full twin {summary[lab]['twin_hours']:.0f} h")
    else:
        best = min((s["worst"]["img_object_x_sensor"], lab) for lab, s in summary.items() if not s["preview"])
        log(f"no setting meets the dataset bar; the closest on the object's images is {best[1]} at {best[0]:.2f}x sensor")
    log("")
    presets = {}
    for name in ("preview", "dataset", "reference"):
        spp, den, preview = _preset_setting(name)
        label = f"{spp} spp, {den}" + (" (preview size)" if preview else "")
        s = summary[label]
        minutes = s["minutes_per_full_size_capture"]
        frame = "full-size"
        if preview:
            minutes = _preview_minutes(base, log)
            p = QUALITY_PRESETS[name]
            frame = f"{p['width_px']}x{p['height_px']}"
        presets[name] = {"setting": label, "worst": s["worst"], "minutes_per_full_size_capture": minutes, "frame": frame,
                         "twin_hours": s["twin_hours"], "meets_dataset_bar": meets_dataset_bar(s["worst"])}
        log(preset_line(name, s["worst"], minutes, errors=True, frame=frame))
        w = s["worst"]
        log(f"quality {name} per image: worst analyzer image object {w['img_object_x_sensor']:.2f}x its sensor noise, "
            f"backdrop {w['img_backdrop_x_sensor']:.2f}x; S0 object {w['s0_object_x_s0_sensor']:.2f}x the noise of I0 + I90")
    record = {"date": time.strftime("%Y-%m-%d"), "variant": info.variant, "threads": info.threads,
              "references": refs, "test_seeds": list(TEST_SEEDS), "pass_doses_ml": list(PASS_DOSES_ML),
              "margin_px": [MARGIN_X_PX, MARGIN_Y_PX], "costs": costs, "presets": presets,
              "settings": summary, "per_window": res,
              "command": "python -m simscatter.bench --quality --record"}
    if args.record:
        _write_record(record, log)
    return record


def _preview_minutes(base, log) -> float:
    """Minutes of one preview capture (its own frame, clean + 30 ml + the rest), measured warm."""
    from ..materials import load_material
    spec = base.with_overrides({"render.quality": "preview"})
    _, s, _ = _timed_capture(spec, load_material(spec.object.material))
    log(f"  preview capture ({spec.width_px}x{spec.height_px}): {s:.1f} s")
    return s / 60.0


def _write_record(record: dict, log) -> None:
    from .._atomic import atomic_path
    from ..denoise import BIAS_FILE
    data = Path(str(resources.files("simscatter.render"))) / "data"
    bias = {"setup": "region-mean biases of denoised settings against the converged reference windows "
                     "(python -m simscatter.bench --quality --record)",
            "date": record["date"], "references": {n: {f"{e['dose_ml']:g}": e["spp_per_half"] for e in m["doses"]}
                           for n, m in record["references"].items()},
            "settings": {}}
    for label, s in record["settings"].items():
        if s["denoise"] == "off":
            continue
        bias["settings"][label] = {w: {d: {r: {k: f[r][k] for k in ("s0_bias", "dop_bias", "aop_bias_deg")}
                                           for r in ("object", "backdrop")} for d, f in per.items()}
                                   for w, per in record["per_window"][label].items()}
    for name, obj in ((RECORD, record), (BIAS_FILE, bias)):
        with atomic_path(data / name) as tmp:
            Path(tmp).write_text(json.dumps(obj, indent=1, default=float) + "\n")
        log(f"(recorded in {data / name})")


def _depth(meta: dict) -> str:
    """A reference's samples per half and dose, e.g. "2 x 10000 spp at 0 ml, 40000 at 60 ml"."""
    return "2 x " + ", ".join(f"{e['spp_per_half']}{' spp' if i == 0 else ''} at {e['dose_ml']:g} ml"
                              for i, e in enumerate(meta["doses"]))


def render_references(args, log=print) -> None:
    """``--quality-reference``: render the windows named by ``--windows`` (default all), each dose of
    :data:`simscatter.reference.DOSE_SPP_PER_HALF` that the window's file lacks at that depth."""
    names = args.windows or [w.name for w in R.WINDOWS]
    for n in names:
        R.window(n)     # unknown names fail before anything renders
    out = None if args.record else Path(args.out)
    for n in names:
        t0 = time.perf_counter()
        path = references.render_reference(R.window(n), log=log,
                                           out=None if out is None else out / R.FILE.format(n))
        log(f"{n}: written to {path} ({time.perf_counter() - t0:.0f} s)")
