"""A camera's spectral response with Stokes output: ``simscatter_sensor``, an integrator wrapping volpath.

Mitsuba's ``specfilm`` cannot be combined with ``stokes`` (Mitsuba 3.9), and ``stokes`` writes each
S_k as linear sRGB. This integrator does what ``stokes`` does (rotate the Stokes vector from the
ray's implicit frame into the sensor's: x = image right, y = image up) and then weights the path's
four wavelengths by the response R instead of by the CIE colour-matching functions:

    S_k = mean over the path's wavelengths of  R(l) S_k(l) / p(l)  /  integral R(l) dl

where p is the density Mitsuba drew the wavelengths from (``pdf_rgb_spectrum``: the sensor samples
with ``sample_rgb_spectrum``). A spectrally flat radiance of 1 gives S0 = 1 for any response.
Output: four AOV channels S0..S3 (grayscale) after the film's RGB(A) channels.

Responses are CSV tables ``wavelength_nm,response`` (any positive scale): a name in
``simscatter/render/data/response_<name>.csv`` or a file path; ``cie1931_y`` (the default) is CIE
1931 y-bar from colour-science's datasets (:mod:`simscatter.spectra`).
"""
from __future__ import annotations

import functools
from pathlib import Path

import numpy as np

from ..config import SpecError

PLUGIN = "simscatter_sensor"
LUMINANCE_RESPONSE = "cie1931_y"
DATA = Path(__file__).parent / "data"


def response_names() -> list[str]:
    return sorted({LUMINANCE_RESPONSE} | {p.stem.removeprefix("response_") for p in DATA.glob("response_*.csv")})


def load_response(name_or_path: str, base_dir: str | Path | None = None) -> tuple[np.ndarray, np.ndarray]:
    """(wavelength_nm, response) from a built-in name or a CSV file (relative to ``base_dir``)."""
    if name_or_path == LUMINANCE_RESPONSE:
        from ..spectra import cie_y_bar
        return cie_y_bar()
    p = DATA / f"response_{name_or_path}.csv"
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


def regular_response(wl: np.ndarray, r: np.ndarray, step_nm: float = 1.0) -> tuple[float, float, np.ndarray]:
    """The response resampled on a regular grid (Mitsuba's ``regular`` spectrum): (min, max, values)."""
    grid = np.arange(wl[0], wl[-1] + 1e-9, step_nm)
    return float(grid[0]), float(grid[-1]), np.interp(grid, wl, r)


def integrator_dict(inner: dict, wl: np.ndarray, r: np.ndarray) -> dict:
    lo, hi, values = regular_response(wl, r)
    return {"type": PLUGIN, "integrator": inner,
            "response": {"type": "regular", "wavelength_min": lo, "wavelength_max": hi,
                         "values": ", ".join(f"{v:.8g}" for v in values)},
            "response_integral": float(np.trapezoid(values, dx=1.0))}


@functools.cache
def _class(variant: str):
    import drjit as dr
    import mitsuba as mi

    class SensorIntegrator(mi.SamplingIntegrator):
        def __init__(self, props):
            mi.SamplingIntegrator.__init__(self, props)
            self.inner = props["integrator"]
            self.response = props["response"]
            self.inv_integral = 1.0 / float(props["response_integral"])
            self.n_doses = int(getattr(self.inner, "n_doses", 0))   # simscatter_tank rendering a dose series

        def sample(self, scene, sampler, ray, medium=None, active=True):
            sensor = scene.sensors()[0]
            vertical = sensor.world_transform() @ mi.Vector3f(0.0, 1.0, 0.0)
            rot = mi.mueller.rotate_stokes_basis(-ray.d, mi.mueller.stokes_basis(-ray.d), dr.cross(ray.d, vertical))
            si = dr.zeros(mi.SurfaceInteraction3f)
            si.wavelengths = ray.wavelengths
            pdf = mi.pdf_rgb_spectrum(ray.wavelengths)
            w = self.response.eval(si, active) * dr.select(pdf != 0, dr.rcp(pdf), 0.0) * self.inv_integral
            if self.n_doses:  # a dose series: the inner integrator weights its wavelengths itself
                out = []
                for s in self.inner.sample_doses(scene, sampler, ray, 0.25 * w, active):
                    out += [rot[i, 0] * s[0] + rot[i, 1] * s[1] + rot[i, 2] * s[2] + rot[i, 3] * s[3] for i in range(4)]
                return dr.zeros(mi.Spectrum), mi.Bool(True), out
            spec, valid, aovs = self.inner.sample(scene, sampler, ray, medium, active)
            spec = rot @ spec
            out = []
            for k in range(4):
                v = spec[k, 0] * w
                out.append(0.25 * (v[0] + v[1] + v[2] + v[3]))
            return spec, valid, out + list(aovs)

        def aov_names(self):
            if self.n_doses:
                return [f"S{k}_dose{d}" for d in range(self.n_doses) for k in range(4)]
            return ["S0", "S1", "S2", "S3"] + list(self.inner.aov_names())

        def to_string(self):
            return f"SensorIntegrator[inner={self.inner}]"

    return SensorIntegrator


def register() -> None:
    import mitsuba as mi

    from .variant import register_plugin
    register_plugin("integrator", PLUGIN, _class(mi.variant()))
