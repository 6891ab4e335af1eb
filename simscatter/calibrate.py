"""``simscatter calibrate``: fit the twin's unpublished constants to captures in the MuS-Polar3D layout.

What is fitted, and to what
---------------------------
The data (``MuS-Polar3D_Mat/<Object>_<view>_<k>.mat``: ``images``, ``CleanWater``, ``mask``) is
reduced to linear statistics (``LINEAR``: means over a region of the Stokes vector S0 = I0 + I90,
S1 = I0 - I90, S2 = I45 - I135 of the four angle images) and what follows from them:

- per dose (k = 0 from ``CleanWater``, k >= 1 from ``images``), pooled over the object-views: the
  mean Stokes vector of the object-free pixels (off the mask dilated by ``BACKGROUND_MARGIN`` of the
  width) as its S0, DoP and AoP [deg], and the backdrop's vertical gradient, the mean S0 of the
  object-free pixels in the top band (``BAND`` of the height) over that in the bottom band;
- per object-view: the clean object's brightness (mean S0 over the object pixels of ``CleanWater``)
  and its top-to-bottom ratio (above / below the object's centroid row);
- per object-view and dose k >= 1: the turbid-to-clean ratio of the mean S0 over the object pixels.

The object pixels are the mask eroded by ``OBJECT_EROSION`` of the width: the edge pixels mix object
and backdrop in proportions that depend on the resolution, and a denoiser blurs them into the
backdrop. For a glazed figurine covering 8-9 % of the frame, converged renders at the surrogate's
64x54 and the data's 96x80 differ by 0.3-0.6 % in the clean mean S0 and by 0.8-0.9 % in the 60 ml
turbid-to-clean ratio over the full mask, by 0.1-0.4 % and 0.3-0.6 % over the eroded one; a
denoised 16 spp capture's full-mask clean S0 is 2.3 % below the converged one, its eroded one 0.3 %
above.

Why the gradients: both lights brighten the veil, and the object, with the dose; only the ceiling
panel polarizes the veil (its DoP) and lights the scene from above, so the backdrop's and the
object's top-to-bottom ratios tell the panel from the uniform environment where the brightness alone
lets one trade against the other.

The unknowns: ``medium.concentration_scale``, ``lighting.radiance``, ``lighting.ceiling_radiance``
and ``camera.exposure_gain``.

The surrogate
-------------
A rendered capture is linear in each light's radiance and in the exposure gain (before clipping and
noise), and the medium enters only through the stock's dilution q = concentration_scale x dose /
(dose + water) (``optics.emulsion``: every per-stock quantity is multiplied by it). So the twin is
rendered once per light (environment alone: radiance 1, no panel; panel alone: ceiling radiance 1, no
environment) at a few dilution nodes 0 .. q_max per object-view, at a small size, noise off; the
linear statistics are tabulated and interpolated over q with a cubic spline, and combined as

    statistic = exposure_gain x (radiance x T_env(q) + ceiling_radiance x T_panel(q)).

DoP, AoP and the ratios follow from the combined means. Each object is rendered with its own
material: ``--materials`` (:func:`read_materials`: every object of the data must be listed, an
unknown material or an unlisted object is bad input); without it every object is the scene's
``object.material``, which the report says per object and warns about (a glazed object rendered as
resin misses its highlights, and the fit moves the lights to make up for them).

The surrogate is rendered twice, with seeds ``seed`` and ``seed + 1``; the table is their mean and
half their difference its Monte Carlo error (the two independent halves of ``quality.py``'s
references), pooled over the doses of each statistic, which is added in quadrature to the
statistic's sigma (``SIGMA_*``). A small glossy object's highlights make its statistics noisy at a
few samples per pixel (a clean top-to-bottom ratio scatters by 8 % between seeds at 64x54 and
16 spp): the error lets the fit weigh them for what they are. Two seeds estimate that error
roughly, and a heavy-tailed render can be off by more than their difference says, so the surrogate
renders at :data:`SURROGATE_SPP`.

``scipy.optimize.least_squares`` fits the identifiable parameters (log-parametrised), twice (the
surrogate's error read at the start, then at the first solution), with a robust loss on the
residuals in units of their sigma (:data:`LOSS`, :data:`LOSS_SCALE`): quadratic below the scale,
linear beyond, so that a statistic the surrogate cannot match (a denoised capture's darkened
highlights on a small glazed object, an object of the wrong material) pulls on the fit with its size,
not with its square, while the others agree. The uncertainties are the inverse of the loss's
Gauss-Newton Hessian, J_r^T J_r (scipy's Jacobian reweighted by the loss: a statistic treated as an
outlier informs it less), scaled by the reduced chi^2 of the plain residuals where that exceeds 1
(never shrunk below the sigmas). Identifiability is read off the singular values of the Jacobian in
all four parameters: the gain multiplies both radiances, so exposure_gain x radiance and
exposure_gain x ceiling_radiance are all the data fixes (a null direction of the Jacobian); the gain
is held at the scene's value and the radiances are reported for it.

Not fitted (held at the scene's values, named in the output): the tank, the backdrop, the ceiling's
height and size, the objects' materials (given or the scene's). Each object is rendered with the
data's own mesh ``MuS-Polar3D_3D/<Object>.obj`` where the folder has one (a twin-made set does),
else the built-in shape named like it (``Sphere`` -> ``sphere``); any other object is stood in for
by the scene's object, which the output warns about (its object statistics are then a proxy), as
it warns when the fit's residuals say the twin does not explain the data (:func:`fit_warnings`).
The data's own noise is not modelled: a capture's noise on a mean over hundreds of pixels is small
against the sigmas, but a twin-made capture at the ``dataset`` preset (16 spp, denoised) carries
Monte Carlo scatter and the denoiser's bias on glossy objects in turbid water: at 96x80 a small
glazed object's turbid-to-clean ratio is 3-4 % low at 20 ml and 7 % at 60 ml against a 256-spp
render. Least squares took that for less emulsion (up to 7.6 % on bench --calibration's sets); the
robust loss keeps every constant of its six sets within 4.9 % (BENCHMARKS.md "Calibration").
"""
from __future__ import annotations

import json
import math
import os
import re
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from . import camera, polar
from .config import SceneSpec, SpecError
from .writers.naming import DOSE_STEP_ML  # k x 10 ml: the real dataset's names (--doses real)

