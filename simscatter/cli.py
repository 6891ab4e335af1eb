"""Command line: ``simscatter info``, ``render``, ``sweep``, ``pretrain``, ``medium``, ``export``,
``evaluate``, ``table3``, ``calibrate`` and ``validate`` (docs/commands.md).

Bad input (missing or unreadable files, unknown names, out-of-range values, unwritable output)
prints one line ``simscatter: error: ...`` and exits with code 2, before anything is rendered.
"""
from __future__ import annotations

import contextlib
import functools
import math
import sys
from pathlib import Path

import click

from ._errors import EXIT_BAD_INPUT, EXIT_INTERRUPTED, one_line, report
from .config import QUALITY_PRESETS, SpecError

QUALITY_CHOICES = tuple(QUALITY_PRESETS)

#: measured in BENCHMARKS.md (scalar variant, turbid tank render, Mie plugin vs built-in hg)
SCALAR_MIE_SLOWDOWN = 80


CROP_HELP = ("render a window of the frame only, at its full pixel pitch: WIDTH or WIDTHxHEIGHT [px] (256: "
             "256x256), placed around the object from the seed so that more than half of it is object pixels")


def _parse_crop(text: str) -> tuple[int, int]:
    """``--crop``: "256" (square) or "256x320" (width x height) [px]."""
    parts = text.lower().split("x")
    try:
        vals = [int(p) for p in parts]
    except ValueError:
        vals = []
    if len(vals) not in (1, 2) or min(vals, default=0) < 1:
        raise SpecError(f"--crop = {text!r} must be a size in pixels >= 1: WIDTH or WIDTHxHEIGHT, e.g. 256 or 256x320")
    return (vals[0], vals[-1])


def _fail(msg: str) -> None:
    sys.exit(report(msg))


def bad_input_is_exit_2(fn):
    @functools.wraps(fn)
    def wrapper(*args, **kwargs):
        try:
            return fn(*args, **kwargs)
        except (SpecError, OSError) as exc:
            _fail(one_line(exc))
    return wrapper


class _Main(click.Group):
    """click's own usage errors (a bad option value, an unknown option, --out naming a file) as the
    one line ``simscatter: error: ...`` with exit 2, like every other bad input."""

    def main(self, args=None, prog_name=None, complete_var=None, standalone_mode=True, **extra):
        if not standalone_mode:
            return super().main(args, prog_name, complete_var, standalone_mode, **extra)
        try:
            rv = super().main(args, prog_name, complete_var, False, **extra)
        except click.exceptions.NoArgsIsHelpError as exc:
            exc.show()
            sys.exit(EXIT_BAD_INPUT)
        except click.ClickException as exc:
            cmd = exc.ctx.command_path if getattr(exc, "ctx", None) is not None else "simscatter"
            _fail(f"{exc.format_message()} (see '{cmd} --help')")
        except click.Abort:  # Ctrl-C (exit 1 is "finished, some samples failed")
            words = list(sys.argv[1:] if args is None else args)
            resumable = bool(words) and words[0] in ("sweep", "pretrain")
            click.echo("simscatter: interrupted" + ("; finished samples are kept: rerun the same command to "
                                                    "resume" if resumable else ""), err=True)
            sys.exit(EXIT_INTERRUPTED)
        sys.exit(rv if isinstance(rv, int) else 0)


@click.group(cls=_Main, context_settings={"help_option_names": ["-h", "--help"]})
@click.version_option(package_name="simscatter")
def main() -> None:
    """simscatter: polarimetric imaging through turbid water, rendered physically."""


@main.command()
def info() -> None:
    """Mitsuba/Dr.Jit versions, the chosen variant and why, the LLVM library, threads."""
    from .render import variant
    v = variant.setup()
    click.echo(f"mitsuba      {v.mitsuba_version}")
    click.echo(f"drjit        {v.drjit_version}")
    click.echo(f"variant      {v.variant}")
    click.echo(f"why          {v.reason}")
    click.echo(f"libLLVM      {v.libllvm or 'not used'} ({v.libllvm_reason})")
    click.echo(f"threads      {v.threads}")
    click.echo("phase        simscatter_mie / simscatter_rayleigh: Python phase-function plugins "
               + ("traced into the render kernel" if v.is_jit else "called once per lane"))
    if not v.is_jit:
        click.echo("note         scalar variant: renders are several times slower; install libllvm19")
        click.echo("note         the polarizing Mie phase function is a Python plugin, which the scalar variant "
                   f"calls once per lane: turbid renders are ~{SCALAR_MIE_SLOWDOWN}x slower than with 'hg' "
                   "(BENCHMARKS.md); 'hg' does not polarize")
        click.echo("note         a spectral response other than cie1931_y runs the Python sensor integrator, "
                   "also once per lane")


def _positive_int(name: str, value: int | None) -> None:
    if value is not None and value < 1:
        raise SpecError(f"{name} = {value} must be >= 1")


@main.command()
@click.option("--scene", "scene_path", required=True, help="scene TOML file, or a shipped scene: mus_polar3d, quick")
@click.option("--mesh", help="mesh file (OBJ/PLY/STL/GLB...) or a built-in shape name; default: the scene's")
@click.option("--name", "label", help="object name in the sample name (default: from the mesh)")
@click.option("--material", help="material preset name or TOML file; default: the scene's")
@click.option("--dose-ml", "dose_text", default=None,
              help="emulsion dose [ml], or several (10,30,60: rendered from one set of paths, one sample each); "
                   "default: the scene's last level")
