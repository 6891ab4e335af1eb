"""Scene specs: plain data loaded from TOML, validated into frozen dataclasses.

Every quantity carries its unit in its name (``_m`` metres, ``_mm``, ``_um``, ``_px`` pixels,
``_ml`` millilitres, ``_per_m`` 1/m, ``_deg`` degrees). Unknown keys and out-of-range values are
refused with the dotted key, the value and the allowed range (:class:`SpecError`).
"""
from __future__ import annotations

import copy
import dataclasses
import math
import tomllib
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, get_type_hints


#: lighting.spectrum choices (simscatter/spectra.py; kept here so that config needs no colour-science)
#: cos(theta) nodes of the emulsion's Mie table (``medium.phase_mu_nodes``; :mod:`simscatter.optics.phase_table`)
DEFAULT_MU_NODES = 2049
ILLUMINANTS = ("flat", "A", "D50", "D65", "FL2", "FL3", "FL4", "FL11", "LED-B1", "LED-B2", "LED-B3", "LED-B4",
                "LED-B5", "LED-BH1", "LED-RGB1", "LED-V1", "LED-V2")


class SpecError(ValueError):
    """A scene or material file that cannot be used; the message names the key."""


def spec_field(lo=None, hi=None, default=dataclasses.MISSING, choices=None, length=None, inf_ok=False, doc=None):
    """Field with validation metadata: numeric range [lo, hi], allowed choices (strings and
    integers), list length, whether +inf is allowed, and ``doc``: the key's meaning, the last column
    of its row in docs/scene-file.md (Markdown; ``make docs`` generates the tables from these)."""
    meta = {"lo": lo, "hi": hi, "choices": choices, "length": length, "inf_ok": inf_ok, "doc": doc}
    if isinstance(default, list):
        return field(default_factory=lambda d=default: list(d), metadata=meta)
    return field(default=default, metadata=meta)


@dataclass(frozen=True)
class TankSpec:
    """Glass tank filled with water. The water fills the inner box (no free surface is modelled)."""
    inner_width_m: float = spec_field(0.05, 5.0, doc="inner width of the water box (x)")
    inner_height_m: float = spec_field(0.05, 5.0, doc="inner height (y)")
    inner_depth_m: float = spec_field(0.05, 5.0, doc="inner depth (z, along the view)")
    wall_thickness_m: float = spec_field(0.0005, 0.1, doc="glass wall thickness")
    glass_ior: float = spec_field(1.0, 2.5, doc="glass refractive index (550 nm)")
    water_ior: float = spec_field(
        1.0, 2.0,
        doc="water refractive index (550 nm); the relative index of the normal priors is material.ior / water_ior")


@dataclass(frozen=True)
class ObjectSpec:
    shape: str = spec_field(
        doc="built-in shape (`sphere`, `vase`, `torus`, `capsule`, `blob`) or a mesh file trimesh reads (relative: "
            "to the scene file)")
    material: str = spec_field(doc="preset in `materials/` or a material TOML file")
    size_m: float = spec_field(0.005, 2.0, doc="largest bounding-box extent after normalisation")
    offset_m: list = spec_field(
        -2.0, 2.0, default=[0.0, 0.0, 0.0], length=3,
        doc="offset from the tank centre (x, y, z)")
    # the object's pose on its stand before the view turns it: tilted about its x axis, then turned
    # about its vertical (y) axis (shapes.object_rotation)
    yaw_deg: float = spec_field(
        -360.0, 360.0, default=0.0,
        doc="pose on the stand before the view turns it: turn about the vertical (y) axis")
    tilt_deg: float = spec_field(
        -90.0, 90.0, default=0.0,
        doc="pose: tilt about the object's x axis (applied before the yaw)")
    albedo: str = spec_field(
        choices=("mesh", "material"), default="mesh",
        doc="`mesh`: the mesh's vertex colours or texture are the diffuse albedo (as luminance); `material`: the "
            "material's uniform albedo")
    # procedural solid albedo texture added to that albedo, at one of the paper's three texture
    # richness levels (mean LBP; simscatter/texture.py), and the seed of its pattern (an object's
    # property: keep it across the views and doses of one object)
    texture: str = spec_field(
        choices=("none", "dull", "balanced", "rich"), default="none",
        doc="procedural solid albedo texture at one of the paper's LBP levels (`simscatter/texture.py`)")
    texture_seed: int = spec_field(
        0, 2**31 - 1, default=0,
        doc="the texture pattern's seed (the object's: keep it across views)")