MAT_DIR = "MuS-Polar3D_Mat"
_NAME = re.compile(r"^(?P<object>[^_]+)_(?P<view>[^_]+)_(?P<k>\d+)$")
#: object-free pixels: off the mask dilated by this fraction of the image width
BACKGROUND_MARGIN = 0.05
#: object pixels: the mask eroded by this fraction of the image width (at least 1 px; the mask itself
#: where nothing would be left). The pixels the object's edge only partly covers mix it with the
#: backdrop in proportions that depend on the resolution (and a denoiser blurs them), so a small
#: object's mean S0 over the full mask differs between the data's size and the surrogate's
OBJECT_EROSION = 0.01
#: the backdrop's vertical gradient: the object-free pixels of the top and of the bottom band, each
#: this fraction of the image height
BAND = 1.0 / 3.0
#: the parameters, in the order of every vector below (dotted scene keys)
PARAMS = ("medium.concentration_scale", "lighting.radiance", "lighting.ceiling_radiance", "camera.exposure_gain")
#: residual scales: relative error of a brightness and of a top-to-bottom ratio, absolute error of a
#: DoP / a turbid-to-clean ratio, AoP [deg]
SIGMA_LOG_S0 = 0.02
SIGMA_LOG_GRADIENT = 0.02
SIGMA_DOP = 0.01
SIGMA_RATIO = 0.01
SIGMA_AOP_DEG = 2.0
#: the AoP enters only where the background's DoP is at least this (below, the angle is noise)
AOP_MIN_DOP = 0.03
#: the fit's loss (``scipy.optimize.least_squares``) on the residuals in units of their sigma, and
#: its scale: quadratic below LOSS_SCALE sigma, linear beyond. Least squares let one biased statistic
#: set the fit: on bench --calibration's sets A-C at the ``dataset`` preset (96x80) the worst constant
#: was 7.6 % off and 6 of 9 within their 1-sigma (4.9 %, 8 of 9 with this loss). The scale was chosen
#: on those sets from 0.3, 0.5, 0.7, 1 and 2 (soft_l1; cauchy and huber tried too) and checked on sets
#: D-F, made afterwards with other hidden constants and seeds (BENCHMARKS.md "Calibration")
LOSS = "soft_l1"
LOSS_SCALE = 0.5
#: a singular value below this fraction of the largest: a non-identifiable direction
NULL_RTOL = 1e-6
#: the surrogate's samples per pixel. On three twin-made sets rendered converged (256 spp, no
#: denoiser, as a real capture has no render error) 16 spp left the worst constant 8.0 % off and 6 of
#: 9 within their 1-sigma; 64 spp: 2.0 %, 8 of 9 (least squares; docs/experiments.md), for 3x the time
SURROGATE_SPP = 64
#: a fitted parameter whose relative 1-sigma exceeds this is reported as poorly constrained
WEAK_REL = 0.2
#: the linear statistics of one image, in the order of every such vector below: means over a region
#: of the Stokes vector of the four angle images, so each is linear in each light's radiance and in
#: the gain (the surrogate tabulates them per light). bg: the object-free pixels; bg_top, bg_bottom:
#: those in the top / bottom band (BAND); obj: the object pixels (OBJECT_EROSION); obj_top,
#: obj_bottom: those above / below the object's centroid row
LINEAR = ("bg_s0", "bg_s1", "bg_s2", "bg_top_s0", "bg_bottom_s0", "obj_s0", "obj_top_s0", "obj_bottom_s0")
_I = {name: i for i, name in enumerate(LINEAR)}


# --------------------------------------------------------------------------- the data's statistics


@dataclass
class ViewStats:
    """One object-view of the data: its images' linear statistics per dose index."""
    object: str
    view: str
    lin: dict = field(default_factory=dict)     # k -> (len(LINEAR),); k = 0: the clean capture
    n_bg_px: int = 0
    n_obj_px: int = 0

    @property
    def clean_object_s0(self) -> float:
        """Mean S0 over the object pixels, clean water."""
        return float(self.lin[0][_I["obj_s0"]])

    @property
    def clean_bg_stokes(self) -> np.ndarray:
        return self.lin[0][:3]

    @property
    def bg_stokes(self) -> dict:
        """k >= 1 -> (3,) mean Stokes off the object."""
        return {k: v[:3] for k, v in self.lin.items() if k >= 1}

    @property
    def ratio(self) -> dict:
        """k >= 1 -> turbid / clean mean S0 on the object."""
        c = self.clean_object_s0
        return {k: float(v[_I["obj_s0"]] / c) if c > 0 else 0.0 for k, v in self.lin.items() if k >= 1}


@dataclass
class DataStats:
    folder: str
    views: list                                 # ViewStats
    doses_ml: dict                              # k -> dose [ml]
    files: list                                 # names read
    saturated_fraction: float                   # of all pixel values read, at 1.0

    @property
    def ks(self) -> list:
        return sorted(self.doses_ml)

    @property
    def objects(self) -> list:
        return sorted({v.object for v in self.views})


def background_mask(mask: np.ndarray, margin: float = BACKGROUND_MARGIN) -> np.ndarray:
    """Pixels off the object: not within ``margin`` x width of the mask (a square dilation)."""
    from scipy import ndimage
    m = np.asarray(mask, bool)
    r = max(1, int(round(margin * m.shape[1])))
    grown = ndimage.binary_dilation(m, structure=np.ones((2 * r + 1, 2 * r + 1), bool)) if m.any() else m
    return ~grown


def object_region(mask: np.ndarray, erosion: float = OBJECT_EROSION) -> np.ndarray:
    """The object pixels the statistics use: ``mask`` eroded by ``erosion`` x width (at least 1 px),
    or the mask itself where the erosion would leave nothing."""
    from scipy import ndimage
    m = np.asarray(mask, bool)
    r = max(1, int(round(erosion * m.shape[1])))
    inner = ndimage.binary_erosion(m, structure=np.ones((2 * r + 1, 2 * r + 1), bool))
    return inner if inner.any() else m


def mean_stokes(images: np.ndarray, region: np.ndarray) -> np.ndarray:
    """(3,) mean S0, S1, S2 of four angle images (H, W, 4) over a boolean region (NaN if empty)."""
    if not np.any(region):
        return np.full(3, np.nan)
    return polar.stokes_from_images(np.asarray(images, np.float64)[region]).mean(axis=0)


def regions(mask: np.ndarray) -> dict:
    """The boolean regions of LINEAR's statistics for an object mask (H, W)."""
    m = np.asarray(mask, bool)
    h = m.shape[0]
    rows = np.arange(h)[:, None] + 0.5                       # pixel centres, from the top
    bg = background_mask(m)
    obj = object_region(m)
    centre = float(np.broadcast_to(rows, m.shape)[obj].mean())
    return {"bg": bg, "bg_top": bg & (rows < BAND * h), "bg_bottom": bg & (rows > (1.0 - BAND) * h),
            "obj": obj, "obj_top": obj & (rows < centre), "obj_bottom": obj & (rows >= centre)}


