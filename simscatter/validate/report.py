"""The validation report: Markdown, PNG maps and plots, CSV tables and ``results.json`` from the
numbers of :mod:`.checks`. Every file is written atomically, and only after all checks ran."""
from __future__ import annotations

import csv
import json
from dataclasses import asdict
from pathlib import Path

import numpy as np

from .._atomic import atomic_path
from .checks import (
    DOSE_FIELDS,
    MAX_REL_SE,
    PANEL_RADIANCE,
    RIG_FIELDS,
    SIGNAL_FRACTION,
    SINGLE_SCATTER_MAX_DEPTH,
    BeerLambertRow,
    DoseResult,
)


def write_report(out_dir, spec, st, res: dict, backend) -> None:
    """Write ``out_dir``/{report.md, eq1_per_dose.csv, beer_lambert.csv, malus.csv, schechner_karpel.csv,
    eq1_rig_lights.csv, summary.png, dose_<ml>ml.png, results.json} from :func:`.checks.run_checks`'
    ``res``; ``backend``: the Mitsuba variant's info (recorded in the report)."""
    light, results, bl, malus = res["light"], res["doses"], res["beer_lambert"], res["malus"]
    timing, sk, rig = res["timing"], res["schechner_karpel"], res["rig_lights"]
    v = backend
    out = Path(out_dir)
    _write_csv(out / "eq1_per_dose.csv", [{k: getattr(r, k) for k in DOSE_FIELDS} for r in results])
    _write_csv(out / "beer_lambert.csv", [asdict(b) for b in bl])
    _write_csv(out / "malus.csv", malus)
    if sk:
        _write_csv(out / "schechner_karpel.csv", sk)
    if rig:
        _write_csv(out / "eq1_rig_lights.csv", [{k: getattr(r, k) for k in RIG_FIELDS} for r in rig])
    for r in results:
        _plot_dose(out / f"dose_{r.dose_ml:g}ml.png", r)
    _plot_summary(out / "summary.png", results, bl)
    meta = {"scene": spec.name, "light_position_m": list(light.position_m), "light_intensity_w_per_sr": light.intensity_w_per_sr,
            "settings": asdict(st), "single_scatter_max_depth": SINGLE_SCATTER_MAX_DEPTH, "variant": v.variant,
            "mitsuba": v.mitsuba_version, "full_frame_timing": timing}
    _atomic_write(out / "results.json", lambda tmp: Path(tmp).write_text(json.dumps(
        meta | {"doses": [{k: getattr(r, k) for k in DOSE_FIELDS} for r in results],
                "beer_lambert": [asdict(b) for b in bl], "malus": malus, "schechner_karpel": sk,
                "rig_lights": [{k: getattr(r, k) for k in RIG_FIELDS} for r in rig]},
        indent=2, default=float) + "\n"))
    _atomic_write(out / "report.md", lambda tmp: Path(tmp).write_text(
        _markdown(spec, light, st, results, bl, malus, timing, v, sk, rig)))


def _atomic_write(path: Path, writer):
    with atomic_path(path) as tmp:
        writer(tmp)


def _write_csv(path: Path, rows: list[dict]):
    def w(tmp):
        with open(tmp, "w", newline="") as f:
            out = csv.DictWriter(f, fieldnames=list(rows[0]))
            out.writeheader()
            for r in rows:
                out.writerow({k: (f"{v:.6g}" if isinstance(v, float) else v) for k, v in r.items()})
    _atomic_write(path, w)


