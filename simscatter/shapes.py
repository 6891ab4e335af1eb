"""Meshes: built-in procedural shapes, loading any file trimesh reads, and normalisation.

Scanned meshes come in any unit and offset; :func:`normalise` centres the bounding box on the origin
and scales the largest extent to ``size_m``. Canonical object frame: +y up, +z facing the camera.
"""
from __future__ import annotations

import functools
from pathlib import Path

import numpy as np
import trimesh

from .config import SpecError


def _sphere() -> trimesh.Trimesh:
    return trimesh.creation.icosphere(subdivisions=5, radius=1.0)


def _vase() -> trimesh.Trimesh:
    # surface of revolution about +y: foot, belly, neck, lip (radius, height), closed at both ends
    h = np.linspace(0.0, 1.0, 96)
    r = 0.28 + 0.22 * np.sin(np.pi * h * 1.15) ** 2 - 0.12 * np.exp(-((h - 0.85) / 0.07) ** 2)
    profile = np.column_stack([r, h])
    profile = np.vstack([[0.0, 0.0], profile, [0.0, 1.0]])
    m = trimesh.creation.revolve(profile, sections=128)
    m.apply_transform(trimesh.transformations.rotation_matrix(-np.pi / 2, [1, 0, 0]))  # z-axis -> y-axis
    return m


def _torus() -> trimesh.Trimesh:
    m = trimesh.creation.torus(major_radius=1.0, minor_radius=0.4, major_sections=96, minor_sections=48)
    m.apply_transform(trimesh.transformations.rotation_matrix(np.pi / 3, [1, 0, 0]))  # tilted ring
    return m


def _capsule() -> trimesh.Trimesh:
    m = trimesh.creation.capsule(height=1.2, radius=0.5, count=[64, 64])
    m.apply_transform(trimesh.transformations.rotation_matrix(np.pi / 2, [1, 0, 0]))  # upright
    return m


def _blob() -> trimesh.Trimesh:
    m = trimesh.creation.icosphere(subdivisions=5, radius=1.0)
    v = m.vertices
    bump = (0.18 * np.sin(3 * v[:, 0] + 1.0) * np.cos(2 * v[:, 1]) + 0.12 * np.sin(4 * v[:, 2] + 2 * v[:, 1])
            + 0.08 * np.cos(5 * v[:, 0] * v[:, 2]))
    return trimesh.Trimesh(vertices=v * (1.0 + bump)[:, None], faces=m.faces, process=False)


BUILTIN_SHAPES = {"sphere": _sphere, "vase": _vase, "torus": _torus, "capsule": _capsule, "blob": _blob}


def builtin(name: str) -> trimesh.Trimesh:
    try:
        return BUILTIN_SHAPES[name]()
    except KeyError:
        raise SpecError(f"unknown built-in shape '{name}' (built-ins: {', '.join(BUILTIN_SHAPES)})") from None


def load_mesh(path: str | Path) -> trimesh.Trimesh:
    """Read any mesh file trimesh understands (OBJ, PLY, STL, GLB, ...); scenes are concatenated."""
    p = Path(path)
    if not p.is_file():
        raise SpecError(f"mesh file not found: {p}")
    try:
        # unprocessed first: processing drops the faces of non-finite vertices (a silently holed object)
        mesh = trimesh.load(str(p), force="mesh", process=False)
    except Exception as exc:  # trimesh raises many types for malformed files
        raise SpecError(f"cannot read mesh {p}: {type(exc).__name__}: {exc}") from None
    if isinstance(mesh, trimesh.Trimesh) and len(mesh.faces) == 0 and p.suffix.lower() == ".ply":
        strips = _ply_strips(p)  # triangle strips (common in public scans), which trimesh skips
        if strips is not None:
            mesh = trimesh.Trimesh(vertices=strips[0], faces=strips[1], process=False)
    if not isinstance(mesh, trimesh.Trimesh) or len(mesh.faces) == 0:
        raise SpecError(f"mesh {p} has no triangles")
    bad = int((~np.isfinite(np.asarray(mesh.vertices, np.float64))).any(axis=1).sum())
    if bad:
        raise SpecError(f"mesh {p} has {bad} vertices with non-finite (NaN/Inf) coordinates")
    mesh.process()  # what process=True does: merge duplicate vertices, drop unused ones
    return mesh


def strips_to_faces(strips) -> np.ndarray:
    """Triangles (n, 3) of triangle strips (index sequences; -1 restarts a strip), every other one
    flipped so all keep the strip's winding; degenerate ones (a repeated index) dropped."""
    faces = []
    for strip in strips:
        seq = np.asarray(strip, np.int64).ravel()
        for run in np.split(seq, np.flatnonzero(seq < 0)):
            run = run[run >= 0]
            for i in range(len(run) - 2):
                a, b, c = run[i:i + 3]
                if a != b and b != c and a != c:
                    faces.append((b, a, c) if i % 2 else (a, b, c))
    return np.asarray(faces, np.int64).reshape(-1, 3)


def _ply_strips(path: Path) -> tuple[np.ndarray, np.ndarray] | None:
    """(vertices, triangles) of a PLY whose faces are a ``tristrips`` element (trimesh's PLY reader
    parses the element but makes no faces of it); None when there is none or it cannot be read."""
    from trimesh.exchange import ply
    try:
        with open(path, "rb") as f:
            elements, is_ascii, _ = ply._parse_header(f)
            if "tristrips" not in elements or "vertex" not in elements:
                return None
            (ply._ply_ascii if is_ascii else ply._ply_binary)(elements, f)
        vd = elements["vertex"]["data"]
        vertices = np.column_stack([np.asarray(vd[k], np.float64).ravel() for k in ("x", "y", "z")])
        raw = elements["tristrips"]["data"]["vertex_indices"]
        if getattr(raw, "dtype", None) is not None and raw.dtype.names:  # binary: (count, indices) records
            raw = raw[raw.dtype.names[-1]]
        faces = strips_to_faces(list(raw))
    except Exception:  # noqa: BLE001 - a file trimesh cannot parse has no triangles we can read
        return None
    if not len(faces) or faces.max() >= len(vertices):
        return None
    return vertices, faces


