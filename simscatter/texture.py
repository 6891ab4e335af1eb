"""Procedural albedo textures at the paper's three texture-richness levels, and the LBP statistic.

MuS-Polar3D groups its objects by the mean LBP statistic over the valid pixels (the paper's Sec.
"Data Analysis"): dull [0.40, 0.58], balanced [0.58, 0.87], rich [0.87, 1.42]. Its equation gives
the classic 8-neighbour code (Ojala et al. 2002), whose mean over pixels lies in 0-255, so the ranges
cannot be means of codes. The reading taken here is Ojala et al.'s rotation-invariant local variance
VAR_{P,R} (``skimage.feature.local_binary_pattern(..., method="var")``, P = 8, R = 1) on 8-bit
images, in DN^2: it is the one LBP-family statistic of scikit-image with values of that size.

The statistic is measured on the object's *imaged albedo*: per pixel, the diffuse albedo at the
surface point the pixel-centre ray meets through the tank walls (ground truth, no shading, no Monte
Carlo or sensor noise), at the dataset's 1224 x 1024 frame, inside the mask eroded by R so that no
neighbour lies off the object. A capture's own noise would otherwise set the statistic: sensor shot
noise alone gives ~2 DN^2 at mid grey, above all three ranges.

Textures are solid (3-D) band-limited noise evaluated at the mesh vertices (no UVs, no seams): a sum
of random plane waves with wavelengths in [WAVELENGTH_MIN_M, WAVELENGTH_MAX_M], scaled to unit
standard deviation and added to the base albedo with the level's amplitude. The mesh is first
subdivided so that its edges are shorter than MAX_EDGE_M, which the per-vertex albedo needs to carry
the pattern; the new vertices get normals interpolated from the original ones (no faceting).
"""
from __future__ import annotations

import hashlib

import numpy as np
import trimesh

from .config import SpecError

#: the paper's mean-LBP ranges of its three texture classes
LBP_RANGES = {"dull": (0.40, 0.58), "balanced": (0.58, 0.87), "rich": (0.87, 1.42)}
LEVELS = ("none", *LBP_RANGES)
#: albedo amplitude (standard deviation of the added noise, albedo units) per level, calibrated so
#: the default rig's built-in shapes land inside the paper's ranges (tests/test_texture.py)
AMPLITUDE = {"dull": 0.0142, "balanced": 0.0172, "rich": 0.0215}
WAVELENGTH_MIN_M, WAVELENGTH_MAX_M = 0.003, 0.012
N_WAVES = 96
MAX_EDGE_M = 0.0012
ALBEDO_LIMITS = (0.02, 0.98)
LBP_POINTS, LBP_RADIUS = 8, 1


def _rng(seed: int) -> np.random.Generator:
    """The texture's own stream, independent of the renderer's: seed + a fixed tag."""
    tag = int.from_bytes(hashlib.sha256(b"simscatter.texture").digest()[:4], "little")
    return np.random.default_rng([int(seed), tag])


def solid_noise(points_m: np.ndarray, seed: int) -> np.ndarray:
    """Band-limited 3-D noise with zero mean and unit standard deviation (over space) at ``points_m``
    (N, 3) [m]: N_WAVES plane waves, directions uniform on the sphere, wavelengths log-uniform in
    [WAVELENGTH_MIN_M, WAVELENGTH_MAX_M], uniform phases, each of amplitude sqrt(2 / N_WAVES)."""
    rng = _rng(seed)
    d = rng.normal(size=(N_WAVES, 3))
    d /= np.linalg.norm(d, axis=1, keepdims=True)
    lam = np.exp(rng.uniform(np.log(WAVELENGTH_MIN_M), np.log(WAVELENGTH_MAX_M), N_WAVES))
    k = 2.0 * np.pi * d / lam[:, None]                      # [rad/m]
    phase = rng.uniform(0.0, 2.0 * np.pi, N_WAVES)
    return np.sqrt(2.0 / N_WAVES) * np.cos(np.asarray(points_m, float) @ k.T + phase).sum(axis=1)