def linear_stats(images: np.ndarray, mask: np.ndarray, reg: dict | None = None) -> np.ndarray:
    """(len(LINEAR),) the linear statistics of four angle images (H, W, 4) for an object mask; NaN for
    a statistic whose region is empty (it is then left out of the fit)."""
    reg = regions(mask) if reg is None else reg
    s = polar.stokes_from_images(np.asarray(images, np.float64))[..., :3]

    def mean(r, c=0):
        return float(s[..., c][r].mean()) if r.any() else float("nan")
    return np.array([mean(reg["bg"], 0), mean(reg["bg"], 1), mean(reg["bg"], 2), mean(reg["bg_top"]),
                     mean(reg["bg_bottom"]), mean(reg["obj"]), mean(reg["obj_top"]), mean(reg["obj_bottom"])])


def dop_aop_deg(s: np.ndarray) -> tuple[float, float]:
    """DoP and AoP [deg, 0-180, counter-clockwise from image right] of a mean Stokes vector."""
    s = np.asarray(s, float)
    return float(np.hypot(s[1], s[2]) / s[0]) if s[0] > 0 else 0.0, float(np.degrees(np.mod(0.5 * np.arctan2(s[2], s[1]), np.pi)))


def _read_mat(path: Path) -> dict:
    import scipy.io
    try:
        mat = scipy.io.loadmat(path)
    except Exception as exc:  # noqa: BLE001 - any failure to parse is bad input
        raise SpecError(f"{path}: not a readable .mat file ({type(exc).__name__}: {exc})") from None
    for key in ("images", "CleanWater", "mask"):
        if key not in mat:
            raise SpecError(f"{path}: missing key '{key}' (a MuS-Polar3D capture has images, CleanWater, mask)")
    images = np.asarray(mat["images"], np.float64)
    clean = np.asarray(mat["CleanWater"], np.float64)
    mask = np.asarray(mat["mask"]).astype(bool)
    if images.ndim != 3 or images.shape[2] != 4 or clean.shape != images.shape or mask.shape != images.shape[:2]:
        raise SpecError(f"{path}: images {images.shape}, CleanWater {clean.shape} and mask {mask.shape} must be "
                        "(H, W, 4), (H, W, 4) and (H, W)")
    for key, arr in (("images", images), ("CleanWater", clean)):
        if not np.isfinite(arr).all():
            raise SpecError(f"{path}: non-finite values (NaN/Inf) in '{key}'")
    if not mask.any():
        raise SpecError(f"{path}: the mask is empty (no object pixel)")
    if not background_mask(mask).any():
        raise SpecError(f"{path}: no object-free pixel off the mask")
    return {"images": images, "clean": clean, "mask": mask}


def parse_doses(text: str | None) -> dict | str | None:
    """``--doses``: ``real`` (k x 10 ml, the real dataset's names), ``K=ML`` pairs (``1=10,2=25``) or a
    CSV file with columns ``k,dose_ml``; None when not given."""
    import csv
    if text is None:
        return None
    if text.strip() == "real":
        return "real"
    pairs = {}
    p = Path(text)
    if p.suffix.lower() == ".csv" or p.is_file():
        try:
            with open(p, newline="", encoding="utf-8") as fh:
                rows = [(r.get("k"), r.get("dose_ml")) for r in csv.DictReader(fh)]
        except OSError as exc:
            raise SpecError(f"--doses {text}: {exc.strerror or exc}") from None
    else:
        rows = [item.partition("=")[::2] for item in text.split(",") if item.strip()]
    for k, ml in rows:
        try:
            kk, d = int(str(k).strip()), float(str(ml).strip())
        except ValueError:
            raise SpecError(f"--doses {text!r}: give K=ML pairs (1=10,2=20), a CSV file with columns k,dose_ml, "
                            "or 'real' (k x 10 ml)") from None
        if kk < 0 or not math.isfinite(d) or d < 0 or (kk == 0) != (d == 0):
            raise SpecError(f"--doses {text!r}: k = {kk}, {d:g} ml: k >= 0 and a dose >= 0 ml, 0 ml only for k = 0")
        pairs[kk] = d
    if not pairs:
        raise SpecError(f"--doses {text!r}: no doses")
    return pairs


MATERIALS_COLUMNS = "object,material (or a sweep's objects.csv: file,material[,name][,split])"


def read_materials(path: str | Path, objects) -> dict:
    """``--materials``: {object: material} for every object in ``objects`` (the data's names), from a
    CSV with columns ``object,material``, or the ``objects.csv`` a sweep's ``--objects`` folder holds
    (``file,material[,name][,split]``: the object is ``name``, else the file's stem, as the sweep names
    it). A material is a preset name or a material TOML (relative paths: from the CSV's folder).
    Raises SpecError for an unreadable or malformed file, an unknown material, and an object of the
    data the file does not list (each object must be rendered as what it is, so none is guessed);
    rows for objects the data does not hold are ignored."""
    import csv

    from .capture import object_name
    from .materials import load_material
    p = Path(path)
    try:
        with open(p, newline="", encoding="utf-8") as fh:
            rows = list(csv.DictReader(fh))
    except (OSError, UnicodeDecodeError, csv.Error) as exc:
        raise SpecError(f"--materials {path}: {getattr(exc, 'strerror', None) or exc}") from None
    if any(None in r or None in r.values() for r in rows):
        raise SpecError(f"--materials {path}: a row has more or fewer fields than the header ({MATERIALS_COLUMNS})")
    rows = [{k.strip(): v for k, v in r.items()} for r in rows]
    cols = set(rows[0]) if rows else set()
    if cols == {"object", "material"}:
        named = [((r.get("object") or "").strip(), r) for r in rows]
    elif {"file", "material"} <= cols <= {"file", "material", "name", "split"}:
        named = [((r.get("name") or "").strip() or Path((r.get("file") or "").strip()).stem, r) for r in rows]
    else:
        raise SpecError(f"--materials {path}: columns must be {MATERIALS_COLUMNS}; got "
                        f"{','.join(sorted(cols)) or 'none'}")
    out, where = {}, {}
    for line, (label, row) in enumerate(named, start=2):
        at = f"--materials {path} line {line}"
        if not label:
            raise SpecError(f"{at}: no object name")
        name = object_name(label)
        value = (row.get("material") or "").strip()
        if not value:
            raise SpecError(f"{at}: no material for {name}")
        if value.endswith(".toml") and not Path(value).is_absolute():
            value = str((p.parent / value).resolve())
        if name in out and out[name] != value:
            raise SpecError(f"{at}: {name} is given two materials ({out[name]} on line {where[name]}, {value})")
        try:
            load_material(value)
        except SpecError as exc:
            raise SpecError(f"{at}: {exc}") from None
        out[name], where[name] = value, line
    missing = sorted(set(objects) - set(out))
    if missing:
        raise SpecError(f"--materials {path}: no material for {', '.join(missing)} (the data's objects: "
                        f"{', '.join(sorted(set(objects)))}); list every object")
    return {o: out[o] for o in sorted(set(objects))}