@click.option("--index", "k", type=int, default=None,
              help="dose index k in the name (one dose only; default: dose / 10 ml, the real dataset's rule; other "
                   "doses: their k among the scene's levels)")
@click.option("--view", default="front", show_default=True, help="front, back, left, right or top")
@click.option("--quality", type=click.Choice(QUALITY_CHOICES),
                 help="quality preset (render.quality; docs/quality.md): its spp and denoiser; --spp wins over it")
@click.option("--spp", type=int, help="samples per pixel")
@click.option("--width", type=int, help="image width [px] (default: sensor width / 2)")
@click.option("--height", type=int, help="image height [px] (default: sensor height / 2)")
@click.option("--seed", type=int, help="random seed (stored with the sample)")
@click.option("--crop", "crop_text", help=CROP_HELP)
@click.option("--out", "out_dir", required=True, type=click.Path(file_okay=False), help="output folder")
@click.option("--exr", is_flag=True, help="also write MuS-Polar3D_EXR/<name>.exr: Stokes S0-S3 before the sensor "
                                          "model, depth and normals (linear float32)")
@click.option("--separate", is_flag=True, help="also render the object's diffuse and specular reflection apart "
                                               "(.mat keys I_diffuse_render, I_specular_render; 3 more renders each)")
@click.option("--sheet", is_flag=True, help="also write OUT/<sample>_sheet.png: the four angles, DoP and AoP, turbid "
                                            "and clean, the normal map and the mask")
@bad_input_is_exit_2
def render(scene_path, mesh, label, material, dose_text, k, view, quality, spp, width, height, seed, crop_text,
           out_dir, exr, separate, sheet) -> None:
    """Render one sample (and its clean-water reference) in the MuS-Polar3D layout; several doses
    of the same object-view render in one pass (one sample each, the clean reference once)."""
    import time

    from ._outdir import refuse_other_kind, writing
    from .config import load_scene
    from .materials import load_material
    from .medium import check_dose
    from .shapes import BUILTIN_SHAPES, VIEWS, resolve
    from .writers.mus_polar3d import MAT_BYTES_PER_PX, size_line, write_samples
    from .writers.naming import sample_index

    spec = load_scene(scene_path)
    overrides = _sampler_spp(spec, _base_overrides(spp, width, height, seed, quality))
    if mesh:
        p = Path(mesh)
        overrides["object.shape"] = str(p.resolve()) if p.suffix else mesh
    if material:
        overrides["object.material"] = material
    spec = spec.with_overrides(overrides)  # --seed lives in the spec (render.seed) from here on
    mat = load_material(spec.object.material)
    if spec.object.shape not in BUILTIN_SHAPES:
        resolve(spec.object.shape, spec.source)  # an unreadable mesh is bad input, said before anything else
    try:   # (each dose is checked against the tank by check_dose below)
        doses = [float(x) for x in dose_text.split(",")] if dose_text is not None else [spec.medium.dose_levels_ml[-1]]
    except ValueError:
        raise SpecError(f"--dose-ml = {dose_text!r} must be a number of ml or comma-separated numbers, e.g. 10,30,60") from None
    if len(set(doses)) != len(doses):
        raise SpecError(f"--dose-ml {dose_text}: each dose once")
    if k is not None and len(doses) > 1:
        raise SpecError("--index names one sample: give one --dose-ml with it")
    for d in doses:
        check_dose(spec, d)
    if view not in VIEWS:
        raise SpecError(f"--view = {view!r}; choose one of {', '.join(VIEWS)}")
    ks = {d: sample_index(d, spec.medium.dose_levels_ml, k) for d in doses}
    if len(set(ks.values())) != len(ks):
        raise SpecError(f"--dose-ml {dose_text}: two doses would get the same name")
    if any((d > 0) != (kk > 0) for d, kk in ks.items()):
        raise SpecError("--index: k = 0 is clean water (0 ml), every turbid dose has k >= 1")
    out = Path(out_dir)
    t0 = time.perf_counter()
    placement = None
    if crop_text is not None:   # placed before anything is written: an object too small for it is bad input
        from .object_view import place
        from .simulate.crop import check_size
        spec, placement = place(spec, mat, view, label, check_size(spec, _parse_crop(crop_text)), spec.render.seed)

    from .object_view import Dose, render_object_view
    from .progress import Progress
    n_write = len(set(doses) | {0.0})
    img_w, img_h = spec.image_size_px
    if n_write * MAT_BYTES_PER_PX * img_w * img_h > 100e6:  # a full-size render: say what lands
        click.echo(f"simscatter: {size_line(n_write, img_w, img_h, spec.render.spp)}", err=True)
    with writing(out):  # the folder's lock (a sweep writing there refuses this); bad input leaves no folder
        refuse_other_kind(out, "render")
        prog = Progress("render")
        seed_ = spec.render.seed
        rendered = list(render_object_view(spec, mat, view, label=label, clean_seed=seed_,
                                           doses=[Dose(ks[d], d, seed_) for d in doses if d > 0],
                                           placement=placement, separate=separate, progress=prog))
        for item in rendered:
            if item.error is not None:
                raise item.error
        clean, samples = rendered[0].capture, [r.capture for r in rendered[1:]] or [rendered[0].capture]
        prog.note("writing")
        t1 = time.perf_counter()
        # all or none: a turbid sample never lands without its clean reference
        written = write_samples(out, [r.capture for r in rendered], exr=exr)
        t_write = time.perf_counter() - t1
        if sheet:
            from . import contact_sheet
            for sample in samples:
                written.append(contact_sheet.write(
                    out / f"{sample.name}_sheet.png", sample, clean,
                    f"{sample.name}: {img_w}x{img_h}, {sample.metadata['spp']} spp, "
                    f"render.quality = {spec.render.quality}, denoise {spec.render.denoise}, seed {seed_}"))
    for p in written:
        click.echo(str(p))
    tc = clean.timings_s
    for sample in samples:
        tm = sample.timings_s
        shared = sample.metadata.get("series_pass")
        where = (f"the {img_w}x{img_h} crop at ({spec.crop[0]}, {spec.crop[1]}) of the {spec.width_px}x{spec.height_px} "
                 "frame" if spec.crop else "the frame")
        click.echo(f"{sample.name}: {img_w}x{img_h}, {sample.metadata['spp']} spp, "
                   f"dose {sample.metadata['dose_ml']:g} ml, mask {sample.metadata['mask_fraction']:.1%} of {where}; "
                   + (f"one pass with {', '.join(f'{d:g}' for d in shared['doses_ml'])} ml; " if shared else "")
                   + f"build {tm['scene_build']:.2f} s, render {tm['stokes_render']:.2f} s + clean {tc['stokes_render']:.2f} s, "
                   f"ground truth {tc['ground_truth']:.2f} s, write {t_write:.2f} s, total {time.perf_counter() - t0:.2f} s")
    if samples:
        from .quality import describe
        click.echo(describe(samples[0].metadata["quality"]))


