"""The object's diffuse and specular reflection separated by the renderer (``--separate``).

A real capture can only estimate the split from polarization (``IrawD``/``IrawS``, simscatter/priors.py);
the twin can render it. Three more renders of the sample's scene with the same seed, spp and water:

- the object with its specular layer off (``specular_weight = 0``): diffuse reflection + the rest,
- the object with its diffuse base off (``diffuse_albedo = 0``): specular reflection + the rest,
- the object as a perfect absorber: the rest alone (backscatter, backdrop, walls).

Keys in the .mat, each (H, W, 4) float32, the four polarizer images through the sample's gain and
micro-polarizers, without sensor noise, clipped to [0, 1] like the images; each render goes through
the sample's denoiser as the sample's own did (the sidecar's ``separation.rendered_as``):

    I_diffuse_render  = develop(S_diffuse_only - S_absorber)
    I_specular_render = develop(S_specular_only - S_absorber)

The material model (Mitsuba's ``pplastic``) is linear in each reflectance, so in expectation (undenoised)
I_diffuse_render + I_specular_render + develop(S_absorber) = the noiseless, unclipped images;
each is a Monte Carlo estimate with its own noise (two renders' worth).
"""
from __future__ import annotations

import dataclasses

import numpy as np

from .camera import develop
from .simulate import Shot, absorber
from .writers import sidecar

KEYS = ("I_diffuse_render", "I_specular_render")
#: the row of :data:`KEYS` in the .mat's table of docs/output-formats.md (the other rows:
#: :data:`simscatter.products.MAT_TABLE`)
MAT_TABLE = (
    ("I_diffuse_render I_specular_render", "H x W x 4 float32",
     "with `--separate`: the object's diffuse / specular reflection alone, separated by the renderer (three more "
     "renders: specular layer off, diffuse base off, absorber; each minus the absorber's), through the sample's "
     "gain, no noise, clipped to [0, 1] (`simscatter/separation.py`)"),
)

CONVENTIONS = {
    "I_diffuse_render": "(with --separate) the object's diffuse reflection alone as the camera sees it through the "
                        "water: develop(S[specular_weight = 0] - S[absorber]), four angles, no noise, clipped to [0, 1]",
    "I_specular_render": "(with --separate) the object's specular reflection alone: develop(S[diffuse_albedo = 0] - "
                         "S[absorber])",
}


def separation_stokes(spec, material, view: str, dose_ml: float, *, seed: int, spp: int) -> dict:
    """The three Stokes renders {"diffuse", "specular", "absorber"}: (h, w, 4) each, rendered as the
    sample was (seed, spp, denoiser: :meth:`simscatter.simulate.Shot.render_as_sample`)."""
    shot = Shot(spec, material, view, dose_ml)
    variants = {  # (material, with the object's per-vertex albedo)
        "diffuse": (dataclasses.replace(material, specular_weight=0.0), True),
        "specular": (dataclasses.replace(material, diffuse_albedo=0.0), False),
        "absorber": (absorber(material), False),
    }
    stokes = {}
    for name, (mat, albedo) in variants.items():
        scene = shot.scene(material=mat, albedo=albedo, spp=spp)
        stokes[name] = shot.render_as_sample(scene, seed)
        del scene
    return stokes


def compute_separation(spec, material, view: str, dose_ml: float, *, seed: int, spp: int, gain: float) -> dict:
    """{key: (H, W, 4) float32} for the sample ``capture(spec, material, view, dose_ml, seed=seed)``."""
    stokes = separation_stokes(spec, material, view, dose_ml, seed=seed, spp=spp)
    quiet = spec.with_overrides({"camera.noise": "off"})
    out = {}
    for key, name in zip(KEYS, ("diffuse", "specular")):
        imgs, _ = develop(quiet, stokes[name] - stokes["absorber"], gain, None)
        out[key] = imgs.astype(np.float32)
    return out


def add_separation(cap, spec, material, view: str) -> None:
    """Render the sample's diffuse/specular split into ``cap`` (three more renders) and say so in its
    sidecar (``separation``)."""
    m = cap.metadata
    cap.separation = compute_separation(spec, material, view, m["dose_ml"], seed=m["seed"], spp=m["spp"],
                                        gain=m["sensor"]["gain_per_radiance"])
    sidecar.add(m, "separation", {"keys": CONVENTIONS, "module": "simscatter/separation.py",
                                  "rendered_as": sidecar.rendered_as(m["seed"], m["spp"], spec.render)})
