"""``simscatter_sensor``'s Mitsuba integrator class (what it computes: :mod:`simscatter.render.sensor`)."""
from __future__ import annotations

import drjit as dr
import mitsuba as mi

from ..sensor import PLUGIN

VARIANT = mi.variant()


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