def _plot_dose(path: Path, r: DoseResult):
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    m = r.maps
    panels = [("Eq. 1 S0", m["eq1"][..., 0], "viridis", None), ("single-scatter render S0", m["single"][..., 0], "viridis", None),
              ("rel. error (render - Eq.1)/Eq.1", np.where(m["mask"], m["rel"], np.nan), "RdBu_r", (-0.1, 0.1)),
              ("DoP Eq. 1", m["dop_eq1"], "magma", (0, 1)), ("DoP single render", m["dop_single"], "magma", (0, 1)),
              ("DoP full render", m["dop_full"], "magma", (0, 1)),
              ("MS excess full/single", np.where(m["mask"], m["excess"], np.nan), "plasma", None),
              ("full render S0", m["full"][..., 0], "viridis", None)]
    fig, axes = plt.subplots(2, 4, figsize=(15, 6))
    vmax = max(m["eq1"][..., 0].max(), m["single"][..., 0].max())
    for ax, (title, img, cmap, lim) in zip(axes.ravel(), panels):
        if lim is None and "S0" in title and "full" not in title:
            lim = (0, vmax)
        im = ax.imshow(img, cmap=cmap, vmin=lim[0] if lim else None, vmax=lim[1] if lim else None)
        ax.set_title(title, fontsize=9)
        ax.axis("off")
        fig.colorbar(im, ax=ax, fraction=0.04)
    fig.suptitle(f"{r.dose_ml:g} ml: mean |rel err| {100 * r.mean_rel_err:.2f}% (noise alone {100 * r.noise_mean_rel_err:.2f}%), "
                 f"DoP {r.dop_single:.3f} vs {r.dop_eq1:.3f}, MS excess {r.ms_excess:.2f}x")
    fig.tight_layout()
    _atomic_write(path, lambda tmp: fig.savefig(tmp, dpi=90, format="png"))
    plt.close(fig)


def _plot_summary(path: Path, results: list[DoseResult], bl: list[BeerLambertRow]):
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    doses = [r.dose_ml for r in results]
    fig, ax = plt.subplots(1, 4, figsize=(17, 4))
    ax[0].plot(doses, [100 * r.mean_rel_err for r in results], "o-", label="mean |rel err|")
    ax[0].plot(doses, [100 * r.p95_rel_err for r in results], "s-", label="95th percentile")
    ax[0].plot(doses, [100 * r.noise_mean_rel_err for r in results], "k--", label="MC noise alone (mean)")
    ax[0].axhline(3.0, color="r", lw=0.8)
    ax[0].set(xlabel="dose [ml]", ylabel="%", title="single-scatter render vs Eq. 1 (S0)")
    ax[0].legend(fontsize=8)
    ax[1].plot(doses, [r.dop_eq1 for r in results], "o-", label="Eq. 1")
    ax[1].plot(doses, [r.dop_single for r in results], "x--", label="single-scatter render")
    ax[1].plot(doses, [r.dop_full for r in results], "s-", label="full render")
    ax[1].set(xlabel="dose [ml]", ylabel="DoP", title="DoP of the backscatter (frame)")
    ax[1].legend(fontsize=8)
    ax[2].plot(doses, [r.ms_excess for r in results], "o-")
    ax[2].fill_between(doses, [r.ms_excess_p05 for r in results], [r.ms_excess_p95 for r in results], alpha=0.3,
                       label="5-95% of pixels")
    ax[2].set(xlabel="dose [ml]", ylabel="full / single", title="multiple-scattering excess")
    ax[2].legend(fontsize=8)
    for spectral, mk in ((False, "o"), (True, "s")):
        rows = [b for b in bl if b.spectral == spectral]
        if rows:
            ax[3].errorbar([b.tau_550 for b in rows], [100 * b.rel_err for b in rows],
                           yerr=[200 * b.rel_se for b in rows], fmt=mk, capsize=3,
                           label="spectral sigma_t" if spectral else "flat sigma_t")
    ax[3].axhline(1.0, color="r", lw=0.8)
    ax[3].axhline(-1.0, color="r", lw=0.8)
    ax[3].set(xlabel="optical depth tau (550 nm)", ylabel="rendered / exp(-c d) - 1 [%]", title="Beer-Lambert (2 SE bars)")
    ax[3].legend(fontsize=8)
    fig.tight_layout()
    _atomic_write(path, lambda tmp: fig.savefig(tmp, dpi=90, format="png"))
    plt.close(fig)