@functools.lru_cache(maxsize=8)
def procedural_object(shape: str):
    """The :class:`simscatter.procedural.ProceduralObject` of a ``procedural:<generator>:<seed>``
    shape, or None for any other shape (made once per process for the last few shapes)."""
    from . import procedural
    parsed = procedural.parse_shape(shape)
    return procedural.generate(*parsed) if parsed is not None else None


def resolve(shape: str, relative_to: str | Path | None = None) -> tuple[trimesh.Trimesh, str]:
    """A built-in name, a procedural object (``procedural:<generator>:<seed>``) or a mesh path
    (relative paths resolve against ``relative_to``'s folder)."""
    if shape in BUILTIN_SHAPES:
        return builtin(shape), shape
    proc = procedural_object(shape)
    if proc is not None:
        return proc.mesh.copy(), f"{proc.generator}{proc.seed}"
    p = Path(shape)
    if not p.is_absolute() and relative_to and not p.exists():
        p = Path(relative_to).parent / p
    if not p.suffix:
        raise SpecError(f"unknown built-in shape '{shape}' (built-ins: {', '.join(BUILTIN_SHAPES)}) "
                        "and not a mesh file path")
    return load_mesh(p), p.stem


def _texture_image(visual):
    """The texture image a textured mesh's material really holds, or None: a material colour alone
    (an MTL's Kd, a glTF baseColorFactor) and trimesh's stand-in for texture coordinates without a
    material (a uniform 2x2 image of its default grey 100/255) are not textures."""
    mat = getattr(visual, "material", None)
    img = getattr(mat, "image", None)
    if img is None:
        img = getattr(mat, "baseColorTexture", None)
    if img is None:
        return None
    if img.size == (2, 2):
        from trimesh.visual.material import color_image
        if np.array_equal(np.asarray(img.convert("RGBA")), np.asarray(color_image())):
            return None
    return img


def vertex_albedo(mesh: trimesh.Trimesh) -> np.ndarray | None:
    """Linear RGB albedo in [0, 1] per vertex from the mesh's vertex colours or its texture image
    (sampled at the vertices' UVs: detail finer than the vertex spacing is lost), or None if it has
    neither (texture coordinates without an image leave the material's albedo)."""
    kind = getattr(mesh.visual, "kind", None)
    if kind not in ("vertex", "texture"):
        return None
    if kind == "texture" and _texture_image(mesh.visual) is None:
        return None
    try:
        visual = mesh.visual.to_color() if kind == "texture" else mesh.visual
        rgb = np.asarray(visual.vertex_colors, dtype=np.float64)[:, :3] / 255.0
    except Exception as exc:  # a texture trimesh cannot sample (missing image, bad UVs)
        raise SpecError(f"cannot read the mesh's colours: {type(exc).__name__}: {exc}") from None
    if rgb.shape != (len(mesh.vertices), 3) or not np.isfinite(rgb).all():
        return None
    # 8-bit colours are sRGB-encoded; albedo is linear
    return np.where(rgb <= 0.04045, rgb / 12.92, ((rgb + 0.055) / 1.055) ** 2.4)


def normalise(mesh: trimesh.Trimesh, size_m: float) -> trimesh.Trimesh:
    """Centre the bounding box at the origin and scale its largest extent to ``size_m`` metres."""
    v = np.asarray(mesh.vertices, dtype=np.float64)
    if not np.isfinite(v).all():
        raise SpecError("mesh has non-finite vertex coordinates")
    lo, hi = v.min(axis=0), v.max(axis=0)
    extent = float((hi - lo).max())
    if extent <= 0.0:
        raise SpecError("mesh is degenerate (zero extent)")
    out = mesh.copy()
    out.vertices = (v - 0.5 * (lo + hi)) * (size_m / extent)
    out.vertex_normals = mesh.vertex_normals  # unchanged by a uniform scale; a copy would drop stored ones
    return out


def rotation_matrix(axis: str, angle_deg: float) -> np.ndarray:
    a = np.radians(angle_deg)
    c, s = np.cos(a), np.sin(a)
    if axis == "x":
        return np.array([[1, 0, 0], [0, c, -s], [0, s, c]])
    if axis == "y":
        return np.array([[c, 0, s], [0, 1, 0], [-s, 0, c]])
    raise ValueError(axis)


#: The five viewpoints are rotations of the object about the tank centre, as in the real capture.
#: The camera looks along -z; "left" turns the object's own left side (its +x) towards the camera.
VIEWS = {
    "front": ("y", 0.0),
    "back": ("y", 180.0),
    "left": ("y", -90.0),
    "right": ("y", 90.0),
    "top": ("x", 90.0),
}


def view_rotation(view: str) -> np.ndarray:
    if view not in VIEWS:
        raise SpecError(f"unknown view '{view}' (views: {', '.join(VIEWS)})")
    return rotation_matrix(*VIEWS[view])


def object_rotation(view: str, yaw_deg: float = 0.0, tilt_deg: float = 0.0) -> np.ndarray:
    """The object's rotation about the tank centre: its pose (tilt about its x axis, then yaw about
    its vertical axis) followed by the view's turn."""
    return view_rotation(view) @ rotation_matrix("y", yaw_deg) @ rotation_matrix("x", tilt_deg)