@dataclass(frozen=True)
class BackdropSpec:
    gap_m: float = spec_field(0.0, 5.0, doc="from the back wall's outer face to the backdrop sheet")
    reflectance: float = spec_field(0.0, 1.0, doc="diffuse reflectance of the sheet")
    roughness: float = spec_field(0.01, 1.0, doc="GGX alpha of its specular layer")


@dataclass(frozen=True)
class LightingSpec:
    """Constant indoor illumination (relative radiance units): a uniform environment of ``radiance``
    plus, when ``ceiling_radiance`` > 0, a square diffuse ceiling panel facing down, centred above the
    tank. Directional light from above is what polarizes the veiling light (Schechner & Karpel 2005):
    under uniform light the single-scattering polarization of all directions nearly cancels."""
    radiance: float = spec_field(0.0, 1e6, doc="uniform environment radiance (relative units, at 560 nm)")
    ceiling_radiance: float = spec_field(
        0.0, 1e6, default=0.0,
        doc="diffuse ceiling panel facing down above the tank; 0 = off")
    ceiling_height_m: float = spec_field(
        0.0, 50.0, default=0.6,
        doc="panel height above the tank centre (must be above the tank's top face)")
    ceiling_size_m: float = spec_field(0.01, 50.0, default=1.0, doc="side of the square panel")
    # spectral power of both sources: "flat", or a CIE illuminant (colour-science), scaled to 1 at
    # 560 nm so that the radiances above are those at 560 nm (simscatter/spectra.py)
    spectrum: str = spec_field(
        choices=ILLUMINANTS, default="flat",
        doc="spectral power of both sources: `flat` or a CIE illuminant from colour-science, scaled to 1 at 560 nm")


@dataclass(frozen=True)
class CameraSpec:
    sensor_width_px: int = spec_field(2, 20000, doc="sensor width (the four angle images are half of it)")
    sensor_height_px: int = spec_field(2, 20000, doc="sensor height")
    pixel_pitch_um: float = spec_field(0.5, 50.0, doc="sensor pixel pitch")
    focal_length_mm: float = spec_field(1.0, 1000.0, doc="lens focal length")
    standoff_m: float = spec_field(0.0, 20.0, doc="entrance pupil to the front wall's outer face")
    exposure_gain: float = spec_field(
        0.0, 1e6,
        doc='image value per unit Stokes S0 radiance (`exposure = "fixed"`)')
    exposure: str = spec_field(
        choices=("fixed", "auto"), default="fixed",
        doc="`fixed`, or `auto`: the gain that puts the clean capture's 99.5th percentile at 0.8, kept for the "
            "doses")
    extinction_ratio: list = spec_field(
        1.0, math.inf, default=[math.inf] * 4, length=4, inf_ok=True,
        doc="micro-polarizer extinction ratio at 0/45/90/135 deg; `inf` = ideal")
    mosaic: str = spec_field(
        choices=("off", "bmp8", "png12"), default="off",
        doc="`off`: render the four images directly; `bmp8`/`png12`: render at sensor size, sample each pixel "
            "through its polarizer, write the raw mosaic, split it")
    noise: str = spec_field(
        choices=("off", "sensor"), default="off",
        doc="`sensor`: shot, read and dark noise, full well, quantization (seeded from (seed, k))")
    full_well_e: float = spec_field(1.0, 1e7, default=10500.0, doc="full-well capacity [e-]")
    read_noise_e: float = spec_field(0.0, 1e4, default=3.0, doc="read noise [e-]")
    dark_current_e_per_s: float = spec_field(0.0, 1e6, default=2.0, doc="dark current [e-/s]")
    exposure_s: float = spec_field(1e-6, 1e3, default=0.02, doc="exposure time")
    bit_depth: int = spec_field(choices=(8, 10, 12, 16), default=12, doc="ADC bit depth")
    # the sensor's spectral response that weights the spectral Stokes render into grayscale: a
    # built-in name ("cie1931_y": CIE 1931 y-bar from colour-science; or simscatter/render/data/
    # response_<name>.csv) or a CSV file wavelength_nm,response
    spectral_response: str = spec_field(
        default="cie1931_y",
        doc="grayscale weighting: `cie1931_y` or a CSV `wavelength_nm,response` (relative: to the scene file)")

    @property
    def sensor_width_mm(self) -> float:
        return self.sensor_width_px * self.pixel_pitch_um * 1e-3

    @property
    def fov_x_deg(self) -> float:
        return math.degrees(2.0 * math.atan(0.5 * self.sensor_width_mm / self.focal_length_mm))