def _parse_doses(text: str, option: str = "--doses") -> list[float]:
    try:
        doses = [float(x) for x in text.split(",") if x.strip()]
    except ValueError:
        raise SpecError(f"{option} = {text!r} must be comma-separated numbers, e.g. 0,10,20") from None
    if not doses or not all(math.isfinite(d) and d >= 0 for d in doses):
        raise SpecError(f"{option} = {text!r} must be finite numbers >= 0")
    return doses


@main.command()
@click.option("--scene", "scene_path", required=True, help="scene TOML file")
@click.option("--stock", help="emulsion stock (built-in name or stock TOML); default: the scene's")
@click.option("--doses", help="comma-separated doses [ml]; default: the scene's dose levels")
@click.option("--calibrate", "csv_path", help="CSV of measured dose_ml,ntu: fit the stock's concentration scale")
@click.option("--plot", "plot_path", help="write the turbidity curve and spectra to this PNG")
@bad_input_is_exit_2
def medium(scene_path, stock, doses, csv_path, plot_path) -> None:
    """Per dose: volume fraction, NTU, sigma_s, sigma_a, c, g at 450/550/650 nm and optical depths."""
    from . import medium as med
    from .config import load_scene

    if plot_path and Path(plot_path).suffix.lower() != ".png":
        raise SpecError(f"--plot {plot_path}: the plot is a PNG; name it <file>.png")
    spec = load_scene(scene_path)
    if stock:
        spec = spec.with_overrides({"medium.stock": str(Path(stock).resolve()) if stock.endswith(".toml") else stock})
    if csv_path:
        spec = spec.with_overrides({"medium.turbidity_curve": str(Path(csv_path).resolve())})
    doses = _parse_doses(doses) if doses else spec.medium.dose_levels_ml
    stk = med.stock_for(spec)
    scale, base, fit = med.calibration(spec, stk)
    if fit is not None:
        click.echo(fit.report())
    t = spec.tank
    across_m = t.inner_depth_m
    to_object_m = max(t.inner_depth_m / 2 + spec.object.offset_m[2] - spec.object.size_m / 2, 0.0)
    click.echo(f"stock {stk.name}, water {spec.water_volume_ml:g} ml, concentration_scale {scale:.5g}, "
               f"base {base:.4g} NTU; optical depths at 550 nm across the tank ({across_m:g} m) and "
               f"along the camera-object water path ({to_object_m:.3g} m); coefficients in 1/m")
    cols = ["dose_ml", "vol_frac", "NTU"] + [f"{q}@{w}" for q in ("sig_s", "sig_a", "c", "g") for w in (450, 550, 650)]
    cols += ["OD_tank", "OD_obj"]
    click.echo(" ".join(f"{c:>10}" for c in cols))
    rows = []
    for d in doses:
        c = med.coefficients(spec, d, stk, scale, base)
        rows.append(c)
        vals = [d, c.volume_fraction, c.ntu]
        for q in ("sigma_s_per_m", "sigma_a_per_m", "sigma_t_per_m", "g"):
            for w in (450.0, 550.0, 650.0):
                vals.append(c.at(q, w))
        c550 = c.at("sigma_t_per_m", 550.0)
        vals += [c550 * across_m, c550 * to_object_m]
        click.echo(" ".join(f"{v:>10.4g}" for v in vals))
    if plot_path:
        _plot_medium(Path(plot_path), rows, fit)
        click.echo(f"wrote {plot_path}")