def _dose_ml(path: Path, k: int, given=None) -> float:
    """The sample's dose: its sidecar's (a simscatter dataset), else the user's (``--doses``: 'real'
    or {k: ml}); k = 0 is clean water. Raises SpecError where neither says (names alone are not read
    by a rule: a twin's names need not follow the real dataset's k x 10 ml)."""
    side = path.with_suffix(".json")
    d = None
    if side.is_file():
        try:
            d = json.loads(side.read_text()).get("dose_ml")
        except (ValueError, OSError, AttributeError):
            d = None
        if not (isinstance(d, (int, float)) and not isinstance(d, bool) and math.isfinite(d) and d >= 0):
            raise SpecError(f"{side}: not a sample sidecar (a JSON object with a numeric 'dose_ml' >= 0)")
    user = None if given is None else k * DOSE_STEP_ML if given == "real" else given.get(k)
    if d is not None:
        if user is not None and abs(user - d) > 1e-9:
            raise SpecError(f"{path.stem}: --doses says {user:g} ml, its sidecar {d:g} ml")
        return float(d)
    if k == 0:
        return 0.0
    if user is None:
        raise SpecError(f"{path.stem}.mat has no sidecar saying its dose"
                        + (f" and --doses gives none for k = {k}" if given is not None else "")
                        + "; pass --doses real (k x 10 ml, as the real dataset), K=ML pairs or a CSV file k,dose_ml")
    return float(user)


def read_data(folder: str | Path, doses_given=None) -> DataStats:
    """The statistics of every capture in ``folder``/MuS-Polar3D_Mat (raises SpecError on bad input)."""
    root = Path(folder)
    if not root.is_dir():
        raise SpecError(f"--real {folder}: no such folder")
    d = root / MAT_DIR
    if not d.is_dir():
        raise SpecError(f"--real {folder}: no {MAT_DIR}/ folder (expected the MuS-Polar3D layout)")
    paths = [p for p in sorted(d.glob("*.mat")) if _NAME.match(p.stem)]
    if not paths:
        raise SpecError(f"--real {folder}: no captures <Object>_<view>_<k>.mat in {MAT_DIR}/")
    views: dict = {}
    doses: dict = {}
    n_sat = n_val = 0
    for p in paths:
        m = _NAME.match(p.stem)
        k = int(m["k"])
        a = _read_mat(p)
        key = (m["object"], m["view"])
        reg = regions(a["mask"])
        dose = _dose_ml(p, k, doses_given)
        if k in doses and abs(doses[k] - dose) > 1e-9:
            raise SpecError(f"{p}: dose index {k} is {dose:g} ml here but {doses[k]:g} ml in another capture")
        doses[k] = dose
        if key not in views:
            views[key] = ViewStats(object=m["object"], view=m["view"], lin={0: linear_stats(a["clean"], a["mask"], reg)},
                                   n_bg_px=int(reg["bg"].sum()), n_obj_px=int(reg["obj"].sum()))
            doses.setdefault(0, 0.0)
        v = views[key]
        if k >= 1:
            v.lin[k] = linear_stats(a["images"], a["mask"], reg)
        n_sat += int((a["images"] >= 1.0).sum())
        n_val += a["images"].size
    for v in views.values():
        if not v.clean_object_s0 > 0:
            raise SpecError(f"--real {folder}: the clean object {v.object}_{v.view} is black (mean S0 = 0)")
    return DataStats(folder=str(root), views=[views[k] for k in sorted(views)], doses_ml=doses,
                     files=[p.stem for p in paths], saturated_fraction=n_sat / max(n_val, 1))


def pooled_linear(lin: dict, ks) -> dict:
    """k -> (len(LINEAR),) the mean over the object-views holding dose k of their linear statistics
    (``lin``: (object, view) -> {k: vector})."""
    out = {}
    for k in ks:
        vs = [d[k] for d in lin.values() if k in d]
        if vs:
            out[k] = np.mean(vs, axis=0)
    return out


def pooled(stats: DataStats) -> dict:
    """k -> (3,) background mean Stokes pooled over the object-views holding that dose."""
    return {k: v[:3] for k, v in pooled_linear({(v.object, v.view): v.lin for v in stats.views}, stats.ks).items()}


# --------------------------------------------------------------------------- the surrogate


@dataclass
class Table:
    """Per object-view and light: the linear statistics (LINEAR) at the dilution nodes (noise off, gain 1)."""
    q_nodes: np.ndarray                         # (n,) stock dilution [-]
    lin: dict                                   # (object, view) -> {light: (n, len(LINEAR))}
    shapes: dict                                # (object, view) -> the shape rendered
    width_px: int
    height_px: int
    spp: int
    seed: int
    halves: tuple = ()                               # the two independent renders lin is the mean of
    materials: dict = field(default_factory=dict)    # (object, view) -> the material rendered (name or TOML)
    materials_given: bool = False                    # from --materials (else: the scene's, for every object)
    seconds: float = 0.0
    splines: dict = field(default_factory=dict)
    substituted: list = field(default_factory=list)  # objects without a mesh: the scene's stood in

    def at(self, key, light: str, q: float, half: int | None = None) -> np.ndarray:
        """(len(LINEAR),) the statistics of one object-view under one light at dilution ``q``: of the
        mean of the two renders, or of one of them (``half`` 0 or 1)."""
        from scipy.interpolate import CubicSpline
        sk = (key, light, half)
        if sk not in self.splines:
            y = self.lin[key][light] if half is None else self.halves[half][key][light]
            self.splines[sk] = CubicSpline(self.q_nodes, y, axis=0)
        return np.asarray(self.splines[sk](q), float)


LIGHTS = ("env", "panel")


def _light_overrides(light: str) -> dict:
    return {"lighting.radiance": 1.0 if light == "env" else 0.0,
            "lighting.ceiling_radiance": 1.0 if light == "panel" else 0.0}


MESH_DIR = "MuS-Polar3D_3D"