#: ``render.quality``: what each preset sets when the scene does not set the key itself
#: (docs/quality.md; chosen from ``python -m simscatter.bench --quality``, BENCHMARKS.md "Quality").
#: "reference": unbiased, never denoised (validate and calibrate use it); "dataset": the least time
#: that meets the dataset bar at every dose; "preview": a few seconds, at a quarter of the size.
#: "custom": the preset sets nothing (the scene gives ``render.spp``; no denoiser unless it asks)
QUALITY_PRESETS = {
    "preview": {"spp": 4, "denoise": "oidn", "denoise_images": "four", "denoise_quality": "high",
                "width_px": 306, "height_px": 256},
    "dataset": {"spp": 16, "denoise": "oidn", "denoise_images": "four", "denoise_quality": "fast",
                "width_px": 0, "height_px": 0},
    "reference": {"spp": 256, "denoise": "off", "width_px": 0, "height_px": 0},
    "custom": {},
}
DEFAULT_QUALITY = "dataset"


@dataclass(frozen=True)
class RenderSpec:
    seed: int = spec_field(0, 2**31 - 1, doc="render seed (`--seed`)")
    max_depth: int = spec_field(-1, 100000, doc="path depth cap; -1 = unlimited (Russian roulette ends paths)")
    sampler: str = spec_field(
        choices=("stratified", "independent", "ldsampler", "multijitter"),
        doc="Mitsuba sampler of the pixel, lens and wavelength dimensions")
    spp: int = spec_field(
        1, 1 << 20, default=64,
        doc='samples per pixel (64 only under `quality = "custom"`; a preset sets its own)')
    quality: str = spec_field(
        choices=tuple(QUALITY_PRESETS), default=DEFAULT_QUALITY,
        doc="the quality preset ([quality.md](quality.md)): it fills `spp`, `denoise` and its options (the "
            "preview: its size) where the scene leaves them out; keys the scene sets win")
    # "tank": simscatter_tank (render/tank.py: spectral MIS, next-event estimation through the
    # walls); "volpath": Mitsuba's volpath, the reference it is tested against
    integrator: str = spec_field(
        choices=("tank", "volpath"), default="tank",
        doc="`tank`: simscatter_tank; `volpath`: Mitsuba's volpath (the reference)")
    # "oidn": Intel Open Image Denoise before the sensor model (simscatter/denoise.py; biased: its
    # measured errors go into the sidecar); "off": the renders as they are
    denoise: str = spec_field(
        choices=("off", "oidn"), default="off",
        doc="`oidn`: Intel Open Image Denoise before the sensor model (biased; the measured errors in the sidecar)")
    denoise_images: str = spec_field(
        choices=("four", "three"), default="four",
        doc="the analyzer images denoised: 0/60/120 deg as one colour image, or the camera's four, one call each")
    denoise_quality: str = spec_field(
        choices=("high", "balanced", "fast"), default="high",
        doc="OIDN's quality mode")
    # 0: one micro-polarizer channel of the sensor, at every other pixel
    width_px: int = spec_field(0, 20000, default=0, doc="image width; 0 = sensor_width_px / 2")
    height_px: int = spec_field(0, 20000, default=0, doc="image height; 0 = sensor_height_px / 2")
    # a window of that frame, rendered alone at the frame's pixel pitch: [x, y, width, height] in frame
    # pixels (x right, y down from the top-left corner); [0, 0, 0, 0] = the whole frame
    crop_px: list = spec_field(
        0, 20000, default=[0, 0, 0, 0], length=4,
        doc="a window of that frame rendered alone at its pixel pitch: [x, y, width, height] in frame pixels from "
            "the top-left (whole numbers, inside the frame); [0, 0, 0, 0] = the whole frame. `--crop` places one "
            "around the object")