def _plot_medium(path: Path, rows, fit) -> None:

    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    import numpy as np

    fig, (a, b) = plt.subplots(1, 2, figsize=(11, 4.2))
    a.plot([r.dose_ml for r in rows], [r.ntu for r in rows], "o-", label="model")
    if fit is not None:
        a.plot(fit.doses_ml, fit.ntu_measured, "ks", mfc="none", label="measured")
        a.plot(fit.doses_ml, fit.ntu_fitted, "r--", label=f"fit (R^2 = {fit.r_squared:.4f})")
    a.set_xlabel("emulsion dose [ml]")
    a.set_ylabel("turbidity [NTU]")
    a.legend()
    a.set_title("turbidity curve")
    for r in rows:
        b.plot(r.wavelength_nm, np.asarray(r.sigma_s_per_m), label=f"{r.dose_ml:g} ml")
    b.set_xlim(400, 700)
    b.set_xlabel("wavelength [nm]")
    b.set_ylabel("sigma_s [1/m]")
    b.legend(fontsize=8)
    b.set_title("scattering coefficient")
    fig.tight_layout()
    from ._atomic import atomic_path
    try:
        with atomic_path(path) as tmp:
            fig.savefig(tmp, dpi=110, format="png")  # the format from the option, never the temporary's name
    finally:
        plt.close(fig)



# --------------------------------------------------------------------------- evaluate


@main.command()
@click.option("--dataset", "dataset_dir", required=True, help="folder in the MuS-Polar3D layout (MuS-Polar3D_Mat/...)")
@click.option("--method", "method_names", multiple=True,
              help="descattering method: a built-in (identity, dcp, retinex, schechner_karpel, oracle), "
                   "learned:WEIGHTS.pt (a network of python -m simscatter.learn train, run in-process), "
                   "module:function, or a shell command with {input} and {output} (.npy files); repeatable; "
                   "default: every built-in")
@click.option("--normals", "predictor_names", multiple=True,
              help="normal predictor: 'sfp' (physics shape from polarization), learned:WEIGHTS.pt (normal "
                   "weights of python -m simscatter.learn train), module:function or a shell "
                   "command (writes (H, W, 3) normals); repeatable; default: sfp; 'none' to skip")
@click.option("--out", "out_dir", required=True, type=click.Path(file_okay=False), help="report folder")
@click.option("--make-truth", is_flag=True, help="first compute missing MuS-Polar3D_Truth/<name>.npz from the sidecars "
                                                  "(three renders per turbid sample) for the oracle")
@click.option("--enhance", "enhance", help="write this method's output into each sample's enhanced_images")
@click.option("--heatmaps", type=int, default=2, show_default=True, help="error heat maps for this many object-views")
@click.option("--timeout", "timeout_s", type=float, default=600.0, show_default=True,
              help="seconds one method or predictor may take on one sample (user methods run in their own "
                   "process group, killed when it runs out; learned: networks run in-process, without it)")
@bad_input_is_exit_2
def evaluate(dataset_dir, method_names, predictor_names, out_dir, make_truth, enhance, heatmaps, timeout_s) -> None:
    """Score descattering methods and normal predictors against the dataset's ground truth."""
    from .descatter import evaluate as ev
    from .descatter.methods import BUILTINS, load_method
    from ._outdir import writing
    from .descatter.sfp import PREDICTORS

    paths = ev.sample_paths(dataset_dir)
    names = list(method_names) or list(BUILTINS)
    if len(set(names)) != len(names):
        raise SpecError("--method: each method once")
    if not (math.isfinite(timeout_s) and timeout_s > 0):
        raise SpecError(f"--timeout = {timeout_s} must be a number of seconds > 0")
    methods = [load_method(n, timeout_s=timeout_s) for n in names]
    preds = [] if list(predictor_names) == ["none"] else [load_method(n, PREDICTORS, timeout_s)
                                                          for n in (predictor_names or ["sfp"])]
    if enhance is not None and enhance not in names:
        raise SpecError(f"--enhance {enhance!r} must be one of the --method values ({', '.join(names)})")
    if heatmaps < 0:
        raise SpecError(f"--heatmaps = {heatmaps} must be >= 0")
    with contextlib.ExitStack() as held:
        held.enter_context(writing(Path(out_dir)))
        if (make_truth or enhance) and Path(dataset_dir).resolve() != Path(out_dir).resolve():
            # they write into the dataset: hold its lock too (a sweep writing there refuses this)
            held.enter_context(writing(Path(dataset_dir)))
        if make_truth:
            from .simulate.truth import make_truth
            make_truth(dataset_dir, paths, log=click.echo)
        res = ev.evaluate(dataset_dir, methods, preds, out_dir, heatmaps=heatmaps, enhance=enhance,
                          log=click.echo)
    n_fail = sum(r["status"] == "failed" for r in res.image_rows + res.normal_rows)
    click.echo(f"evaluated {len({r['name'] for r in res.image_rows})} samples x {len(methods)} methods"
               f"{f', {n_fail} failures (see report.md)' if n_fail else ''}; wrote {Path(out_dir) / 'report.md'}")
    for name, why in res.bad_samples:
        click.echo(f"simscatter: {name} could not be evaluated: {why}", err=True)
    if res.bad_samples:  # finished, some samples failed (their files): exit 1, as a sweep's
        sys.exit(1)


