"""A camera's spectral response with Stokes output: ``simscatter_sensor``, an integrator wrapping volpath.

Mitsuba's ``specfilm`` cannot be combined with ``stokes`` (Mitsuba 3.9), and ``stokes`` writes each
S_k as linear sRGB. This integrator does what ``stokes`` does (rotate the Stokes vector from the
ray's implicit frame into the sensor's: x = image right, y = image up) and then weights the path's
four wavelengths by the response R instead of by the CIE colour-matching functions:

    S_k = mean over the path's wavelengths of  R(l) S_k(l) / p(l)  /  integral R(l) dl

where p is the density Mitsuba drew the wavelengths from (``pdf_rgb_spectrum``: the sensor samples
with ``sample_rgb_spectrum``). A spectrally flat radiance of 1 gives S0 = 1 for any response.
Output: four AOV channels S0..S3 (grayscale) after the film's RGB(A) channels.

The responses themselves (CSV tables, ``cie1931_y`` the default) are the camera's:
:func:`simscatter.camera.load_response`.
"""
from __future__ import annotations

import functools

import numpy as np

PLUGIN = "simscatter_sensor"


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