@dataclass(frozen=True)
class MediumSpec:
    """Water plus an emulsion stock (optics in :mod:`simscatter.optics`). ``turbidity_curve`` is
    "model" (use ``concentration_scale``) or a CSV of measured ``dose_ml,ntu`` pairs (relative to the
    scene file) from which the stock's concentration scale is fitted by least squares."""
    stock: str = spec_field(
        doc="built-in stock (`intralipid10/20/30`, `whole_milk`, `lowfat_milk`) or a stock TOML file (relative: to "
            "the scene file)")
    dose_levels_ml: list = spec_field(
        0.0, 1e5,
        doc="the doses of a series, starting at 0 and increasing; k = the index")
    concentration_scale: float = spec_field(1e-6, 1e3, doc="the stock's strength relative to its published fit")
    turbidity_curve: str = spec_field(
        default="model",
        doc="`model`, or a CSV of measured `dose_ml,ntu` to fit concentration_scale from (relative: to the scene "
            "file)")
    water_volume_ml: float = spec_field(
        0.0, 1e9, default=0.0,
        doc="water the doses dilute into; 0 = the tank's inner volume")
    wavelength_step_nm: float = spec_field(1.0, 50.0, default=10.0, doc="spectral grid of the medium, 360-830 nm")
    # "mie": the emulsion's full Mie scattering matrix (polarizes); "hg": Henyey-Greenstein with the
    # Mie g at 550 nm, Mitsuba's built-in, which never polarizes (an explicitly unpolarized control)
    phase: str = spec_field(
        choices=("mie", "hg"), default="mie",
        doc="`mie`: the emulsion's full Mie scattering matrix (polarizes); `hg`: Henyey-Greenstein, unpolarized "
            "control")
    phase_mu_nodes: int = spec_field(65, 65537, default=DEFAULT_MU_NODES, doc="cos(theta) nodes of the Mie table")