def shape_for(spec: SceneSpec, object_name: str, folder: str | Path | None = None) -> tuple[str, bool]:
    """(shape to render, whether it stands in for the object): the data's own mesh
    ``<folder>/MuS-Polar3D_3D/<Object>.obj`` where there is one (a twin-made set has it), else the
    built-in shape named like the object (``Sphere`` -> ``sphere``), else the scene's (a stand-in)."""
    from .shapes import BUILTIN_SHAPES
    if folder is not None:
        mesh = Path(folder) / MESH_DIR / f"{object_name}.obj"
        if mesh.is_file():
            return str(mesh.resolve()), False
    low = object_name.lower()
    return (low, False) if low in BUILTIN_SHAPES else (spec.object.shape, True)


def material_label(material: str) -> str:
    """How the report names a material: a preset's name, a TOML file's name."""
    return Path(material).name if material.endswith(".toml") else material


def build_table(spec: SceneSpec, views: list, q_max: float, *, n_nodes: int = 9, width_px: int = 64,
                height_px: int = 54, spp: int = SURROGATE_SPP, seed: int = 0, folder=None, materials: dict | None = None,
                log=print) -> Table:
    """Render the surrogate: for each (object, view) and light, ``n_nodes`` dilutions 0 .. ``q_max``.
    ``materials``: object -> material (preset name or TOML path; :func:`read_materials`); None: every
    object as the scene's ``object.material``. Everything is rendered twice, with ``seed`` and
    ``seed + 1``: the table is the mean of the two, and half their difference is its Monte Carlo
    error (the two independent halves of a reference, as in ``quality.py``), which the fit adds to
    each statistic's sigma. Within one seed every dilution uses the same paths (correlated sampling:
    the tabulated curves are smooth in q)."""
    import time

    from .capture import capture
    from .materials import load_material

    if n_nodes < 4:
        raise SpecError(f"--nodes = {n_nodes} must be >= 4 (cubic interpolation over the dilution)")
    t0 = time.perf_counter()
    water = spec.water_volume_ml
    d_ref = 60.0  # the dose every node is rendered at; its concentration scale sets q
    q_nodes = np.linspace(0.0, q_max, n_nodes)
    base = spec.with_overrides({"render.width_px": width_px, "render.height_px": height_px, "render.spp": spp,
                                "camera.noise": "off", "camera.exposure": "fixed", "camera.exposure_gain": 1.0,
                                "camera.mosaic": "off", "medium.turbidity_curve": "model"})
    halves, shapes, mats = ({}, {}), {}, {}
    substituted = set()
    eff_spp = spp
    for (o, v) in views:
        shape, stand_in = shape_for(spec, o, folder)
        shapes[(o, v)] = shape
        if stand_in:
            substituted.add(o)
        material = materials[o] if materials is not None else base.object.material
        mats[(o, v)] = material
        mat = load_material(material)
        for h, sd in enumerate((seed, seed + 1)):
            halves[h][(o, v)] = {}
            for light in LIGHTS:
                s_l = base.with_overrides({"object.shape": shape, **_light_overrides(light)})
                ref = None
                rows = []
                for q in q_nodes:
                    if q == 0.0:
                        cap, _ = capture(s_l, mat, v, 0.0, k=0, seed=sd, with_clean=False)
                        ref = cap
                    else:
                        s_q = s_l.with_overrides({"medium.concentration_scale": float(q * (d_ref + water) / d_ref)})
                        cap, _ = capture(s_q, mat, v, d_ref, k=1, seed=sd, clean=ref)
                    eff_spp = int(cap.metadata["spp"])  # the sampler's (stratified rounds to a square)
                    imgs = camera.micropolarizer_images(cap.stokes.astype(np.float64), spec.camera.extinction_ratio)
                    rows.append(linear_stats(imgs, cap.ground_truth.mask))
                halves[h][(o, v)][light] = np.array(rows)
        log(f"surrogate: {o}_{v} ({shape}, {material_label(material)}): 2 lights x {n_nodes} dilutions x seeds "
            f"{seed}, {seed + 1} rendered ({time.perf_counter() - t0:.0f} s so far)")
    lin = {key: {light: 0.5 * (halves[0][key][light] + halves[1][key][light]) for light in LIGHTS} for key in halves[0]}
    return Table(q_nodes=q_nodes, lin=lin, halves=halves, shapes=shapes, width_px=width_px, height_px=height_px, spp=eff_spp,
                 seed=seed, materials=mats, materials_given=materials is not None,
                 seconds=time.perf_counter() - t0, substituted=sorted(substituted))


# --------------------------------------------------------------------------- model and residuals


def dilution(scale: float, dose_ml: float, water_ml: float) -> float:
    """The stock's dilution q = scale x dose / (dose + water) (optics.emulsion)."""
    return scale * dose_ml / (dose_ml + water_ml)


def predict(table: Table, stats: DataStats, p: np.ndarray, water_ml: float, half: int | None = None) -> dict:
    """The data's linear statistics for parameters ``p`` (PARAMS order, linear values):
    (object, view) -> {k: (len(LINEAR),)}, for the doses each object-view of the data holds (from one
    of the surrogate's two renders with ``half``)."""
    scale, r_env, r_panel, gain = (float(x) for x in p)
    light_w = {"env": gain * r_env, "panel": gain * r_panel}
    out = {}
    for v in stats.views:
        key = (v.object, v.view)
        out[key] = {}
        for k in sorted(v.lin):
            q = dilution(scale, stats.doses_ml[k], water_ml)
            out[key][k] = sum(w * table.at(key, light, q, half) for light, w in light_w.items())
    return out


def _wrap_deg(a: float) -> float:
    return (a + 90.0) % 180.0 - 90.0


@dataclass
class Residual:
    what: str           # e.g. "background S0, 20 ml"
    observed: float
    predicted: float
    weighted: float     # (pred - obs) / sigma, in the fit's units
    sigma: float = 0.0  # in the statistic's units (relative for a brightness): the floor and the surrogate's error


def _log_ratio(a: float, b: float) -> float:
    return float(a / b) if a > 0 and b > 0 else float("nan")


