"""The polarization camera, all of it (numpy only): where it is (a pinhole outside the front wall:
:class:`CameraGeometry`), its spectral response, its micro-polarizers, mosaic and sensor noise, the
camera model that turns a Stokes render into the dataset's images (:func:`develop`) and the sidecar's
``sensor`` entry. The Mitsuba plugin that weights a render by the response is
:mod:`simscatter.render.sensor`.

Input of the model is the grayscale Stokes render (S0, S1, S2 in radiance units); output the four
micro-polarizer images as image values in [0, 1] (1 = full well), exactly what the dataset stores.

- Micro-polarizers with a finite extinction ratio ER (pass/block transmittance; IMX250MZR ~300:1 at
  525 nm in the rig, ``camera.extinction_ratio`` in scenes/mus_polar3d.toml) are partial linear polarizers with principal transmittances 1 and
  1/ER: I_t = 0.5 [(1 + 1/ER) S0 + (1 - 1/ER)(S1 cos 2t + S2 sin 2t)]. ER = inf gives the ideal
  images exactly; the DoP computed from the four images shrinks by (ER - 1) / (ER + 1).
- Division-of-focal-plane mosaic: each sensor pixel sits behind one polarizer of the 2x2 pattern
  MOSAIC_ANGLES_DEG ([[90, 45], [135, 0]], as polanalyser reads this sensor). ``mosaic`` samples a
  Stokes render at sensor resolution through it; ``split`` takes every second pixel, as the real
  pipeline does, so each angle image is shifted by one sensor pixel (half an output pixel).
- Sensor: electrons = value x full well + dark current x exposure; Poisson shot noise, Gaussian read
  noise, clipping at the full well, quantization to ``bit_depth`` bits. Seeded (numpy PCG64).
"""
from __future__ import annotations

import dataclasses
import functools
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from .config import SceneSpec, SpecError
from .polar import ANGLES_DEG, four_angles

#: Polarizer angle [deg] of each pixel of a 2x2 super-pixel, (row, column), IMX250MZR.
MOSAIC_ANGLES_DEG = ((90, 45), (135, 0))


def micropolarizer_images(stokes: np.ndarray, extinction_ratio=(np.inf,) * 4) -> np.ndarray:
    """(..., >=3) S0, S1, S2 -> (..., 4) I0, I45, I90, I135 through partial polarizers.

    ``extinction_ratio``: one value or one per angle (0, 45, 90, 135), each >= 1 (inf = ideal)."""
    er = np.broadcast_to(np.asarray(extinction_ratio, dtype=float), (4,))
    if np.any(~(er >= 1.0)):
        raise ValueError(f"extinction ratios must be >= 1 (inf = ideal), got {er.tolist()}")
    leak = 1.0 / er                          # 0 for an ideal polarizer
    # 0.5 [(1 + l) S0 + (1 - l) lin] = (1 - l) I_ideal + l S0: bit-identical to the ideal when l = 0
    return (1.0 - leak) * four_angles(stokes) + leak * stokes[..., 0, None]


def dolp_scale(extinction_ratio: float) -> float:
    """How much a polarizer of this extinction ratio scales the measured DoP: (ER - 1) / (ER + 1)."""
    return 1.0 if np.isinf(extinction_ratio) else (extinction_ratio - 1.0) / (extinction_ratio + 1.0)


def _angle_index(angle_deg: int) -> int:
    return ANGLES_DEG.index(angle_deg)


def mosaic(stokes_full: np.ndarray, extinction_ratio=(np.inf,) * 4) -> np.ndarray:
    """(2H, 2W, >=3) Stokes at sensor resolution -> (2H, 2W) raw intensities, each pixel through
    its own polarizer of MOSAIC_ANGLES_DEG."""
    if stokes_full.shape[0] % 2 or stokes_full.shape[1] % 2:
        raise ValueError(f"a mosaic needs even sensor dimensions, got {stokes_full.shape[:2]}")
    four = micropolarizer_images(stokes_full, extinction_ratio)
    raw = np.empty(stokes_full.shape[:2])
    for r in range(2):
        for c in range(2):
            raw[r::2, c::2] = four[r::2, c::2, _angle_index(MOSAIC_ANGLES_DEG[r][c])]
    return raw