def subdivide(mesh: trimesh.Trimesh, max_edge_m: float = MAX_EDGE_M,
              vertex_values: np.ndarray | None = None) -> tuple[trimesh.Trimesh, np.ndarray | None]:
    """Split faces until every edge is shorter than ``max_edge_m``. The new vertices lie on the
    original faces; their normals (and ``vertex_values``, one per original vertex, if given) are
    interpolated barycentrically from the original vertices, so the surface shades (and polarizes)
    as before. Returns (mesh, values at the new vertices or None)."""
    v0, f0 = np.asarray(mesh.vertices, float), np.asarray(mesh.faces)
    n0 = np.asarray(mesh.vertex_normals, float)
    v, f, parent = trimesh.remesh.subdivide_to_size(v0, f0, max_edge_m, max_iter=20, return_index=True)
    # one parent face per new vertex (any face using it: vertices on a parent edge interpolate the
    # same two end points from either side)
    owner = np.empty(len(v), np.int64)
    owner[f.ravel()] = np.repeat(parent, 3)
    corners = f0[owner]                                     # (N, 3) original vertex indices
    bary = trimesh.triangles.points_to_barycentric(v0[corners], v)
    n = np.einsum("ij,ijk->ik", bary, n0[corners])
    n /= np.maximum(np.linalg.norm(n, axis=1, keepdims=True), 1e-12)
    values = None if vertex_values is None else (bary * np.asarray(vertex_values, float)[corners]).sum(axis=1)
    return trimesh.Trimesh(vertices=v, faces=f, vertex_normals=n, process=False), values


def textured(mesh: trimesh.Trimesh, base_albedo: np.ndarray | float, level: str, seed: int
             ) -> tuple[trimesh.Trimesh, np.ndarray]:
    """(subdivided mesh, per-vertex grey albedo) for ``level``: ``base_albedo`` (a number or one per
    vertex of ``mesh``) plus the level's noise. The noise lives in the mesh's own (normalised,
    object) frame, so it moves with the object between views."""
    if level not in LBP_RANGES:
        raise SpecError(f"object.texture = {level!r}; choose one of {', '.join(LEVELS)}")
    per_vertex = np.ndim(base_albedo) > 0
    fine, base = subdivide(mesh, vertex_values=base_albedo if per_vertex else None)
    if not per_vertex:
        base = float(base_albedo)
    albedo = base + AMPLITUDE[level] * solid_noise(fine.vertices, seed)
    return fine, np.clip(albedo, *ALBEDO_LIMITS)


def imaged_albedo(mesh_world: trimesh.Trimesh, vertex_albedo: np.ndarray, point_m: np.ndarray,
                  face_index: np.ndarray) -> np.ndarray:
    """(H, W) albedo seen at each pixel: the vertex albedo interpolated at the ground truth's hit
    points (``GroundTruth.point_m`` and ``face_index``, -1 off the object, which gives 0)."""
    H, W = face_index.shape
    out = np.zeros(H * W)
    fi = face_index.ravel()
    on = fi >= 0
    faces = np.asarray(mesh_world.faces)[fi[on]]
    tri = np.asarray(mesh_world.vertices)[faces]
    bary = trimesh.triangles.points_to_barycentric(tri, point_m.reshape(-1, 3)[on])
    out[on] = np.clip((bary * np.asarray(vertex_albedo, float)[faces]).sum(axis=1), 0.0, 1.0)
    return out.reshape(H, W)


def lbp_mean(image: np.ndarray, mask: np.ndarray) -> float:
    """Mean rotation-invariant LBP variance VAR_{8,1} [DN^2] of ``image`` (values in [0, 1], taken
    to 8 bits) over the mask eroded by the LBP radius. Raises ValueError when no pixel is left."""
    from scipy.ndimage import binary_erosion
    from skimage.feature import local_binary_pattern
    img = np.asarray(image, float)
    if img.ndim != 2 or img.shape != np.shape(mask):
        raise ValueError(f"lbp_mean: image {img.shape} and mask {np.shape(mask)} must be the same 2-D shape")
    u8 = np.round(np.clip(np.nan_to_num(img), 0.0, 1.0) * 255.0).astype(np.uint8)
    # scikit-image returns NaN where all neighbours are equal: a variance of 0
    var = np.nan_to_num(local_binary_pattern(u8, LBP_POINTS, LBP_RADIUS, method="var"), nan=0.0)
    inner = binary_erosion(np.asarray(mask, bool), structure=np.ones((3, 3), bool), iterations=LBP_RADIUS)
    if not inner.any():
        raise ValueError("lbp_mean: the mask has no interior pixel")
    return float(var[inner].mean())


def level_of(lbp: float) -> str | None:
    """The paper's texture class of a mean LBP value, or None outside all three ranges."""
    for name, (lo, hi) in LBP_RANGES.items():
        if lo <= lbp < hi or (name == "rich" and lbp == hi):
            return name
    return None