@dataclass(frozen=True)
class SceneSpec:
    name: str
    tank: TankSpec
    object: ObjectSpec
    backdrop: BackdropSpec
    lighting: LightingSpec
    camera: CameraSpec
    render: RenderSpec
    medium: MediumSpec
    source: str = ""  # path of the TOML file the spec came from (for relative mesh paths)
    # the render keys the scene left out (the quality preset or the defaults filled them in)
    preset_keys: tuple = ()

    @property
    def width_px(self) -> int:
        return self.render.width_px or self.camera.sensor_width_px // 2

    @property
    def height_px(self) -> int:
        return self.render.height_px or self.camera.sensor_height_px // 2

    @property
    def crop(self) -> tuple[int, int, int, int] | None:
        """The rendered window (x, y, width, height) [frame px], or None for the whole frame."""
        x, y, w, h = (int(v) for v in self.render.crop_px)
        return (x, y, w, h) if w else None

    @property
    def image_size_px(self) -> tuple[int, int]:
        """(width, height) [px] of the images a capture writes: the crop's, else the frame's."""
        c = self.crop
        return (c[2], c[3]) if c else (self.width_px, self.height_px)

    @property
    def water_volume_ml(self) -> float:
        t = self.tank
        return self.medium.water_volume_ml or t.inner_width_m * t.inner_height_m * t.inner_depth_m * 1e6

    def to_dict(self) -> dict:
        d = dataclasses.asdict(self)
        d.pop("source")
        d.pop("preset_keys")
        return d

    def preset_overrides(self) -> dict:
        """The keys the scene set itself that differ from its quality preset's ({key: value})."""
        preset = QUALITY_PRESETS[self.render.quality]
        return {f"render.{k}": getattr(self.render, k) for k, v in preset.items()
                if k not in self.preset_keys and getattr(self.render, k) != v}

    def with_overrides(self, overrides: dict[str, Any]) -> "SceneSpec":
        """A new validated spec with dotted keys replaced, e.g. ``{"render.spp": 16}``. Keys the
        quality preset filled are filled again from the (possibly new) preset."""
        d = self.to_dict()
        for k in self.preset_keys:
            if f"render.{k}" not in overrides:
                d["render"].pop(k, None)
        for key, value in overrides.items():
            node = d
            *parents, leaf = key.split(".")
            for p in parents:
                node = node[p]
            if leaf not in node:
                raise SpecError(f"unknown key '{key}'")
            node[leaf] = value
        return spec_from_dict(d, source=self.source)


_SECTIONS = {"tank": TankSpec, "object": ObjectSpec, "backdrop": BackdropSpec, "lighting": LightingSpec,
             "camera": CameraSpec, "render": RenderSpec, "medium": MediumSpec}


def _check_number(key: str, value: Any, typ: type, meta: dict) -> Any:
    if isinstance(value, bool) or not isinstance(value, (int, float)):
        raise SpecError(f"{key} = {value!r} must be a number")
    if typ is int:
        if isinstance(value, float) and not value.is_integer():
            raise SpecError(f"{key} = {value!r} must be an integer")
        value = int(value)
    else:
        value = float(value)
    if not math.isfinite(value) and not (meta.get("inf_ok") and value == math.inf):
        raise SpecError(f"{key} = {value!r} must be finite")
    lo, hi = meta["lo"], meta["hi"]
    if (lo is not None and value < lo) or (hi is not None and value > hi):
        raise SpecError(f"{key} = {value!r} is out of range; allowed [{lo}, {hi}]")
    return value


def build_dataclass(cls, table: Any, prefix: str):
    """Validate a TOML table into ``cls``; errors name ``prefix.key``."""
    if not isinstance(table, dict):
        raise SpecError(f"{prefix} must be a table")
    hints = get_type_hints(cls)
    fields = {f.name: f for f in dataclasses.fields(cls)}
    unknown = sorted(set(table) - set(fields))
    if unknown:
        raise SpecError(f"{prefix}: unknown key '{unknown[0]}' (allowed: {', '.join(fields)})")
    out = {}
    for name, f in fields.items():
        key = f"{prefix}.{name}"
        if name not in table:
            if f.default is dataclasses.MISSING and f.default_factory is dataclasses.MISSING:
                raise SpecError(f"{key} is missing")
            continue
        value, typ, meta = table[name], hints[name], f.metadata
        if typ is str:
            if not isinstance(value, str) or not value:
                raise SpecError(f"{key} = {value!r} must be a non-empty string")
            if meta.get("choices") and value not in meta["choices"]:
                raise SpecError(f"{key} = {value!r} is not allowed; choose one of {', '.join(meta['choices'])}")
        elif typ is list:
            if not isinstance(value, list) or not value:
                raise SpecError(f"{key} must be a non-empty list of numbers")
            if meta.get("length") and len(value) != meta["length"]:
                raise SpecError(f"{key} must have {meta['length']} entries, got {len(value)}")
            value = [_check_number(f"{key}[{i}]", v, float, meta) for i, v in enumerate(value)]
        else:
            value = _check_number(key, value, typ, meta)
            if meta.get("choices") and value not in meta["choices"]:
                raise SpecError(f"{key} = {value!r} is not allowed; choose one of "
                                f"{', '.join(str(c) for c in meta['choices'])}")
        out[name] = value
    return cls(**out)