def statistics(lin: dict, stats: DataStats) -> list:
    """(what, value, kind, sigma) of each statistic the fit compares, from linear statistics
    ``lin`` ((object, view) -> {k: vector}: the data's or a prediction's). kind: "log" (a brightness
    or a brightness ratio: compared as log(pred / obs)), "abs", or "deg" (an AoP, mod 180)."""
    out = []
    bg = pooled_linear(lin, stats.ks)
    for k in sorted(bg):
        d = stats.doses_ml[k]
        b = bg[k]
        dop, aop = dop_aop_deg(b[:3])
        out += [(f"background S0, {d:g} ml", float(b[0]), "log", SIGMA_LOG_S0),
                (f"background DoP, {d:g} ml", dop, "abs", SIGMA_DOP),
                (f"background AoP [deg, mod 180], {d:g} ml", aop, "deg", SIGMA_AOP_DEG),
                (f"background top/bottom S0, {d:g} ml", _log_ratio(b[_I["bg_top_s0"]], b[_I["bg_bottom_s0"]]),
                 "log", SIGMA_LOG_GRADIENT)]
    for v in stats.views:
        key = (v.object, v.view)
        c = lin[key][0]
        name = f"{v.object}_{v.view}"
        out += [(f"clean object S0, {name}", float(c[_I["obj_s0"]]), "log", SIGMA_LOG_S0),
                (f"clean object top/bottom S0, {name}", _log_ratio(c[_I["obj_top_s0"]], c[_I["obj_bottom_s0"]]),
                 "log", SIGMA_LOG_GRADIENT)]
        for k in sorted(x for x in v.lin if x >= 1):
            t = lin[key][k][_I["obj_s0"]]
            out.append((f"turbid/clean on the object, {name}, {stats.doses_ml[k]:g} ml",
                        float(t / c[_I["obj_s0"]]) if c[_I["obj_s0"]] > 0 else 0.0, "abs", SIGMA_RATIO))
    return out


def _observed(stats: DataStats) -> list:
    """The data's statistics that enter the fit: finite ones, an AoP only where the DoP is at least
    AOP_MIN_DOP (below it the angle is noise)."""
    obs = statistics({(v.object, v.view): v.lin for v in stats.views}, stats)
    keep = []
    for i, (what, val, kind, _) in enumerate(obs):
        if not math.isfinite(val):
            continue
        if kind == "deg" and not obs[i - 1][1] >= AOP_MIN_DOP:
            continue
        keep.append(i)
    return [obs[i] + (i,) for i in keep]


def _difference(kind: str, a: float, b: float) -> float:
    """a - b in a statistic's units: log(a / b) for a brightness, mod 180 for an angle."""
    if not (math.isfinite(a) and math.isfinite(b)):
        return 0.0
    if kind == "log":
        return math.log(max(a, 1e-12) / max(b, 1e-12))
    return _wrap_deg(a - b) if kind == "deg" else a - b


_DOSE_TAIL = re.compile(r", [0-9.eE+-]+ ml$")


def surrogate_sigma(table: Table, stats: DataStats, p: np.ndarray, water_ml: float, observed: list) -> np.ndarray:
    """Per observed statistic, the surrogate's Monte Carlo error at ``p``, in the statistic's units:
    half the difference of the statistic from the two renders (the error of their mean), as an rms
    over the doses of the same statistic (one difference is a one-sample estimate; the doses of an
    object-view share their paths, so their errors are of one size)."""
    if len(table.halves) != 2:
        return np.zeros(len(observed))
    a, b = (statistics(predict(table, stats, p, water_ml, h), stats) for h in (0, 1))
    half = [0.5 * _difference(kind, a[i][1], b[i][1]) for _, _, kind, _, i in observed]
    groups: dict = {}
    for (what, *_), d in zip(observed, half):
        groups.setdefault(_DOSE_TAIL.sub("", what), []).append(d)
    rms = {g: math.sqrt(sum(d * d for d in ds) / len(ds)) for g, ds in groups.items()}
    return np.array([rms[_DOSE_TAIL.sub("", what)] for what, *_ in observed])


def residuals(pred: dict, stats: DataStats, observed: list | None = None, extra_sigma=None) -> list:
    """Residual per statistic of the data (:func:`_observed`) against the prediction ``pred``; each
    statistic's sigma is its floor and ``extra_sigma`` (the surrogate's error) in quadrature."""
    observed = _observed(stats) if observed is None else observed
    extra = np.zeros(len(observed)) if extra_sigma is None else extra_sigma
    ps = statistics(pred, stats)
    out = []
    for (what, o, kind, sigma, i), e in zip(observed, extra):
        pv = ps[i][1]
        sg = math.hypot(sigma, e)
        out.append(Residual(what, o, pv, _difference(kind, pv, o) / sg, sg))
    return out


# --------------------------------------------------------------------------- the fit


@dataclass
class Fit:
    values: dict                    # PARAMS -> fitted (or held) value
    start: dict                     # PARAMS -> the scene's value
    sigma_rel: dict                 # PARAMS -> 1-sigma relative uncertainty (None: held)
    fitted: tuple                   # the parameters the optimizer moved
    held: dict                      # parameter -> why it was held
    null_directions: list           # (singular value / largest, {param: component}) of the 4-parameter Jacobian
    singular_values: list
    residuals: list                 # Residual at the solution
    chi2_reduced: float
    rms_weighted: float
    table: Table
    stats: DataStats
    optimizer: str
    scale_bounds: tuple
    water_ml: float


def _start(spec: SceneSpec) -> np.ndarray:
    return np.array([spec.medium.concentration_scale, spec.lighting.radiance, spec.lighting.ceiling_radiance,
                     spec.camera.exposure_gain], float)


def _vector(table, stats, observed, p, water, extra=None):
    return np.array([r.weighted for r in residuals(predict(table, stats, p, water), stats, observed, extra)])


def _jacobian_log(table, stats, observed, p, water, extra=None, h=1e-4) -> np.ndarray:
    """d residual / d log p_i for all four parameters (central differences)."""
    cols = []
    for i in range(len(p)):
        up, dn = p.copy(), p.copy()
        up[i] *= math.exp(h)
        dn[i] *= math.exp(-h)
        cols.append((_vector(table, stats, observed, up, water, extra)
                     - _vector(table, stats, observed, dn, water, extra)) / (2 * h))
    return np.stack(cols, axis=1)