# --- sweeps and pretraining sets (simscatter.sweep) ---------------------------------------------

def _executor(workers: int, scheduler: str | None, kind: str, threads: int | None):
    from .sweep import executors
    _positive_int("--workers", workers)
    _positive_int("--threads", threads)
    if scheduler or kind == "dask":
        return executors.DaskExecutor(workers, scheduler, threads)
    if workers == 1 and kind == "auto":
        return executors.InProcess(threads)
    if kind == "auto":
        try:
            import dask.distributed  # noqa: F401
            return executors.DaskExecutor(workers, None, threads)
        except ImportError:
            pass
    return executors.ProcessPool(workers, threads)


def _base_overrides(spp, width, height, seed, quality=None) -> dict:
    """The spec overrides of the common options (checked); ``--seed`` becomes ``render.seed``, the
    one place every command reads the seed from. ``--quality`` first: the keys given with it win."""
    for n, v in (("--spp", spp), ("--width", width), ("--height", height)):
        _positive_int(n, v)
    if seed is not None and not 0 <= seed < 2**31:
        raise SpecError(f"--seed = {seed} must be in [0, 2^31)")
    ovr = {"render.quality": quality, "render.spp": spp, "render.width_px": width, "render.height_px": height,
           "render.seed": seed}
    return {k: v for k, v in ovr.items() if v is not None}


def _sampler_spp(spec, ovr: dict) -> dict:
    """``ovr`` with render.spp as the scene's sampler takes it (Mitsuba's stratified sampler rounds
    32 up to 36): the count recorded and rendered is the one said, in one plain line."""
    from .render.scene import sampler_spp
    s = spec.with_overrides(ovr)
    eff = sampler_spp(s.render.sampler, s.render.spp)
    if eff != s.render.spp:
        click.echo(f"simscatter: note: {s.render.spp} spp rounded up to {eff} spp, the next count the scene's "
                   f"{s.render.sampler} sampler takes (render.sampler = \"independent\" takes any)", err=True)
        ovr = dict(ovr, **{"render.spp": eff})
    return ovr


def _finish(summary, out_dir, executor) -> None:
    click.echo(f"{summary.ok}/{summary.total} samples in {out_dir} ({summary.resumed} already done, "
               f"{summary.attempted} rendered by this run, {executor.name}, {summary.seconds:.1f} s); "
               + ", ".join(f"{k} {v}" for k, v in summary.counts.items()) + " rows in the split lists")
    if summary.failed:
        click.echo(f"simscatter: {summary.failed} of {summary.total} samples failed: see {Path(out_dir) / 'manifest.csv'}",
                   err=True)
        if summary.no_space:
            click.echo(f"simscatter: {summary.no_space} of them did not fit on the disk of {out_dir}: free space and "
                       "rerun the same command to resume", err=True)
        sys.exit(1)


def _canonical(cmd: str, pairs) -> str:
    """The command as the dataset README records it: the options that decide the bytes only."""
    return " ".join([f"simscatter {cmd}"] + [k if v is True else f"{k} {v}" for k, v in pairs if v not in (None, False)])


_sweep_common = [
    click.option("--scene", "scene_path", required=True, help="scene TOML file, or a shipped scene: mus_polar3d, quick"),
    click.option("--objects", "objects_spec", required=True,
                 help="folder with objects.csv (file,material[,name][,split]) or shapes: sphere,vase:glazed_ceramic"),
    click.option("--out", "out_dir", required=True, type=click.Path(file_okay=False), help="output folder"),
    click.option("--workers", type=int, default=1, show_default=True,
                 help="worker processes on this machine (> 1: a Dask LocalCluster, or a process pool)"),
    click.option("--scheduler", help="address of a running Dask scheduler (tcp://host:port); workers share --out"),
    click.option("--executor", "kind", type=click.Choice(["auto", "process", "dask"]), default="auto",
                 show_default=True, help="with --workers > 1: Dask LocalCluster or a plain process pool"),
    click.option("--threads", type=int, help="Dr.Jit threads per worker (default: cores / workers)"),
    click.option("--quality", type=click.Choice(QUALITY_CHOICES),
                 help="quality preset (render.quality; docs/quality.md): its spp and denoiser; --spp wins over it"),
    click.option("--spp", type=int, help="samples per pixel"),
    click.option("--width", type=int, help="image width [px]"),
    click.option("--height", type=int, help="image height [px]"),
    click.option("--seed", type=int, help="global seed (default: the scene's render.seed)"),
    click.option("--split", "split_text", default="8:1:1", show_default=True, help="train:val:test ratios, by object"),
    click.option("--truth", is_flag=True, help="also write MuS-Polar3D_Truth/<name>.npz for the evaluation's oracle "
                                                "(three more renders per turbid sample)"),
    click.option("--crop", "crop_text", help=CROP_HELP + "; one window per object-view"),
]


def _with_common(fn):
    for opt in reversed(_sweep_common):
        fn = opt(fn)
    return fn