def split(raw: np.ndarray) -> np.ndarray:
    """(2H, 2W) raw mosaic -> (H, W, 4) I0, I45, I90, I135 (every second pixel per angle)."""
    if raw.shape[0] % 2 or raw.shape[1] % 2:
        raise ValueError(f"a mosaic has even dimensions, got {raw.shape}")
    out = np.empty((raw.shape[0] // 2, raw.shape[1] // 2, 4), dtype=raw.dtype)
    for r in range(2):
        for c in range(2):
            out[..., _angle_index(MOSAIC_ANGLES_DEG[r][c])] = raw[r::2, c::2]
    return out


@dataclass(frozen=True)
class SensorNoise:
    """Sensor noise in electrons [e-]; ``exposure_s`` only scales the dark current. Built from the
    scene's camera by :func:`sensor_noise`."""
    full_well_e: float             # the values and their sources: the scene's [camera] section
    read_noise_e: float            # (simscatter/config.py CameraSpec; scenes/mus_polar3d.toml)
    dark_current_e_per_s: float
    exposure_s: float
    bit_depth: int

    def __post_init__(self):
        for name in ("full_well_e", "read_noise_e", "dark_current_e_per_s", "exposure_s"):
            v = getattr(self, name)
            if not (np.isfinite(v) and v >= 0) or (name == "full_well_e" and v <= 0):
                raise ValueError(f"{name} = {v} must be finite and >= 0 (full well > 0)")
        if self.bit_depth not in (8, 10, 12, 16):
            raise ValueError(f"bit_depth = {self.bit_depth}; choose 8, 10, 12 or 16")

    @property
    def levels(self) -> int:
        return 2 ** self.bit_depth - 1

    def expected(self, value: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Mean and variance of the output value for a noise-free input value (before clipping):
        signal + dark electrons, shot + read noise, plus the uniform quantization error."""
        mu_e = np.asarray(value, float) * self.full_well_e + self.dark_current_e_per_s * self.exposure_s
        var_e = mu_e + self.read_noise_e ** 2
        return mu_e / self.full_well_e, var_e / self.full_well_e ** 2 + 1.0 / (12.0 * self.levels ** 2)

    def apply(self, value: np.ndarray, seed) -> np.ndarray:
        """Noisy, clipped, quantized image values in [0, 1] for noise-free values (any shape)."""
        rng = np.random.default_rng(seed)
        mu_e = np.clip(np.asarray(value, float), 0.0, None) * self.full_well_e
        mu_e = mu_e + self.dark_current_e_per_s * self.exposure_s
        e = rng.poisson(mu_e).astype(float) + rng.normal(0.0, self.read_noise_e, mu_e.shape)
        dn = np.round(np.clip(e / self.full_well_e, 0.0, 1.0) * self.levels)
        return dn / self.levels


def auto_gain(clean_images: np.ndarray, percentile: float = 99.5, target: float = 0.8) -> float:
    """The operator's exposure: image value per unit radiance that puts the ``percentile`` of the
    clean capture's four images at ``target`` of full scale."""
    ref = float(np.percentile(np.asarray(clean_images, float), percentile))
    if not np.isfinite(ref) or ref <= 0:
        raise ValueError("the clean capture is black; cannot set the exposure from it")
    return target / ref


#: how ``sensor.noise_seed`` is derived (simscatter.capture's develop stage)
NOISE_SEED = "[seed, k, 1] (numpy PCG64)"


def sensor_noise(spec: SceneSpec) -> SensorNoise | None:
    """The scene camera's sensor noise model, None when ``camera.noise = "off"``."""
    c = spec.camera
    if c.noise == "off":
        return None
    return SensorNoise(full_well_e=c.full_well_e, read_noise_e=c.read_noise_e,
                              dark_current_e_per_s=c.dark_current_e_per_s, exposure_s=c.exposure_s,
                              bit_depth=c.bit_depth)


def develop(spec: SceneSpec, stokes: np.ndarray, gain: float, noise_seed) -> tuple[np.ndarray, np.ndarray | None]:
    """Stokes render -> (four images (H, W, 4) in [0, 1], raw mosaic (2H, 2W) or None): through the
    scene's micro-polarizers (extinction ratio), mosaic and split when ``camera.mosaic`` is on (the
    render is then at sensor resolution), sensor noise when ``camera.noise`` is on."""
    c = spec.camera
    noise = sensor_noise(spec)
    if c.mosaic == "off":
        vals = gain * micropolarizer_images(stokes, c.extinction_ratio)
        vals = noise.apply(vals, noise_seed) if noise else np.clip(vals, 0.0, 1.0)
        return vals.astype(np.float32), None
    raw = gain * mosaic(stokes, c.extinction_ratio)
    raw = noise.apply(raw, noise_seed) if noise else np.clip(raw, 0.0, 1.0)
    return split(raw).astype(np.float32), raw.astype(np.float32)


def to_output_size(spec: SceneSpec, image: np.ndarray) -> np.ndarray:
    """A render at :func:`simscatter.simulate.rendered_spec`'s size back to the output images' size (the mean of each
    2x2 block when the mosaic is on)."""
    if spec.camera.mosaic == "off":
        return image
    return image.reshape(image.shape[0] // 2, 2, image.shape[1] // 2, 2, *image.shape[2:]).mean(axis=(1, 3))


def sensor_entry(spec, gain: float, render_px, mosaic_angles_deg=None) -> dict:
    """The sidecar's ``sensor``: exposure, the gain used, polarizers, mosaic, render size, noise."""
    c = spec.camera
    return {"exposure": c.exposure, "gain_per_radiance": gain,
            "extinction_ratio": list(c.extinction_ratio), "mosaic": c.mosaic,
            "mosaic_angles_deg": [list(r) for r in mosaic_angles_deg] if mosaic_angles_deg is not None else None,
            "render_px": list(render_px), "noise": c.noise,
            "noise_seed": NOISE_SEED if c.noise != "off" else None}


# ---------------------------------------------------------------------------------------------------
# Where the camera is, and its spectral response

@dataclass(frozen=True)
class CameraGeometry:
    """Pinhole camera outside the front wall. Camera frame: x right, y up, z towards the camera."""
    origin_m: tuple
    right: tuple
    up: tuple
    forward: tuple
    fov_x_deg: float
    width_px: int
    height_px: int
    focal_length_px: float

    def intrinsics(self) -> dict:
        return {"fx_px": self.focal_length_px, "fy_px": self.focal_length_px,
                "cx_px": self.width_px / 2.0, "cy_px": self.height_px / 2.0,
                "width_px": self.width_px, "height_px": self.height_px, "fov_x_deg": self.fov_x_deg}

    def world_to_camera(self) -> np.ndarray:
        """4x4 matrix taking world points (m) to the camera frame (x right, y up, z to the camera)."""
        rot = np.array([self.right, self.up, [-c for c in self.forward]])
        m = np.eye(4)
        m[:3, :3] = rot
        m[:3, 3] = -rot @ np.asarray(self.origin_m)
        return m

    def to_dict(self) -> dict:
        d = dataclasses.asdict(self)
        d["world_to_camera"] = self.world_to_camera().tolist()
        d["intrinsics"] = self.intrinsics()
        return d


def camera_geometry(spec: SceneSpec) -> CameraGeometry:
    cam, tank = spec.camera, spec.tank
    z = 0.5 * tank.inner_depth_m + tank.wall_thickness_m + cam.standoff_m
    pitch_mm = cam.sensor_width_mm / spec.width_px  # effective pitch of one output pixel
    return CameraGeometry(origin_m=(0.0, 0.0, z), right=(1.0, 0.0, 0.0), up=(0.0, 1.0, 0.0),
                          forward=(0.0, 0.0, -1.0), fov_x_deg=cam.fov_x_deg, width_px=spec.width_px,
                          height_px=spec.height_px, focal_length_px=cam.focal_length_mm / pitch_mm)


#: the response every scene defaults to: CIE 1931 y-bar (colour-science), the luminance
LUMINANCE_RESPONSE = "cie1931_y"
#: the built-in responses' tables: ``response_<name>.csv`` (wavelength_nm,response)
RESPONSE_DIR = Path(__file__).parent / "render" / "data"


def response_names() -> list[str]:
    return sorted({LUMINANCE_RESPONSE} | {p.stem.removeprefix("response_") for p in RESPONSE_DIR.glob("response_*.csv")})


def load_response(name_or_path: str, base_dir: str | Path | None = None) -> tuple[np.ndarray, np.ndarray]:
    """(wavelength_nm, response) from a built-in name or a CSV file (relative to ``base_dir``)."""
    if name_or_path == LUMINANCE_RESPONSE:
        from .spectra import cie_y_bar
        return cie_y_bar()
    p = RESPONSE_DIR / f"response_{name_or_path}.csv"
    if not p.is_file():
        p = Path(name_or_path)
        if not p.is_absolute() and base_dir:
            p = Path(base_dir) / p
        if not p.is_file():
            raise SpecError(f"spectral response '{name_or_path}' not found (built-in: {', '.join(response_names())}, "
                            "or a CSV file wavelength_nm,response)")
    return _read_csv(str(p))


def scene_response(spec) -> tuple[np.ndarray, np.ndarray]:
    """The scene's camera response (``camera.spectral_response``, a CSV relative to the scene file)."""
    return load_response(spec.camera.spectral_response, Path(spec.source).parent if spec.source else None)


@functools.lru_cache(maxsize=8)
def _read_csv(p: str) -> tuple[np.ndarray, np.ndarray]:
    rows = []
    try:
        for line in Path(p).read_text().splitlines():
            line = line.split("#", 1)[0].strip()
            if line and not line.lower().startswith("wavelength"):
                a, b = line.split(",")
                rows.append((float(a), float(b)))
        data = np.array(rows, dtype=float).reshape(-1, 2)
    except (ValueError, UnicodeDecodeError):
        raise SpecError(f"{p}: expected two numeric columns wavelength_nm,response") from None
    wl, r = data[:, 0], data[:, 1]
    if len(wl) < 2 or np.any(np.diff(wl) <= 0) or not np.all(np.isfinite(data)) or np.any(r < 0) or not r.any():
        raise SpecError(f"{p}: wavelengths must increase, responses be finite, >= 0 and not all zero")
    return wl, r