def fit(spec: SceneSpec, stats: DataStats, table: Table, scale_bounds: tuple, loss: str = LOSS) -> Fit:
    """A robust fit (``loss`` with scale LOSS_SCALE; "linear": least squares) over log(concentration_scale),
    log(radiance), log(ceiling_radiance); the exposure gain held (degenerate with the radiances), the
    Jacobian's null directions reported."""
    from scipy.optimize import least_squares

    water = spec.water_volume_ml
    observed = _observed(stats)
    p0 = _start(spec)
    held = {"camera.exposure_gain": "degenerate with the radiances: the images depend only on exposure_gain x "
                                    "radiance and exposure_gain x ceiling_radiance"}
    free = [0, 1, 2]
    has_turbid = any(v.ratio for v in stats.views)
    if not has_turbid:
        held["medium.concentration_scale"] = "no capture with k >= 1 in the data: the emulsion is not seen"
        free = [1, 2]
    if p0[2] <= 0:
        held["lighting.ceiling_radiance"] = "the scene has no ceiling panel (ceiling_radiance = 0)"
        free = [i for i in free if i != 2]
    if p0[1] <= 0:
        held["lighting.radiance"] = "the scene has no environment light (radiance = 0)"
        free = [i for i in free if i != 1]
    lo = np.full(len(free), math.log(1e-6))
    hi = np.full(len(free), math.log(1e6))
    if 0 in free:
        lo[0], hi[0] = math.log(scale_bounds[0]), math.log(scale_bounds[1])

    def full(x):
        p = p0.copy()
        p[free] = np.exp(x)
        return p

    # the surrogate's error depends (weakly) on where it is read: taken at the start, then again at
    # the first solution, from which the fit is repeated
    x = np.clip(np.log(p0[free]), lo + 1e-9, hi - 1e-9)
    nfev = 0
    for _ in range(2):
        extra = surrogate_sigma(table, stats, full(x), water, observed)
        res = least_squares(lambda x: _vector(table, stats, observed, full(x), water, extra), x, bounds=(lo, hi),
                            x_scale=1.0, diff_step=1e-4, method="trf", loss=loss, f_scale=LOSS_SCALE)
        x, nfev = res.x, nfev + res.nfev
    p = full(res.x)
    r = res.fun
    dof = max(len(r) - len(free), 1)
    chi2 = float(r @ r / dof)
    J = res.jac   # reweighted by the loss (the robust cost's Gauss-Newton Hessian is J^T J)
    sig = {k: None for k in PARAMS}
    try:
        cov = np.linalg.inv(J.T @ J) * max(chi2, 1.0)  # inflated where the residuals exceed the sigmas, never shrunk
        for j, i in enumerate(free):
            sig[PARAMS[i]] = float(math.sqrt(max(cov[j, j], 0.0)))  # sigma of log p = relative sigma
    except np.linalg.LinAlgError:
        pass
    J4 = _jacobian_log(table, stats, observed, p, water, extra)
    _, sv, vt = np.linalg.svd(J4, full_matrices=False)
    nulls = []
    for s, vec in zip(sv, vt):
        if s <= NULL_RTOL * sv[0]:
            vec = vec / vec[np.argmax(np.abs(vec))]
            nulls.append((float(s / sv[0]), {PARAMS[i]: float(c) for i, c in enumerate(vec) if abs(c) > 1e-6}))
    resid = residuals(predict(table, stats, p, water), stats, observed, extra)
    return Fit(values=dict(zip(PARAMS, p.tolist())), start=dict(zip(PARAMS, p0.tolist())), sigma_rel=sig,
               fitted=tuple(PARAMS[i] for i in free), held=held, null_directions=nulls,
               singular_values=(sv / sv[0]).tolist(), residuals=resid, chi2_reduced=chi2,
               rms_weighted=float(np.sqrt(np.mean(r ** 2))), table=table, stats=stats,
               optimizer=f"scipy.optimize.least_squares (trf, loss {loss}, scale {LOSS_SCALE:g} sigma), twice, "
                         f"{nfev} evaluations, status {res.status}: {res.message}",
               scale_bounds=tuple(scale_bounds), water_ml=water)


def calibrate(spec: SceneSpec, folder, *, scale_range: float = 3.0, n_nodes: int = 9, width_px: int = 64,
              height_px: int = 54, spp: int = SURROGATE_SPP, seed: int = 0, doses=None, materials=None, table: Table | None = None,
              log=print) -> Fit:
    """Read the data, render the surrogate, fit. ``scale_range``: the concentration scale is searched
    in [scene / range, scene x range] (the surrogate's dilution nodes cover it). ``materials``: a CSV
    path (:func:`read_materials`) or None (every object as the scene's material, warned about).
    ``table``: a surrogate already rendered for the same object-views, materials and range (the
    rendering options are then not used)."""
    if not (math.isfinite(scale_range) and scale_range > 1.0):
        raise SpecError(f"--scale-range = {scale_range} must be a number > 1")
    stats = read_data(folder, doses)
    mats = None if materials is None else read_materials(materials, stats.objects)
    log(f"calibrate: {len(stats.files)} captures, {len(stats.views)} object-views, doses "
        f"{', '.join(f'{stats.doses_ml[k]:g}' for k in stats.ks)} ml")
    s0 = spec.medium.concentration_scale
    bounds = (s0 / scale_range, s0 * scale_range)
    water = spec.water_volume_ml
    q_max = dilution(bounds[1], max(stats.doses_ml.values()), water) if max(stats.doses_ml.values()) > 0 else 0.0
    if q_max <= 0:
        q_max = dilution(s0, 60.0, water)  # clean water only: one nominal range, never used by the data
    if table is None:
        table = build_table(spec, [(v.object, v.view) for v in stats.views], q_max, n_nodes=n_nodes,
                            width_px=width_px, height_px=height_px, spp=spp, seed=seed, folder=folder,
                            materials=mats, log=log)
    elif set(table.lin) != {(v.object, v.view) for v in stats.views} or not math.isclose(table.q_nodes[-1], q_max):
        raise ValueError("the surrogate given was rendered for other object-views or another dilution range")
    return fit(spec, stats, table, bounds)


# --------------------------------------------------------------------------- output

#: the fit does not explain the data: reduced chi^2 above this, or a statistic beyond RESID_WARN sigma
CHI2_WARN = 4.0
RESID_WARN = 3.0


def fit_warnings(f: Fit) -> list:
    """What the user must know before trusting the fit: materials not given, stand-in objects,
    residuals too large."""
    out = []
    if not f.table.materials_given and f.table.materials:
        used = sorted({material_label(m) for m in f.table.materials.values()})
        out.append(f"materials not given (--materials): every object rendered as {', '.join(used)} (the scene's "
                   "object.material); an object of another material biases its object statistics and, through "
                   "them, the fitted values")
    if f.table.substituted:
        out.append(f"no mesh for {', '.join(f.table.substituted)} (no {MESH_DIR}/<Object>.obj in the data, no "
                   f"built-in of that name): the scene's object stood in, so their object statistics are a proxy")
    bad = sorted((r for r in f.residuals if abs(r.weighted) > RESID_WARN), key=lambda r: -abs(r.weighted))
    if f.chi2_reduced > CHI2_WARN or bad:
        out.append(f"the twin does not explain the data: reduced chi^2 {f.chi2_reduced:.3g}"
                   + (f", {len(bad)} statistics beyond {RESID_WARN:g} sigma (worst: {bad[0].what}, "
                      f"{bad[0].weighted:+.1f} sigma)" if bad else "")
                   + "; the fitted values are not to be trusted as they stand")
    return out


def _fmt(x: float) -> str:
    return f"{x:.6g}"