@main.command()
@_with_common
@click.option("--views", default="front,back,left,right,top", show_default=True, help="comma-separated views")
@click.option("--doses", "doses_text", help="comma-separated doses [ml] starting at 0; default: the scene's levels")
@click.option("--independent-doses", is_flag=True, help="a seed and a render per dose instead of correlated "
                                                        "sampling (implies --doses-per-pass 1)")
@click.option("--doses-per-pass", type=int, default=None,
              help="turbid doses of an object-view rendered from one set of paths [default: 0 = all; 1 = each its own]")
@click.option("--exr", is_flag=True, help="also write MuS-Polar3D_EXR/<name>.exr per sample (Stokes S0-S3 before "
                                          "the sensor model, depth, normals)")
@click.option("--separate", is_flag=True, help="also render each sample's diffuse and specular reflection apart "
                                               "(I_diffuse_render, I_specular_render; 3 more renders each)")
@bad_input_is_exit_2
def sweep(scene_path, objects_spec, out_dir, workers, scheduler, kind, threads, quality, spp, width, height, seed,
          split_text, truth, crop_text, views, doses_text, independent_doses, doses_per_pass, exr, separate) -> None:
    """Every object x view x dose in the MuS-Polar3D layout, with split lists, manifest and README.
    Resumable: rerun the same command to finish an interrupted run. Exit 1 if some samples failed."""
    from .config import load_scene
    from .sweep.plan import parse_objects, parse_ratios, plan_sweep
    from .sweep.run import run_plan

    spec = load_scene(scene_path)
    ovr = _sampler_spp(spec, _base_overrides(spp, width, height, seed, quality))
    if doses_text:
        dl = _parse_doses(doses_text)
        if len(dl) < 2 or dl[0] != 0 or any(b <= a for a, b in zip(dl, dl[1:])):
            raise SpecError(f"--doses = {doses_text!r} must start at 0 (k = 0 is clean water) and increase")
        ovr["medium.dose_levels_ml"] = dl
    ratios = parse_ratios(split_text)
    global_seed = spec.with_overrides(ovr).render.seed
    objects = parse_objects(objects_spec, spec.object.material, global_seed)
    view_list = [v.strip() for v in views.split(",") if v.strip()]
    if independent_doses and doses_per_pass not in (None, 1):
        raise SpecError("--independent-doses renders each dose with its own seed: it needs --doses-per-pass 1")
    per_pass = doses_per_pass if doses_per_pass is not None else (1 if independent_doses else 0)
    plan = plan_sweep(scene_path, objects, views=view_list, base_overrides=ovr,
                      global_seed=global_seed, ratios=ratios,
                      correlated=not independent_doses, truth=truth, exr=exr, separate=separate,
                      doses_per_pass=per_pass, crop=_parse_crop(crop_text) if crop_text else None)
    executor = _executor(workers, scheduler, kind, threads)
    command = _canonical("sweep", [("--scene", Path(scene_path).name), ("--objects", objects_spec),
                                   ("--views", ",".join(view_list)), ("--doses", doses_text), ("--quality", quality), ("--spp", spp),
                                   ("--width", width), ("--height", height), ("--seed", seed),
                                   ("--split", split_text), ("--independent-doses", independent_doses or None),
                                   ("--truth", truth or None), ("--exr", exr or None),
                                   ("--separate", separate or None), ("--doses-per-pass", doses_per_pass),
                                   ("--crop", crop_text), ("--out", "DIR")])
    _finish(run_plan(plan, out_dir, executor, command), out_dir, executor)


@main.command()
@_with_common
@click.option("--count", type=int, required=True, help="number of turbid samples (each with its clean reference)")
@click.option("--dose-range", "dose_range", default="5,60", show_default=True, help="lo,hi dose [ml], drawn uniformly")
@click.option("--ntu-range", "ntu_range", help="lo,hi turbidity [NTU] drawn uniformly instead (the scene's turbidity curve)")
@click.option("--doses-per-config", type=int, default=1, show_default=True,
              help="turbid doses per drawn configuration, rendered from one set of paths (must divide --count)")
@bad_input_is_exit_2
def pretrain(scene_path, objects_spec, out_dir, workers, scheduler, kind, threads, quality, spp, width, height, seed,
             split_text, truth, crop_text, count, dose_range, ntu_range, doses_per_config) -> None:
    """A randomized pretraining set: material within its class ranges, view, pose, scale and offset,
    lighting, texture class and dose (or NTU) drawn per sample from the seed; same layout, parameters
    in the sidecars."""
    from .config import load_scene
    from .sweep.plan import parse_objects, parse_ratios, plan_pretrain
    from .sweep.run import run_plan

    spec = load_scene(scene_path)
    ovr = _sampler_spp(spec, _base_overrides(spp, width, height, seed, quality))
    lohi = _parse_doses(dose_range, "--dose-range")
    if len(lohi) != 2:
        raise SpecError(f"--dose-range = {dose_range!r} must be lo,hi")
    ntu_lohi = None
    if ntu_range:
        ntu_lohi = _parse_doses(ntu_range, "--ntu-range")
        if len(ntu_lohi) != 2:
            raise SpecError(f"--ntu-range = {ntu_range!r} must be lo,hi")
    global_seed = spec.with_overrides(ovr).render.seed
    plan = plan_pretrain(scene_path, parse_objects(objects_spec, spec.object.material, global_seed), count=count,
                         base_overrides=ovr, global_seed=global_seed,
                         dose_range_ml=tuple(lohi), ratios=parse_ratios(split_text), truth=truth,
                         ntu_range=tuple(ntu_lohi) if ntu_lohi else None, doses_per_config=doses_per_config,
                         crop=_parse_crop(crop_text) if crop_text else None)
    executor = _executor(workers, scheduler, kind, threads)
    command = _canonical("pretrain", [("--scene", Path(scene_path).name), ("--objects", objects_spec),
                                      ("--count", count), ("--doses-per-config", doses_per_config if doses_per_config > 1 else None),
                                      ("--dose-range", None if ntu_range else dose_range),
                                      ("--ntu-range", ntu_range), ("--quality", quality), ("--spp", spp),
                                      ("--width", width), ("--height", height), ("--seed", seed),
                                      ("--split", split_text), ("--truth", truth or None), ("--crop", crop_text),
                                      ("--out", "DIR")])
    _finish(run_plan(plan, out_dir, executor, command), out_dir, executor)