def spec_from_dict(d: dict, source: str = "") -> SceneSpec:
    d = copy.deepcopy(d)
    allowed = {"name", *_SECTIONS}
    unknown = sorted(set(d) - allowed)
    if unknown:
        raise SpecError(f"scene: unknown key '{unknown[0]}' (allowed: {', '.join(sorted(allowed))})")
    name = d.get("name")
    if not isinstance(name, str) or not name:
        raise SpecError("scene.name must be a non-empty string")
    filled = _fill_preset(d.get("render"))
    parts = {}
    for sec, cls in _SECTIONS.items():
        if sec not in d:
            raise SpecError(f"scene.{sec} is missing")
        parts[sec] = build_dataclass(cls, d[sec], f"scene.{sec}")
    levels = parts["medium"].dose_levels_ml
    if levels != sorted(set(levels)) or levels[0] != 0.0:
        raise SpecError("scene.medium.dose_levels_ml must start at 0 and increase strictly")
    t = parts["tank"]
    inner_ml = t.inner_width_m * t.inner_height_m * t.inner_depth_m * 1e6
    if parts["medium"].water_volume_ml > inner_ml * (1 + 1e-9):
        raise SpecError(f"scene.medium.water_volume_ml = {parts['medium'].water_volume_ml} exceeds the "
                        f"tank's inner volume {inner_ml:.1f} ml")
    top = 0.5 * t.inner_height_m + t.wall_thickness_m
    if parts["lighting"].ceiling_radiance > 0 and parts["lighting"].ceiling_height_m <= top:
        raise SpecError(f"scene.lighting.ceiling_height_m = {parts['lighting'].ceiling_height_m} must be above "
                        f"the tank's top face ({top:.3f} m above its centre)")
    spec = SceneSpec(name=name, source=source, preset_keys=filled, **parts)
    _check_crop(spec)
    return spec


def _check_crop(spec: SceneSpec) -> None:
    """``render.crop_px``: whole pixels, width and height both 0 (no crop) or both >= 1, inside the frame."""
    c = spec.render.crop_px
    if any(not float(v).is_integer() for v in c):
        raise SpecError(f"scene.render.crop_px = {c} must be whole pixels")
    x, y, w, h = (int(v) for v in c)
    if (w == 0) != (h == 0) or (w == 0 and (x or y)):
        raise SpecError(f"scene.render.crop_px = {[x, y, w, h]}: give a width and a height >= 1, or [0, 0, 0, 0] "
                        "for the whole frame")
    if w and (x + w > spec.width_px or y + h > spec.height_px):
        raise SpecError(f"scene.render.crop_px = {[x, y, w, h]} reaches outside the {spec.width_px}x{spec.height_px} "
                        "px frame")


def plain_render(spp: int = 64) -> dict:
    """Overrides for exactly ``spp`` samples per pixel, never denoised: benchmarks and checks that
    compare renders with each other or with stored values."""
    return {"render.quality": "custom", "render.spp": int(spp), "render.denoise": "off"}


def unbiased(spec: SceneSpec, command: str) -> SceneSpec:
    """The spec for a command that must never denoise (validate, calibrate): a denoising quality
    the scene only inherited (the default preset) becomes "reference"; a denoiser the scene asks
    for itself (``render.quality`` or ``render.denoise`` in its file) is refused."""
    r = spec.render
    if r.denoise == "off":
        return spec
    if "denoise" not in spec.preset_keys:
        raise SpecError(f"{command} renders unbiased images only, and the scene sets render.denoise = {r.denoise!r}: "
                        "remove it, or set render.quality = \"reference\"")
    if "quality" not in spec.preset_keys:
        raise SpecError(f"{command} renders unbiased images only, and the scene's render.quality = {r.quality!r} "
                        "denoises: use render.quality = \"reference\" (never denoised)")
    return spec.with_overrides({"render.quality": "reference"})