def report_lines(f: Fit) -> list:
    s = f.stats
    t = f.table
    lines = [f"data: {s.folder}: {len(s.files)} captures, {len(s.views)} object-views, doses "
             f"{', '.join(f'{s.doses_ml[k]:g}' for k in s.ks)} ml; {s.saturated_fraction:.2%} of the values saturated",
             f"surrogate: {len(t.q_nodes)} dilution nodes 0..{t.q_nodes[-1]:.4g} x 2 lights per object-view, "
             f"{t.width_px}x{t.height_px} px, {t.spp} spp, seeds {t.seed} and {t.seed + 1}, noise off; "
             "rendered objects: " + ", ".join(f"{o}_{v} -> {Path(sh).name} as {material_label(t.materials.get((o, v), '?'))}"
                                              for (o, v), sh in sorted(t.shapes.items()))
             + (" (materials from --materials)" if t.materials_given else " (materials not given: the scene's)"),
             f"fit: {f.optimizer}; concentration_scale searched in [{f.scale_bounds[0]:.4g}, {f.scale_bounds[1]:.4g}]",
             f"reduced chi^2 {f.chi2_reduced:.3g}, rms weighted residual {f.rms_weighted:.3g} (sigmas: "
             f"{SIGMA_LOG_S0:g} relative on brightness, {SIGMA_LOG_GRADIENT:g} relative on a top/bottom ratio, "
             f"{SIGMA_DOP:g} on DoP, {SIGMA_RATIO:g} on the turbid/clean ratio, {SIGMA_AOP_DEG:g} deg on AoP)", "",
             f"{'parameter':28s} {'scene':>10s} {'fitted':>10s} {'1-sigma':>9s}  status"]
    for k in PARAMS:
        sg = f.sigma_rel[k]
        status = "fitted" if k in f.fitted else f"held: {f.held.get(k, '')}"
        if k in f.fitted and (sg is None or sg > WEAK_REL):
            status += f" (poorly constrained: 1-sigma above {100 * WEAK_REL:g}%)"
        lines.append(f"{k:28s} {_fmt(f.start[k]):>10s} {_fmt(f.values[k]):>10s} "
                     f"{(f'{100 * sg:.2f}%' if sg is not None else '-'):>9s}  {status}")
    g = f.values["camera.exposure_gain"]
    lines += ["", f"identified combinations: exposure_gain x radiance = {_fmt(g * f.values['lighting.radiance'])}, "
                  f"exposure_gain x ceiling_radiance = {_fmt(g * f.values['lighting.ceiling_radiance'])}",
              "Jacobian singular values (relative, 4 parameters in log): "
              + ", ".join(f"{x:.3g}" for x in f.singular_values)]
    for sv, vec in f.null_directions:
        lines.append(f"not identifiable (singular value {sv:.2g}): d log p along "
                     + " ".join(f"{c:+.3f} {k}" for k, c in vec.items()))
    lines += ["", f"{'statistic':58s} {'observed':>10s} {'twin':>10s} {'sigma':>8s} {'resid/sigma':>11s}"]
    for r in f.residuals:
        lines.append(f"{r.what:58s} {r.observed:>10.5g} {r.predicted:>10.5g} {r.sigma:>8.3g} {r.weighted:>11.3f}")
    return lines + [f"warning: {w}" for w in fit_warnings(f)]


def scene_text(f: Fit, scene_path: str | Path, out_path: str | Path, base_name: str) -> str:
    """The fitted scene: ``base`` = the input scene, then each unknown with where its value came from."""
    out_dir = Path(out_path).resolve().parent
    from .config import scene_file
    sp = scene_file(scene_path)
    try:
        base = os.path.relpath(sp, out_dir)
    except ValueError:
        base = str(sp)
    if base.startswith(".."):  # another tree: the absolute path reads better and survives a move of --out
        base = str(sp)
    v = f.values

    def why(key):
        if key in f.fitted:
            return (f"fitted by `simscatter calibrate` to {f.stats.folder} (1-sigma {100 * f.sigma_rel[key]:.2f}% "
                    f"from the Jacobian; the scene had {_fmt(f.start[key])})")
        return f"held at the scene's value: {f.held[key]}"
    lines = ["# Written by `simscatter calibrate`: the scene below (base) with its unknowns fitted to captures.",
             "# Keys not listed here are the base scene's, unchanged (tank, backdrop, ceiling geometry, object).",
             "# " + f"surrogate seeds {f.table.seed} and {f.table.seed + 1}; fit summary:"]
    lines += ["#   " + ln if ln else "#" for ln in report_lines(f)]
    lines += ["", f"base = {json.dumps(base)}", f"name = {json.dumps(base_name + '_fitted')}", "",
              "[medium]",
              f"concentration_scale = {_fmt(v['medium.concentration_scale'])}  # {why('medium.concentration_scale')}",
              'turbidity_curve = "model"  # the fit sets concentration_scale directly', "",
              "[lighting]",
              f"radiance = {_fmt(v['lighting.radiance'])}  # {why('lighting.radiance')}; only exposure_gain x "
              f"radiance = {_fmt(v['camera.exposure_gain'] * v['lighting.radiance'])} is fixed by the data",
              f"ceiling_radiance = {_fmt(v['lighting.ceiling_radiance'])}  # {why('lighting.ceiling_radiance')}; "
              f"only exposure_gain x ceiling_radiance = {_fmt(v['camera.exposure_gain'] * v['lighting.ceiling_radiance'])} "
              "is fixed by the data", "",
              "[camera]",
              f"exposure_gain = {_fmt(v['camera.exposure_gain'])}  # {why('camera.exposure_gain')}",
              'exposure = "fixed"  # the fit assumes one gain for every capture', ""]
    return "\n".join(lines)


def write_scene(f: Fit, scene_path, out_path, base_name: str) -> Path:
    """Write the fitted scene atomically and check it loads as a scene."""
    from ._atomic import atomic_path
    from .config import load_scene
    text = scene_text(f, scene_path, out_path, base_name)
    out = Path(out_path)
    with atomic_path(out) as tmp:
        Path(tmp).write_text(text)
        # the temporary sits beside the target: its base path resolves the same way
        check = load_scene(tmp)
        for key in ("medium.concentration_scale", "lighting.radiance", "lighting.ceiling_radiance",
                    "camera.exposure_gain"):
            sec, leaf = key.split(".")
            got = getattr(getattr(check, sec), leaf)
            if not math.isclose(got, float(_fmt(f.values[key])), rel_tol=1e-9):
                raise RuntimeError(f"the written scene reads {key} = {got}, not {f.values[key]}")
    return out