# ----------------------------------------------------------------------------------------------
# simscatter validate: Eq. 1 vs renders, Beer-Lambert, Malus' law -> a report

@main.command()
@click.option("--scene", "scene_path", required=True, type=click.Path(), help="scene TOML (the rig)")
@click.option("--out", "out_dir", required=True, type=click.Path(file_okay=False), help="report folder")
@click.option("--quick", is_flag=True, help="tiny resolution and few samples (a smoke run, not the report)")
@click.option("--width", type=int, help="image width of the Eq. 1 comparison [px]")
@click.option("--height", type=int, help="image height of the Eq. 1 comparison [px]")
@click.option("--spp", type=int, help="samples per pixel and seed of the single-scatter render")
@click.option("--seeds", "n_seeds", type=int, help="independent renders per dose (>= 2: the noise estimate)")
@click.option("--seed", type=int, help="first seed (the others are seed + 1000 i)")
@click.option("--doses", help="comma-separated doses [ml] > 0; default: the scene's doses > 0")
@bad_input_is_exit_2
def validate(scene_path, out_dir, quick, width, height, spp, n_seeds, seed, doses) -> None:
    """Physics validation report: Markdown + PNG + CSV in --out."""
    import dataclasses

    from . import validate as val
    from ._outdir import writing
    from .config import load_scene, unbiased

    spec = unbiased(load_scene(scene_path), "validate")
    if spec.lighting.spectrum != "flat":
        raise SpecError(f"lighting.spectrum = {spec.lighting.spectrum!r}: validate compares with Eq. 1 for spectrally "
                        "flat lights; use a scene with lighting.spectrum = \"flat\"")
    for n, v in (("--width", width), ("--height", height), ("--spp", spp)):
        _positive_int(n, v)
    if n_seeds is not None and n_seeds < 2:
        raise SpecError(f"--seeds = {n_seeds} must be >= 2 (the Monte Carlo error is estimated from them)")
    if seed is not None and not (0 <= seed < 2**31 - 10000):
        raise SpecError(f"--seed = {seed} must be in [0, 2^31 - 10000)")
    dose_list = None
    if doses is not None:
        dose_list = tuple(_parse_doses(doses))
        if not all(d > 0 for d in dose_list):
            raise SpecError(f"--doses = {doses!r}: validate needs doses > 0 ml (0 ml has nothing to scatter)")
    out = Path(out_dir)
    st = val.QUICK if quick else val.Settings()
    changes = {"width_px": width, "height_px": height, "spp_single": spp, "n_seeds": n_seeds, "seed": seed,
               "doses_ml": dose_list}
    st = dataclasses.replace(st, **{k: v for k, v in changes.items() if v is not None})
    from .progress import Progress
    with writing(out):
        click.echo(f"validate: {spec.name}, {st.width_px}x{st.height_px} px -> {out}")
        val.run_suite(spec, out, st, log=click.echo, progress=Progress("validate"))
    click.echo(f"wrote {out / 'report.md'}")


# ----------------------------------------------------------------------------------------------
# simscatter export: the tree the authors' training repositories read

@main.command()
@click.option("--dataset", "dataset_dir", required=True, help="folder in the MuS-Polar3D layout (a sweep or render output)")
@click.option("--for", "target", required=True, type=click.Choice(["mus-polar3d", "my-net", "ud-sfpnet", "mamba-sfp"]),
              help="the training repository whose config.py paths to write")
@click.option("--out", "out_dir", required=True, type=click.Path(), help="the tree (e.g. a clone of that repository)")
@bad_input_is_exit_2
def export(dataset_dir, target, out_dir) -> None:
    """Split lists and links to the .mat files where that repository's config reads them."""
    from . import export as ex
    r = ex.export(dataset_dir, target, out_dir)
    t = ex.TARGETS[target]
    if r.generated_lists:
        click.echo(f"simscatter: note: {dataset_dir} has no split lists; every sample with k >= 1 is in all four",
                   err=True)
    click.echo(f"{Path(out_dir) / t.folder / t.mat_folder}: {r.mat_count} .mat ({r.link_kind})"
               + (f", {r.removed} stale links removed" if r.removed else ""))
    for p in r.lists.values():
        click.echo(str(p))
    for w in r.warnings:
        click.echo(f"simscatter: warning: {w}", err=True)
    click.echo(f"run {t.repo}'s train.py from {out_dir}")


