"""The oracle's truth of a sample, rendered: the maps t, t_clean, B and t_object that
:mod:`simscatter.writers.truth` defines (the image model and what each map means are in its
docstring) and stores.

Here: t and t_clean from the ground truth's water path and the sensor-weighted spectra; B from the
same scene with the object a perfect absorber (noise off); t_object from two renders, turbid and
clean, with the lights off and the object a uniform Lambertian emitter.
"""
from __future__ import annotations

import json
from pathlib import Path

import numpy as np

from ..writers.truth import TruthMaps, truth_path, write_truth
from ..spectra import relative_power
from ..camera import develop, scene_response, to_output_size
from .shot import UNIT_GLOW, Shot, absorber


def response_weighted_transmission(wavelength_nm, sigma_t_per_m, path_m, response_wl_nm, response) -> np.ndarray:
    """sum_l R(l) exp(-sigma_t(l) L) / sum_l R(l) on the medium's wavelength grid, per path length."""
    wl = np.asarray(wavelength_nm, np.float64)
    r = np.interp(wl, np.asarray(response_wl_nm, np.float64), np.asarray(response, np.float64), left=0.0, right=0.0)
    if not r.sum() > 0:
        raise ValueError("the spectral response is zero on the medium's wavelength grid")
    w = r / r.sum()
    L = np.asarray(path_m, np.float64)
    return np.tensordot(np.exp(-np.multiply.outer(L, np.asarray(sigma_t_per_m, np.float64))), w, axes=([-1], [0]))


def compute_truth(spec, material, view: str, dose_ml: float, *, seed: int, spp: int, gain: float) -> TruthMaps:
    """t and B of the sample ``capture(spec, material, view, dose_ml, seed=seed, spp=spp)`` whose
    images used ``gain`` (the sidecar's ``sensor.gain_per_radiance``). Three renders: B, and the
    emitting object in turbid and clean water for ``t_object``."""
    shot = Shot(spec, material, view, dose_ml)
    black = absorber(material)   # rendered as the sample was: the oracle must not be noisier than it
    scene = shot.scene(material=black, albedo=False, spp=spp)
    stokes = shot.render_as_sample(scene, seed)
    gt = shot.trace(scene)
    del scene
    b, _ = develop(spec.with_overrides({"camera.noise": "off"}), stokes, gain, None)
    emitted = []
    for clean in (False, True):
        sc = shot.scene(clean=clean, material=black, albedo=False, emitter=UNIT_GLOW, lights=False, spp=spp)
        s0 = shot.render_as_sample(sc, seed)[..., 0]
        del sc
        emitted.append(to_output_size(spec, s0))
    e_turbid, e_clean = emitted
    ok = gt.mask & (e_clean > 0)
    t_object = np.where(ok, e_turbid / np.where(ok, e_clean, 1.0), 1.0)
    rwl, r = scene_response(spec)
    r = r * relative_power(spec.lighting.spectrum, rwl)  # light reflected by a grey object: response x illuminant
    L = np.where(gt.mask, gt.water_path_m, 0.0)
    turbid, clear = shot.medium, shot.clean_medium
    t = response_weighted_transmission(turbid.wavelength_nm, turbid.sigma_t_per_m, L, rwl, r)
    t0 = response_weighted_transmission(clear.wavelength_nm, clear.sigma_t_per_m, L, rwl, r)
    return TruthMaps(t=t.astype(np.float32), t_clean=t0.astype(np.float32), B=b.astype(np.float32),
                     mask=gt.mask.astype(bool), t_object=t_object.astype(np.float32))


def truth_from_sidecar(sidecar: dict, scene_dir: str | Path | None = None) -> TruthMaps:
    """Recompute a sample's truth from its JSON sidecar (scene spec, material, view, dose, seed, spp,
    gain). ``scene_dir``: where relative paths in the spec (a spectral response CSV) resolve."""
    from ..config import spec_from_dict
    from ..materials import MaterialSpec
    src = str(Path(scene_dir) / sidecar.get("scene_file", "scene.toml")) if scene_dir else ""
    spec = spec_from_dict(sidecar["scene"], source=src)
    return compute_truth(spec, MaterialSpec.from_dict(sidecar["material"]), sidecar["view"], float(sidecar["dose_ml"]),
                         seed=int(sidecar["seed"]), spp=int(sidecar["spp"]),
                         gain=float(sidecar["sensor"]["gain_per_radiance"]))


def make_truth(dataset_dir: str | Path, paths: list[Path], log=print) -> list[Path]:
    """Compute the missing truth files of the samples ``paths`` (their .mat) from the sidecars
    (three renders each: :func:`compute_truth`)."""
    written = []
    for p in paths:
        tp = truth_path(dataset_dir, p.stem)
        if tp.is_file():
            continue
        side = p.with_suffix(".json")
        if not side.is_file():
            log(f"{p.stem}: no sidecar, cannot compute its truth")
            continue
        written.append(write_truth(dataset_dir, p.stem, truth_from_sidecar(json.loads(side.read_text()))))
        log(f"wrote {written[-1]}")
    return written
