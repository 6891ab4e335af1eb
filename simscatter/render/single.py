"""``simscatter_single``: a Monte Carlo reference for single scattering, whatever the light's way in.

volpath's ``max_depth`` counts surface and medium interactions alike, so it isolates one scattering
event only when the light is reached in a fixed number of interfaces (a point light in the water).
Light from outside the tank comes through the walls after any number of Fresnel reflections and total
internal reflections. This integrator (the inner one of ``simscatter_sensor``) builds paths with
exactly one medium interaction from Mitsuba's own geometry, BSDFs, phase function and medium:

1. the camera ray through the front wall: the two dielectric interfaces are sampled as Mitsuba does
   (Mueller weights), paths that reflect there are dropped (Eq. 1's line of sight is the transmitted ray);
2. one scattering point on the first stretch of water, distance t in [0, L] drawn from the
   truncated exponential of sigma_t at the path's first wavelength, weight
   sigma_s(l) exp(-sigma_t(l) t) / pdf(t) per wavelength (hero-wavelength spectral weights);
3. ``mode = "point"``: next-event estimation to the scene's (point) emitter with the phase
   function's Mueller matrix and exp(-sigma_t r) (the light must be in the water);
   ``mode = "rig"``: a direction sampled from the phase function, then the ray is followed through
   the walls (dielectric BSDF sampling, TIR included) with the medium's attenuation exp(-sigma_t d) on
   every stretch inside the water and no further medium interaction, to the environment, the ceiling
   panel (a null-BSDF emitter: its radiance is added and the ray goes on) or the backdrop, whose
   outgoing radiance is looked up in a table (``backdrop_data``: the evaluator's approximation, see
   :func:`simscatter.validate.measure_backdrop`) instead of a second bounce.
"""
from __future__ import annotations

import numpy as np

from ..geometry import BACKDROP_ID, CEILING_ID, GLASS_ID, WATER_ID

PLUGIN = "simscatter_single"
MAX_SEGMENTS = 16




def integrator_dict(mode: str, backdrop_radiance=None, backdrop_half_m: float = 1.0) -> dict:
    """The inner integrator's dict (wrap it with :func:`simscatter.render.sensor.integrator_dict`)."""
    d = {"type": PLUGIN, "mode": mode}
    if backdrop_radiance is not None:
        import mitsuba as mi
        d["backdrop_data"] = mi.TensorXf(np.ascontiguousarray(backdrop_radiance, np.float32))
        d["backdrop_half"] = float(backdrop_half_m)
    return d