def _rig_markdown(st, rig) -> list[str]:
    L = ["\n## 5. Eq. 1 with the rig's own lights\n"]
    L.append(f"Object-free tank lit as in a capture: the uniform environment, the ceiling panel (null BSDF: its radiance "
             f"adds to the environment behind it, tests/test_eq1.py) and the backdrop, {st.rig_width_px}x{st.rig_height_px} px. "
             "**Eq. 1** (`eq1.evaluate_rig`): at each of "
             f"{st.rig_nodes} Gauss-Legendre nodes along each refracted pixel ray, {st.rig_dirs} incident directions (two "
             "strata, the cap that sees the panel denser, a randomly shifted Fibonacci lattice per node); each traced back "
             "to the wall it meets, through the glass slab (Fresnel for s and p, the slab's internal reflections summed), "
             "total internal reflection and the partially reflected branches followed until their weight is below 0.5%, "
             "the radiance outside the exit ray (backdrop, environment, panel), exp(-sigma_t) over the whole in-water path, "
             "the full Mie matrix (s11, s12, s33, s34) with the Stokes rotations, and the front wall and response "
             "weighting of section 1. **Render** (`simscatter_single`, `render/single.py`): Mitsuba's walls, phase "
             "function and medium, exactly one scattering event on the first stretch of water (its point-light mode agrees "
             "with volpath `max_depth` 4), the scattered direction from a phase/uniform/panel-cone mixture, then out "
             f"through the walls with attenuation only; {st.n_seeds} seeds x {st.rig_spp} spp. Both take the backdrop's "
             "radiance from one table per dose (`validate.measure_backdrop`: an orthographic render of the backdrop under "
             "the rig's lights with water that only absorbs, so that light has not scattered), treated as unpolarized and "
             "direction-independent: that approximation is shared, so it is not tested here. Pixels with enough signal as "
             "in section 1.\n")
    L.append("| dose ml | sigma_t(550) 1/m | pixels | mean rel err | p95 rel err | noise alone | bias (sum) | DoP Eq.1 | DoP render "
             "| \\|dDoP\\| | panel share | backdrop share | Eq. 1 time |")
    L.append("|---" * 13 + "|")
    for r in rig:
        L.append(f"| {r.dose_ml:g} | {r.sigma_t_550_per_m:.3f} | {r.n_pixels} | {100 * r.mean_rel_err:.2f}% | "
                 f"{100 * r.p95_rel_err:.2f}% | {100 * r.noise_mean_rel_err:.2f}% | {100 * r.bias:+.2f}% | {r.dop_eq1:.4f} | "
                 f"{r.dop_render:.4f} | {r.dop_diff:.4f} | {100 * r.panel_share:.0f}% | {100 * r.backdrop_share:.0f}% | "
                 f"{r.eq1_s:.1f} s |")
    ok_err = all(r.mean_rel_err <= 0.03 for r in rig)
    ok_dop = all(r.dop_diff <= 0.02 for r in rig)
    L.append(f"\nTarget mean relative error <= 3% at every dose: **{'met' if ok_err else 'NOT met'}**; DoP within 0.02: "
             f"**{'met' if ok_dop else 'NOT met'}**. The per-pixel error includes the render's noise (*noise alone*) and "
             "Eq. 1's own quadrature noise (about 1% per pixel at 6 x 512 directions); *bias (sum)* is the frame-level "
             "model error. *Panel/backdrop share*: the part of Eq. 1's S0 lost when that light is left out. "
             "Numbers: [eq1_rig_lights.csv](eq1_rig_lights.csv).\n")
    return L