def _fill_preset(render) -> tuple:
    """Fill the render table's missing keys from its quality preset, in place. Returns every render
    key the table left out (filled by the preset or left to its default): those are the keys a
    change of preset may set again (:meth:`SceneSpec.with_overrides`)."""
    if not isinstance(render, dict):
        return ()
    absent = tuple(f.name for f in dataclasses.fields(RenderSpec) if f.name not in render)
    render.setdefault("quality", DEFAULT_QUALITY)
    preset = QUALITY_PRESETS.get(render["quality"]) if isinstance(render["quality"], str) else None
    for k, v in (preset or {}).items():   # an unknown preset: build_dataclass names the bad value
        render.setdefault(k, v)
    return absent


def read_toml(path: str | Path, what: str = "file") -> dict:
    p = Path(path)
    if not p.is_file():
        raise SpecError(f"{what} not found: {p}")
    try:
        with p.open("rb") as fh:
            return tomllib.load(fh)
    except (tomllib.TOMLDecodeError, UnicodeDecodeError) as exc:
        raise SpecError(f"{p}: not valid TOML ({exc})") from None


def _merged(base: dict, over: dict) -> dict:
    out = copy.deepcopy(base)
    for k, v in over.items():
        out[k] = _merged(out[k], v) if isinstance(v, dict) and isinstance(out.get(k), dict) else copy.deepcopy(v)
    return out


def shipped_scenes() -> list[str]:
    from ._paths import data_dir
    return sorted(p.stem for p in data_dir("scenes").glob("*.toml"))


def scene_file(path: str | Path, relative_to: Path | None = None) -> Path:
    """Where a scene named ``path`` is: a file (relative to ``relative_to``, else the current folder),
    else a shipped scene of that name (``mus_polar3d``, ``quick``; ``.toml`` optional)."""
    p = Path(path)
    q = p if p.is_absolute() or relative_to is None else relative_to / p
    if q.is_file():
        return q.resolve()
    if len(p.parts) == 1 and p.suffix in ("", ".toml"):
        from ._paths import data_dir
        shipped = data_dir("scenes") / f"{p.stem}.toml"
        if shipped.is_file():
            return shipped.resolve()
    where = f"relative to {relative_to}" if relative_to is not None else "relative to the current folder"
    raise SpecError(f"scene file not found: {q} (a path {where}, or a shipped scene: "
                    f"{', '.join(shipped_scenes())})")


def read_scene_dict(path: str | Path, chain: tuple = (), files: list | None = None) -> dict:
    """The raw table of a scene file with its ``base`` chain merged in (not yet validated);
    ``files`` collects the paths of the files read (the scene, then its bases). ``base`` is a path
    relative to the file that names it, or a shipped scene's name."""
    path = scene_file(path)
    d = read_toml(path, "scene file")
    if files is not None:
        files.append(path.resolve())
    base = d.pop("base", None)
    if base is None:
        return d
    if not isinstance(base, str) or not base:
        raise SpecError(f"{path}: base must be the path of another scene file")
    bp = scene_file(base, path.parent)
    if bp in chain:
        raise SpecError(f"{path}: base files form a cycle through {bp}")
    return _merged(read_scene_dict(bp, chain + (path.resolve(),), files), d)


def load_scene(path: str | Path) -> SceneSpec:
    """A scene file (or a shipped scene's name: :func:`scene_file`); ``base = "other.toml"`` (relative
    to the file) starts from another scene and overrides its keys table by table. Relative paths
    inside resolve against the named file."""
    return spec_from_dict(read_scene_dict(path), source=str(scene_file(path)))