# ----------------------------------------------------------------------------------------------
# simscatter calibrate and table3: fit the twin to captures; the paper's Table III

@main.command()
@click.option("--real", "real_dir", required=True, help="captures in the MuS-Polar3D layout (MuS-Polar3D_Mat/*.mat)")
@click.option("--scene", "scene_path", required=True, type=click.Path(), help="the scene whose unknowns to fit")
@click.option("--out", "out_path", required=True, type=click.Path(dir_okay=False), help="fitted scene TOML to write")
@click.option("--nodes", "n_nodes", type=int, default=9, show_default=True, help="surrogate dilution nodes")
@click.option("--width", type=int, default=64, show_default=True, help="surrogate render width [px]")
@click.option("--height", type=int, default=54, show_default=True, help="surrogate render height [px]")
@click.option("--spp", type=int, default=64, show_default=True,
              help="surrogate samples per pixel (calibrate.SURROGATE_SPP)")
@click.option("--seed", type=int, default=0, show_default=True,
              help="surrogate render seeds: this one and the next (their difference is its error; in the output)")
@click.option("--scale-range", type=float, default=3.0, show_default=True,
              help="search concentration_scale within [scene / r, scene x r]")
@click.option("--doses", "doses_text",
              help="the doses of captures without a sidecar: 'real' (k x 10 ml, the real dataset's names), "
                   "K=ML pairs (1=10,2=20) or a CSV file with columns k,dose_ml; sidecars' doses win")
@click.option("--materials", "materials_csv", type=click.Path(dir_okay=False),
              help="each object's material: a CSV object,material (a preset or a material TOML), or the objects.csv "
                   "a sweep's --objects folder holds; every object of the data must be listed. Without it every "
                   "object is rendered as the scene's object.material (warned about)")
@bad_input_is_exit_2
def calibrate(real_dir, scene_path, out_path, n_nodes, width, height, spp, seed, scale_range, doses_text,
              materials_csv) -> None:
    """Fit concentration_scale and the radiances to captures (the exposure gain is held: the images fix
    only gain x radiance); write a scene file."""
    from . import calibrate as cal
    from ._outdir import check_writable
    from .config import load_scene, unbiased

    spec = unbiased(load_scene(scene_path), "calibrate")
    for n, v in (("--nodes", n_nodes), ("--width", width), ("--height", height), ("--spp", spp)):
        _positive_int(n, v)
    if not 0 <= seed < 2**31 - 1:
        raise SpecError(f"--seed = {seed} must be in [0, 2^31 - 1) (the surrogate renders with it and the next)")
    out = Path(out_path)
    if out.is_dir():
        raise SpecError(f"--out {out_path} is a folder; name the scene file to write (e.g. fitted.toml)")
    doses = cal.parse_doses(doses_text)
    stats = cal.read_data(real_dir, doses)  # bad input fails here, before any rendering
    if materials_csv is not None:
        cal.read_materials(materials_csv, stats.objects)
    if not out.parent.exists():
        raise SpecError(f"--out {out_path}: folder {out.parent} does not exist")
    check_writable(out.parent)
    f = cal.calibrate(spec, real_dir, scale_range=scale_range, n_nodes=n_nodes, width_px=width, height_px=height,
                      spp=spp, seed=seed, doses=doses, materials=materials_csv, log=lambda m: click.echo(m, err=True))
    for line in cal.report_lines(f):
        click.echo(line)
    for w in cal.fit_warnings(f):
        click.echo(f"simscatter: warning: {w}", err=True)
    click.echo(f"surrogate rendered in {f.table.seconds:.0f} s")
    click.echo(f"wrote {cal.write_scene(f, scene_path, out, spec.name)}")


@main.command()
@click.option("--dataset", "dataset_dir", required=True, help="folder in the MuS-Polar3D layout (MuS-Polar3D_Mat/...)")
@click.option("--out", "out_dir", required=True, type=click.Path(file_okay=False), help="report folder")
@click.option("--method", "method_names", multiple=True,
              help="descattering method (as for evaluate); repeatable; default: every built-in")
@bad_input_is_exit_2
def table3(dataset_dir, out_dir, method_names) -> None:
    """The paper's Table III on a dataset: PSNR and SSIM over the frame, 10-60 ml, beside the paper's."""
    from . import table3 as t3
    from ._outdir import writing
    from .descatter import evaluate as ev
    from .descatter.methods import BUILTINS, load_method

    ev.sample_paths(dataset_dir)
    names = list(method_names) or list(BUILTINS)
    if len(set(names)) != len(names):
        raise SpecError("--method: each method once")
    methods = [load_method(n) for n in names]
    with writing(Path(out_dir)):
        t = t3.table3(dataset_dir, methods, out_dir, log=click.echo)
    click.echo(t3.markdown(t))
    click.echo(f"wrote {Path(out_dir) / t3.MD_NAME} and {Path(out_dir) / t3.CSV_NAME}")


if __name__ == "__main__":
    main()