def _markdown(spec, light, st, results, bl, malus, timing, v, sk=(), rig=()) -> str:
    L = []
    L.append(f"# Physics validation: scene `{spec.name}`\n")
    L.append(f"Generated by `simscatter validate` ({v.variant}, Mitsuba {v.mitsuba_version}); regenerate with "
             "`make validate`. Seeds: " + ", ".join(str(s) for s in st.seeds) + ".\n")
    L.append("## 1. Eq. 1 (single scattering) vs renders, point light in the water\n")
    L.append(f"Object-free tank, environment and ceiling off, an isotropic point light of "
             f"{light.intensity_w_per_sr:g} W/sr at {tuple(round(x, 4) for x in light.position_m)} m (tank frame). "
             f"{st.width_px}x{st.height_px} px. Single-scatter render: volpath `max_depth` = {SINGLE_SCATTER_MAX_DEPTH} "
             f"(depth 3 is exactly 0: the two front-wall interfaces count), {st.n_seeds} seeds x {st.spp_single} spp; "
             f"full render: unlimited depth, {st.n_seeds} x {st.spp_full} spp. Eq. 1: {st.nodes} Gauss-Legendre nodes "
             f"along each refracted pixel ray, {st.supersample}x{st.supersample} rays per pixel (the render's box filter), "
             "Mie s11/s12 and the response weighting on a 1 nm grid, Fresnel transmission Mueller matrices of the "
             "front wall and the (n_air/n_water)^2 radiance factor.\n")
    L.append(f"**Pixels with enough signal**: Eq. 1's S0 above {SIGNAL_FRACTION:g} x the frame median and the "
             f"single-scatter render's relative Monte Carlo standard error (from the {st.n_seeds} seeds) below "
             f"{100 * MAX_REL_SE:g}%. The per-pixel error includes that noise: the column *noise alone* is the mean "
             "|error| the noise by itself would give (sqrt(2/pi) x rms relative SE); *noise ratio* = rms relative error / rms "
             "relative SE is about 1 when the two agree within the noise (a model error shows as > 1).\n")
    L.append("| dose ml | sigma_t(550) 1/m | pixels | mean rel err | p95 rel err | noise alone | bias (sum) | noise ratio "
             "| DoP Eq.1 | DoP single | \\|dDoP\\| | DoP full | MS excess full/single (5-95% px) |")
    L.append("|---" * 13 + "|")
    for r in results:
        L.append(f"| {r.dose_ml:g} | {r.sigma_t_550_per_m:.3f} | {r.n_pixels} ({100 * r.signal_fraction:.0f}%) | "
                 f"{100 * r.mean_rel_err:.2f}% | {100 * r.p95_rel_err:.2f}% | {100 * r.noise_mean_rel_err:.2f}% | "
                 f"{100 * r.bias:+.2f}% | {r.noise_ratio:.2f} | {r.dop_eq1:.4f} | {r.dop_single:.4f} | {r.dop_diff:.4f} | "
                 f"{r.dop_full:.4f} | {r.ms_excess:.3f} ({r.ms_excess_p05:.2f}-{r.ms_excess_p95:.2f}) |")
    ok_err = all(r.mean_rel_err <= 0.03 for r in results)
    ok_dop = all(r.dop_diff <= 0.02 for r in results)
    grows = all(b.ms_excess > a.ms_excess for a, b in zip(results, results[1:]))
    L.append("")
    L.append(f"- Target mean relative error <= 3% at every dose: **{'met' if ok_err else 'NOT met'}**; "
             f"backscatter DoP within 0.02: **{'met' if ok_dop else 'NOT met'}**.")
    if results:
        L.append(f"- The multiple-scattering excess grows with dose: **{'yes' if grows else 'no'}**, from "
                 f"{results[0].ms_excess:.2f}x at {results[0].dose_ml:g} ml to {results[-1].ms_excess:.2f}x at "
                 f"{results[-1].dose_ml:g} ml (full includes single scattering after reflections at the back wall, "
                 "which Eq. 1 leaves out, as it leaves out all multiple scattering). Multiple scattering changes the "
                 f"DoP from {results[-1].dop_eq1:.3f} (Eq. 1) to {results[-1].dop_full:.3f} at {results[-1].dose_ml:g} ml.")
    L.append("- Maps per dose: " + ", ".join(f"[{r.dose_ml:g} ml](dose_{r.dose_ml:g}ml.png)" for r in results)
             + "; summary plots: [summary.png](summary.png); numbers: [eq1_per_dose.csv](eq1_per_dose.csv).\n")
    if timing:
        L.append(f"Eq. 1 on a full {timing['width_px']}x{timing['height_px']} frame ({timing['nodes']} nodes, one ray per "
                 f"pixel): line-of-sight trace {timing['trace_s']:.2f} s, evaluation {timing['eval_s']:.2f} s; halving "
                 f"the nodes changes S0 by at most {100 * timing['max_rel_change_half_nodes']:.3g}% of the frame maximum.\n")
    L.append("## 2. Beer-Lambert through the tank\n")
    L.append(f"A flat panel (radiance {PANEL_RADIANCE:g}) just behind the back wall, water with albedo 0 (only unscattered "
             "light arrives), {0}x{1} px, {2} seeds x {3} spp. Rendered = sum render(tau) / sum render(clear water) "
             "over the panel's pixels (the walls' Fresnel factors cancel); expected = the same ratio of "
             "render(clear) x the response-weighted exp(-sigma_t(lambda) d) per pixel, d = that pixel's water path "
             "(0.300-0.309 m). tau = sigma_t(550 nm) x inner depth. *Flat*: a spectrally flat sigma_t = c. "
             "*Spectral*: the emulsion's sigma_t(lambda) at the highest dose, scaled.\n".format(
                 st.bl_width_px, st.bl_height_px, st.bl_seeds, st.bl_spp))
    L.append("| tau | sigma_t | rendered | expected | error | SE |")
    L.append("|---|---|---|---|---|---|")
    for b in bl:
        L.append(f"| {b.tau_550:g} | {'spectral' if b.spectral else 'flat'} | {b.rendered:.5f} | {b.expected:.5f} | "
                 f"{100 * b.rel_err:+.3f}% | {100 * b.rel_se:.3f}% |")
    ok_bl = all(abs(b.rel_err) <= 0.01 for b in bl if not b.spectral)
    L.append(f"\nTarget within 1% over tau 0.1-5 (flat): **{'met' if ok_bl else 'NOT met'}**. With a spectral sigma_t, "
             "Mitsuba's hero-wavelength distance sampling weights the other wavelengths by exp(-(sigma_t(l) - "
             "sigma_t(l0)) d), which is unbiased but heavy-tailed at large tau, hence the larger SE there.\n")
    L.append("## 3. Malus' law for the camera model\n")
    L.append("`camera.micropolarizer_images` against I_t = S0 [(k1 + k2)/2 + (k1 - k2)/2 p cos 2(t - psi)], k1 = 1, "
             "k2 = 1/ER, over 200 random partially polarized inputs at t = 0, 45, 90, 135 deg.\n")
    L.append("| extinction ratio | max abs error | max rel error |")
    L.append("|---|---|---|")
    for m in malus:
        L.append(f"| {m['extinction_ratio']:g} | {m['max_abs_err']:.2e} | {m['max_rel_err']:.2e} |")
    if sk:
        L.append("\n## 4. Schechner-Karpel quantities from a synthetic capture\n")
        L.append(f"A resin sphere in the rig with its own lights (ambient + ceiling panel), {st.sk_width_px}x"
                 f"{st.sk_height_px} px, {st.sk_spp} spp, sensor noise off. Estimated as "
                 "`descatter.methods.schechner_karpel` does (B_inf, p_scat and the AoP from object-free pixels away "
                 "from the object, then t = 1 - B / B_inf with B = polarization difference / p_scat); true values from "
                 "the oracle's renders (`simulate/truth.py`): t = direct transmission of each object pixel's water "
                 "path (t_object: with forward scattering), B = the veiling light in front of the object (object made "
                 "a perfect absorber), B_inf = object-free B / (1 - t_bg), t_bg = the direct transmission of the whole "
                 "tank depth there (SK assumes t_bg = 0). B in S0 units.\n")
        L.append("| dose ml | B_inf est | B_inf true | est/true | t_bg | p_scat est | p_scat true (B on object) "
                 "| t est | t true | t_object | mean \\|t err\\| | B est | B true | B mean rel err |")
        L.append("|---" * 14 + "|")
        for r in sk:
            L.append(f"| {r['dose_ml']:g} | {r['b_inf_est']:.4f} | {r['b_inf_true']:.4f} | {r['b_inf_ratio']:.3f} | "
                     f"{r['t_bg_mean']:.3f} | {r['p_scat_est']:.3f} | {r['p_scat_true']:.3f} | {r['t_est_mean']:.3f} | "
                     f"{r['t_true_mean']:.3f} | {r['t_object_mean']:.3f} | {r['t_mean_abs_err']:.3f} | "
                     f"{r['b_est_mean']:.4f} | {r['b_true_mean']:.4f} | {100 * r['b_mean_rel_err']:.1f}% |")
        L.append("\nNumbers: [schechner_karpel.csv](schechner_karpel.csv).\n")
    if rig:
        L += _rig_markdown(st, rig)
    return "\n".join(L) + "\n"
