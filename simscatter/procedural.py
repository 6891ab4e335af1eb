"""Seeded procedural objects: endless watertight meshes of the MuS-Polar3D object kinds.

The real dataset's 42 objects are resin sculptures/figurines (54 %), glazed ceramics (24 %) and
unglazed ceramics (22 %). Three generators make stand-ins for pretraining sets, each from one
``(generator, seed)`` pair:

``revolution``
    Surfaces of revolution about +y from a random monotone-cubic (PCHIP) profile, in four families:
    ``vase`` (foot, belly, neck, lip), ``bottle`` (body, shoulder, long narrow neck), ``bowl`` (foot
    ring, flaring wall) and ``cup`` (near-cylindrical wall, optional handle). Bowls and cups always,
    vases and bottles often, are vessels: the outer solid minus an inner cavity, the outer region
    eroded by the wall thickness, that opens at the top (through the neck for vases and bottles).
    The signed distance to the profile curve is computed exactly on a fine (radius, height) grid
    and revolved by sampling it at (sqrt(x^2 + z^2), y); foot, rim and floor edges are rounded by a
    smooth maximum (the negated smooth minimum below). A cup handle is a torus in the xy plane,
    smoothly joined to the wall, its inner half cut away by the cavity.
``sculpture``
    Figurine-like bodies: a torso ellipsoid, a head on top and further randomly oriented ellipsoids
    and capsules (2-6 of them, or 1-3 mirror pairs about x = 0 for 60 % of the bodies), each attached
    to the surface of one already placed so that it overlaps it (one connected body), sometimes on a
    round plinth; merged by the polynomial smooth minimum
    ``smin(a, b, k) = min(a, b) - max(k - |a - b|, 0)^2 / (4 k)`` (I. Quilez, "Smooth minimum",
    iquilezles.org/articles/smin, 2013). Ellipsoids use Quilez's distance bound
    ``|q/r| (|q/r| - 1) / |q/r^2|`` (iquilezles.org/articles/ellipsoids). Layouts thinner than 0.4
    of their length along an axis, or filling less than 0.3 of their bounding box, are redrawn
    (cheaply, before any field is evaluated); the rare survivor is stretched to 0.42.
``superquadric``
    Superellipsoids (A. H. Barr, "Superquadrics and angle-preserving transformations", IEEE CG&A
    1(1), 1981) with random exponents in [0.25, 1.8] and axis ratios, with an optional taper and
    twist about +y; the field is the radial Euclidean distance |p| (1 - F(p)^(-e1/2)) of the
    inside-outside function F (A. Jaklic, A. Leonardis, F. Solina, "Segmentation and Recovery of
    Superquadrics", Kluwer 2000, ch. 2).

Relief: every generator then draws a displacement amplitude (none with probability 0.2, else up to
0.02 of the object's size, capped for thin vessel walls) and adds smooth seeded 3-D noise to the
field: a sum of 24 random Fourier features sin(w . p + phi) with random directions, 1.5-6 cycles
per object size and 1/frequency weights, normalised to unit standard deviation.

Meshing: every field is negative inside and sampled on a regular grid of cell h = size / 74, about
80 cells along the longest axis once padded by three cells plus 3.5 noise amplitudes; the outermost
layer is forced outside, so the surface is closed whatever the noise does, and values within 1e-3 h
of zero are nudged off it (a vertex exactly on a grid point would merge into zero-area faces). The
grid's sign changes count the faces to come; a grid that would give more than 80k (about a quarter of
the cups) is evaluated again on a coarser one. It is meshed with
``skimage.measure.marching_cubes`` (level 0), merged, rid of degenerate faces, reduced to its
largest connected component (by area), oriented outwards (positive volume) and checked to be
watertight and winding-consistent (RuntimeError otherwise). The mesh is then centred on its
bounding box and scaled to a largest extent of 1: the object frame is unitless, +y up (the caller
scales to metres with ``shapes.normalise``).

Measured over 300 seeds each on one core of an AMD EPYC (numpy 2.4, scikit-image 0.26, trimesh 5.2,
the machine otherwise busy): revolution 0.14 s mean per object (95th percentile 0.22 s, max 0.30 s)
and 24k-79k faces (mean 50k); sculpture 0.08 s (max 0.23 s), 15k-50k faces (mean 26k);
superquadric 0.07 s (max 0.14 s), 8k-63k faces (mean 31k). All of seeds 0-899 of each generator
pass the checks of tests/test_procedural.py (closed, one body, chunky, crop fill).

Determinism: the shape is drawn from ``numpy.random.default_rng(SeedSequence([seed, generator
index]))`` and evaluated with a fixed sequence of numpy operations, so the same pair gives
byte-identical vertices and faces in every call and process on a machine. This module sits in the
bottom numpy layer: it imports only numpy, scipy, scikit-image, trimesh and ``config.SpecError``.
"""
from __future__ import annotations

import re
from dataclasses import dataclass

import numpy as np
import trimesh
from scipy import ndimage
from scipy.interpolate import PchipInterpolator
from scipy.spatial import cKDTree
from skimage.measure import marching_cubes

from .config import SpecError

GENERATORS: tuple[str, ...] = ("revolution", "sculpture", "superquadric")
PREFIX = "procedural"
FAMILIES: tuple[str, ...] = ("vase", "bowl", "bottle", "cup")
#: the MuS-Polar3D paper's object statistics
MATERIAL_SHARES = {"resin": 0.54, "glazed_ceramic": 0.24, "unglazed_ceramic": 0.22}
#: P(generator | material), in the order of GENERATORS
GENERATOR_SHARES = {"resin": (0.15, 0.70, 0.15), "glazed_ceramic": (0.70, 0.15, 0.15),
                    "unglazed_ceramic": (0.70, 0.15, 0.15)}
SEED_LIMIT = 2 ** 31
MAX_FACES = 80_000
CELLS = 74                     # grid cells across the shape's largest extent (before padding)
_WORD = 0x70726F63             # "proc": the catalogue's stream word
_KIND = {"sculpture": "Figurine", "superquadric": "Superquadric"}


@dataclass(frozen=True)
class ProceduralObject:
    generator: str          # one of GENERATORS
    seed: int               # in [0, 2**31)
    params: dict            # every drawn parameter, JSON-serialisable
    mesh: trimesh.Trimesh   # watertight, outward faces, object frame (+y up, largest extent 1)


@dataclass(frozen=True)
class CatalogueEntry:
    name: str
    shape: str
    generator: str
    seed: int
    material: str


def _check(generator, seed) -> int:
    if generator not in GENERATORS:
        raise SpecError(f"unknown procedural generator {generator!r}; allowed: {', '.join(GENERATORS)}")
    if isinstance(seed, bool) or not isinstance(seed, (int, np.integer)) or not 0 <= seed < SEED_LIMIT:
        raise SpecError(f"procedural seed {seed!r} must be an integer in [0, 2**31)")
    return int(seed)


def _rng(generator: str, seed: int) -> np.random.Generator:
    return np.random.default_rng(np.random.SeedSequence([seed, GENERATORS.index(generator)]))


def _fl(x) -> list:
    return [float(v) for v in np.ravel(x)]


def _unit(v):
    return v / np.linalg.norm(v)


def _rotation(axis, angle) -> np.ndarray:
    """Rodrigues: rotation by ``angle`` about the unit ``axis``."""
    k = np.array([[0, -axis[2], axis[1]], [axis[2], 0, -axis[0]], [-axis[1], axis[0], 0]])
    return np.eye(3) + np.sin(angle) * k + (1 - np.cos(angle)) * (k @ k)


def _smin(a, b, k):
    h = np.maximum(k - np.abs(a - b), 0.0)
    return np.minimum(a, b) - h * h / (4.0 * k)


def _smax(a, b, k):
    return -_smin(-a, -b, k)


# ---------------------------------------------------------------- revolution
def _side_distance(ys, rs, hgt, h2):
    """Signed distance (negative inside) of the tube |x| <= r(y) on a grid of (|x|, y) nodes with
    spacing h2: exact distance to the densely sampled profile curve (nearest vertex, then its two
    segments), so the revolved wall carries no raster steps."""
    profile = PchipInterpolator(ys, rs)
    cy = np.linspace(-0.3, hgt + 0.3, 1001)
    curve = np.column_stack([profile(np.clip(cy, 0.0, hgt)), cy])  # radius held beyond both ends
    gx, gy = np.arange(0.0, 0.64, h2), np.arange(-0.12, hgt + 0.2, h2)
    pts = np.stack(np.meshgrid(gx, gy, indexing="ij"), axis=-1).reshape(-1, 2)
    near = cKDTree(curve).query(pts)[1]
    dist = np.full(len(pts), np.inf)
    for j in (np.maximum(near - 1, 0), np.minimum(near, len(curve) - 2)):
        a, ab = curve[j], curve[j + 1] - curve[j]
        t = np.clip(((pts - a) * ab).sum(axis=1) / (ab * ab).sum(axis=1), 0.0, 1.0)
        dist = np.minimum(dist, np.linalg.norm(pts - a - t[:, None] * ab, axis=1))
    inside = pts[:, 0] < profile(np.clip(pts[:, 1], 0.0, hgt))
    return np.where(inside, -dist, dist).reshape(len(gx), len(gy))


def _profile(rng, family):
    """Control points (heights, radii) of the outer profile, max radius 0.5; wall, floor, open."""
    u = rng.uniform
    if family == "vase":
        hgt = u(1.1, 1.6)
        ys = [0.0, u(0.25, 0.5) * hgt, u(0.72, 0.85) * hgt, hgt]
        rn = u(0.16, 0.28)
        rs = [u(0.25, 0.4), 0.5, rn, rn + u(0.0, 0.12)]
        is_open = bool(rng.random() < 0.7)
    elif family == "bottle":
        hgt = u(1.3, 1.8)
        yb, rn = u(0.45, 0.62) * hgt, u(0.16, 0.24)
        ys = [0.0, 0.5 * yb, yb, yb + u(0.12, 0.2) * hgt, hgt - 0.04, hgt]
        rs = [u(0.42, 0.5), 0.5, 0.5, rn, rn, rn + u(0.0, 0.03)]
        is_open = bool(rng.random() < 0.6)
    elif family == "bowl":
        hgt, rf, foot, p = u(0.32, 0.55), u(0.18, 0.3), u(0.02, 0.05), u(0.45, 0.9)
        s = np.linspace(0.0, 1.0, 7)
        ys = [0.0, *(foot + (hgt - foot) * s)]
        rs = [rf, *(rf + (0.5 - rf) * s ** p)]
        is_open = True
    else:  # cup
        hgt, rb = u(0.75, 1.1), u(0.36, 0.47)
        ys, rs = [0.0, 0.5 * hgt, hgt], [rb, 0.5 * (rb + 0.5) + u(-0.02, 0.03), 0.5]
        is_open = True
    wall = u(0.045, 0.07) * max(1.0, hgt) * (1.15 if family == "cup" else 1.0)  # >= 3 grid cells
    floor = wall * u(1.0, 1.6) + (ys[1] if family == "bowl" else 0.0)
    return np.array(ys), np.minimum(np.array(rs), 0.5), wall, floor, is_open


def _revolution(rng):
    family = FAMILIES[int(rng.integers(len(FAMILIES)))]  # first draw: see family()
    ys, rs, wall, floor, is_open = _profile(rng, family)
    hgt, rr = float(ys[-1]), float(rng.uniform(0.01, 0.3 * wall if is_open else 0.03))
    h2 = 0.004
    side = _side_distance(ys, rs, hgt, h2)
    handle = None
    if family == "cup" and rng.random() < 0.6:
        yc = hgt * rng.uniform(0.45, 0.6)
        big = min(hgt * rng.uniform(0.22, 0.3), yc - 2 * wall, hgt - yc - 2 * wall)
        handle = {"y": float(yc), "major": float(big), "minor": float(rng.uniform(0.045, 0.065)),
                  "x": float(PchipInterpolator(ys, rs)(yc) - 0.5 * wall)}
    params = {"family": family, "height": hgt, "profile_y": _fl(ys), "profile_r": _fl(rs),
              "open": is_open, "wall": float(wall), "floor": float(floor), "round": rr, "handle": handle}

    def field(x, y, z):
        rho, yy = np.broadcast_arrays(np.sqrt(x * x + z * z), y)
        at = np.stack([rho.ravel() / h2, (yy.ravel() + 0.12) / h2])
        tall = _smax(ndimage.map_coordinates(side, at, order=1, mode="nearest").reshape(rho.shape), -y, rr)
        d = _smax(tall, y - hgt, rr)  # the outer solid, its foot and rim edges rounded
        if handle is not None:
            q = np.sqrt((x - handle["x"]) ** 2 + (y - handle["y"]) ** 2) - handle["major"]
            d = _smin(d, np.sqrt(q * q + z * z) - handle["minor"], 0.04)
        if is_open:  # minus the cavity: the tall solid eroded by the wall, above the floor
            d = _smax(d, -_smax(tall + wall, floor - y, 0.5 * wall), 0.25 * wall)
        return d
    extra = 0.0 if handle is None else handle["x"] + handle["major"] + handle["minor"] - 0.5
    lo, hi = np.array([-0.5, 0.0, -0.5]), np.array([0.5 + extra, hgt, 0.5])
    return params, field, lo, hi, wall / 12.0


# ---------------------------------------------------------------- sculpture
def _prim_box(p):
    if p["type"] == "capsule":
        a, b = np.array(p["a"]), np.array(p["b"])
        return np.minimum(a, b) - p["radius"], np.maximum(a, b) + p["radius"]
    if p["type"] == "plinth":
        half = np.array([p["radius"], p["half_height"], p["radius"]])
        return np.array(p["centre"]) - half, np.array(p["centre"]) + half
    rot, r = _rotation(np.array(p["axis"]), p["angle"]), np.array(p["radii"])
    half = np.sqrt(((rot * r) ** 2).sum(axis=1))
    return np.array(p["centre"]) - half, np.array(p["centre"]) + half


def _attach(p, u, s):
    """A point on primitive p's surface roughly in world direction u (s: position along a capsule)."""
    if p["type"] == "capsule":
        a, b = np.array(p["a"]), np.array(p["b"])
        d = _unit(b - a)
        perp = u - (u @ d) * d
        return a + s * (b - a) + p["radius"] * _unit(perp + 1e-9)
    rot, r = _rotation(np.array(p["axis"]), p["angle"]), np.array(p["radii"])
    ul = rot.T @ u
    return np.array(p["centre"]) + rot @ (ul / np.linalg.norm(ul / r))


def _mirror(p):
    """Primitive p reflected in the plane x = 0."""
    q = dict(p)
    for key in ("a", "b", "centre"):
        if key in q:
            q[key] = [-q[key][0], q[key][1], q[key][2]]
    if "axis" in q:  # M R(n, t) M = R((n_x, -n_y, -n_z), t) for M = diag(-1, 1, 1)
        q["axis"] = [q["axis"][0], -q["axis"][1], -q["axis"][2]]
    return q


def _limb(rng, parent, dirn):
    """A capsule or ellipsoid that overlaps ``parent`` at its surface point in direction ``dirn``."""
    u = rng.uniform
    s = _attach(parent, dirn, u(0.4, 1.0))
    if rng.random() < 0.55:
        r = u(0.08, 0.13)
        out = _unit(dirn + 0.5 * rng.normal(size=3))
        return {"type": "capsule", "a": _fl(s - r * dirn), "b": _fl(s + u(0.15, 0.35) * out), "radius": float(r)}
    radii = u(0.1, 0.2) * u(0.7, 1.0, 3)
    return {"type": "ellipsoid", "centre": _fl(s + 0.3 * radii.min() * dirn), "axis": _fl(_unit(rng.normal(size=3))),
            "angle": float(u(-np.pi, np.pi)), "radii": _fl(radii)}


def _volume(p):
    """Volume of one primitive (overlaps not subtracted): a cheap fill measure of a layout."""
    if p["type"] == "capsule":
        return np.pi * p["radius"] ** 2 * (np.linalg.norm(np.subtract(p["b"], p["a"])) + 4 / 3 * p["radius"])
    if p["type"] == "plinth":
        return 2 * np.pi * p["radius"] ** 2 * p["half_height"]
    return 4 / 3 * np.pi * np.prod(p["radii"])


def _box(prims):
    boxes = [_prim_box(p) for p in prims]
    return np.min([b[0] for b in boxes], axis=0), np.max([b[1] for b in boxes], axis=0)


def _sculpture(rng):
    u = rng.uniform
    symmetric = bool(rng.random() < 0.6)  # limbs in mirror pairs about x = 0
    tilt = np.array([1.0, 0.0, 0.0]) if symmetric else _unit(rng.normal(size=3) * [1, 0, 1] + 1e-9)
    torso = {"type": "ellipsoid", "centre": [0.0, 0.0, 0.0], "axis": _fl(tilt), "angle": float(u(-0.3, 0.3)),
             "radii": [u(0.22, 0.34), u(0.32, 0.48), u(0.18, 0.3)]}
    up = _rotation(tilt, torso["angle"])[:, 1]
    rh = u(0.13, 0.22)
    head = {"type": "ellipsoid", "centre": _fl(up * (torso["radii"][1] + 0.45 * rh)),
            "axis": _fl(tilt if symmetric else _unit(rng.normal(size=3))), "angle": float(u(-np.pi, np.pi)),
            "radii": _fl(rh * u(0.85, 1.15, 3))}
    for _ in range(30):  # redraw the limbs until the layout is chunky
        prims = [torso, head]
        for _ in range(int(rng.integers(1, 4) if symmetric else rng.integers(2, 7))):
            dirn = rng.normal(size=3) + [0.0, -0.3, 0.0]
            if symmetric:
                dirn[0] = abs(dirn[0]) + 0.4
            prims.append(_limb(rng, prims[int(rng.integers(len(prims)))], _unit(dirn)))
            if symmetric:  # the twin hangs on the parent's twin
                prims.append(_mirror(prims[-1]))
        if rng.random() < 0.35:  # a round plinth under the lowest part
            low = prims[int(np.argmin([_prim_box(p)[0][1] for p in prims]))]
            s = _attach(low, np.array([0.0, -1.0, 0.0]), 1.0)
            half = u(0.04, 0.08)
            centre = s + [0.0, 0.3 * half, 0.0]
            if symmetric:
                centre[0] = 0.0
            prims.append({"type": "plinth", "centre": _fl(centre), "half_height": float(half),
                          "radius": float(max(u(0.3, 0.42), abs(s[0]) + 0.12))})
        lo, hi = _box(prims)
        if (hi - lo).min() >= 0.4 * (hi - lo).max() and sum(map(_volume, prims)) >= 0.3 * np.prod(hi - lo):
            break
    # a layout still thinner than 0.42 of its length along some axis is stretched there (about the torso)
    stretch = np.maximum(1.0, 0.42 * (hi - lo).max() / (hi - lo))
    k = float(u(0.04, 0.1))

    def field(x, y, z):
        x, y, z = x / stretch[0], y / stretch[1], z / stretch[2]
        d = None
        for p in prims:
            if p["type"] == "capsule":
                a, b = np.array(p["a"]), np.array(p["b"])
                ba = b - a
                px, py, pz = x - a[0], y - a[1], z - a[2]
                t = np.clip((px * ba[0] + py * ba[1] + pz * ba[2]) / (ba @ ba), 0.0, 1.0)
                e = np.sqrt((px - t * ba[0]) ** 2 + (py - t * ba[1]) ** 2 + (pz - t * ba[2]) ** 2) - p["radius"]
            elif p["type"] == "plinth":  # capped vertical cylinder
                c = p["centre"]
                dr = np.sqrt((x - c[0]) ** 2 + (z - c[2]) ** 2) - p["radius"]
                dy = np.abs(y - c[1]) - p["half_height"]
                e = np.sqrt(np.maximum(dr, 0) ** 2 + np.maximum(dy, 0) ** 2) + np.minimum(np.maximum(dr, dy), 0)
            else:
                rot, r, c = _rotation(np.array(p["axis"]), p["angle"]), np.array(p["radii"]), p["centre"]
                q = [(x - c[0]) * rot[0, j] + (y - c[1]) * rot[1, j] + (z - c[2]) * rot[2, j] for j in range(3)]
                k0 = np.sqrt(sum((q[j] / r[j]) ** 2 for j in range(3)))
                k1 = np.sqrt(sum((q[j] / r[j] ** 2) ** 2 for j in range(3))) + 1e-12
                e = k0 * (k0 - 1.0) / k1
            d = e if d is None else _smin(d, e, k)
        return d * stretch.min()  # stretch >= 1: still a distance bound
    params = {"symmetric": symmetric, "primitives": prims, "smooth": k, "stretch": _fl(stretch)}
    return params, field, lo * stretch - 0.02, hi * stretch + 0.02, np.inf


# ---------------------------------------------------------------- superquadric
def _superquadric(rng):
    u = rng.uniform
    radii = np.array([u(0.28, 0.5), u(0.35, 0.5), u(0.28, 0.5)])
    e1, e2 = float(u(0.25, 1.8)), float(u(0.25, 1.8))
    taper = float(u(-0.35, 0.35)) if rng.random() < 0.4 else 0.0
    twist = float(u(-1.2, 1.2)) if rng.random() < 0.4 else 0.0
    params = {"radii": _fl(radii), "e1": e1, "e2": e2, "taper": taper, "twist": twist}

    def field(x, y, z):
        t = y / radii[1]
        scale = 1.0 + taper * t
        c, s = np.cos(twist * t), np.sin(twist * t)
        xq, zq = (c * x + s * z) / scale, (c * z - s * x) / scale
        f = ((np.abs(xq / radii[0]) ** (2 / e2) + np.abs(zq / radii[2]) ** (2 / e2)) ** (e2 / e1)
             + np.abs(y / radii[1]) ** (2 / e1))
        norm = np.sqrt(xq * xq + y * y + zq * zq)
        return np.where(norm > 1e-9, norm * (1.0 - np.maximum(f, 1e-30) ** (-e1 / 2)), -radii.min())
    half = radii * [1 + abs(taper), 1, 1 + abs(taper)] * (1.42 if twist else 1.0)
    half[1] = radii[1]
    return params, field, -half, half, np.inf


# ---------------------------------------------------------------- meshing
_BUILDERS = {"revolution": _revolution, "sculpture": _sculpture, "superquadric": _superquadric}


def _noise(rng, size):
    k = 24
    dirs = rng.normal(size=(k, 3))
    dirs /= np.linalg.norm(dirs, axis=1, keepdims=True)
    freq, phase = rng.uniform(1.5, 6.0, k), rng.uniform(0.0, 2 * np.pi, k)
    weight = 1.0 / freq
    weight /= np.sqrt(0.5 * (weight ** 2).sum())  # unit standard deviation
    return {"directions": _fl(dirs), "cycles_per_size": _fl(freq), "phases": _fl(phase),
            "weights": _fl(weight), "size": float(size)}


def _grid(field, lo, hi, amp, noise, cells):
    """The field plus relief on a padded grid of ``cells`` cells across the largest extent."""
    size = float((hi - lo).max())
    h = size / cells
    pad = 3 * h + 3.5 * amp
    axes = [lo[i] - pad + h * np.arange(int(np.ceil((hi[i] - lo[i] + 2 * pad) / h)) + 1) for i in range(3)]
    x, y, z = axes[0][:, None, None], axes[1][None, :, None], axes[2][None, None, :]
    vol = np.broadcast_to(field(x, y, z), (len(axes[0]), len(axes[1]), len(axes[2]))).copy()
    if amp > 0:
        w = 2 * np.pi * np.reshape(noise["directions"], (-1, 3)) * np.array(noise["cycles_per_size"])[:, None] / size
        for wk, ph, a in zip(w, noise["phases"], noise["weights"]):  # sin(P + Z) = sin P cos Z + cos P sin Z
            plane, zz = x[:, :, 0] * wk[0] + y[:, :, 0] * wk[1] + ph, z[0, 0] * wk[2]
            vol += (amp * a * np.sin(plane))[:, :, None] * np.cos(zz)
            vol += (amp * a * np.cos(plane))[:, :, None] * np.sin(zz)
    vol[[0, -1], :, :] = vol[:, [0, -1], :] = vol[:, :, [0, -1]] = h  # closed whatever the field does
    vol[np.abs(vol) < 1e-3 * h] = 1e-3 * h  # no vertex exactly on a grid point (it would merge into slivers)
    return vol, h, [a[0] for a in axes]


def _faces_estimate(vol) -> int:
    """Marching cubes puts one vertex on every grid edge that changes sign; a closed mesh has ~2 faces per vertex."""
    inside = vol < 0
    return 2 * sum(np.count_nonzero(np.diff(inside, axis=i)) for i in range(3))


def _mesh(vol, h, origin) -> trimesh.Trimesh:
    verts, faces, _, _ = marching_cubes(vol, 0.0, spacing=(h, h, h), allow_degenerate=False)
    mesh = trimesh.Trimesh(verts + origin, faces, process=True)
    mesh.update_faces(mesh.nondegenerate_faces())
    mesh.remove_unreferenced_vertices()
    labels = trimesh.graph.connected_component_labels(mesh.face_adjacency, node_count=len(mesh.faces))
    if labels.max() > 0:  # keep the largest connected component (by area), as mesh.split would
        mesh.update_faces(labels == np.argmax(np.bincount(labels, weights=mesh.area_faces)))
        mesh.remove_unreferenced_vertices()
    if mesh.volume < 0:
        mesh.invert()
    if not (mesh.is_watertight and mesh.is_winding_consistent and mesh.volume > 0):
        raise RuntimeError("procedural mesh is not a closed outward surface (marching cubes failed)")
    v = np.asarray(mesh.vertices)
    vlo, vhi = v.min(axis=0), v.max(axis=0)
    return trimesh.Trimesh((v - 0.5 * (vlo + vhi)) / (vhi - vlo).max(), mesh.faces, process=False)


def generate(generator: str, seed: int) -> ProceduralObject:
    """The watertight object of ``(generator, seed)``; deterministic."""
    seed = _check(generator, seed)
    rng = _rng(generator, seed)
    params, field, lo, hi, amp_cap = _BUILDERS[generator](rng)
    size = float((hi - lo).max())
    frac = 0.0 if rng.random() < 0.2 else float(rng.uniform(0.002, 0.02))
    amp = min(frac * size, amp_cap)
    noise = _noise(rng, size)
    params["relief"] = {"fraction": frac, "amplitude": float(amp), **noise}
    grid = _grid(field, lo, hi, amp, noise, CELLS)
    faces = _faces_estimate(grid[0])
    if faces > MAX_FACES:  # large vessels (cups with a handle): a coarser grid, recorded in params
        params["cells"] = int(CELLS * np.sqrt(0.92 * MAX_FACES / faces))
        grid = _grid(field, lo, hi, amp, noise, params["cells"])
    mesh = _mesh(*grid)
    if len(mesh.faces) > MAX_FACES:
        raise RuntimeError(f"procedural:{generator}:{seed} has {len(mesh.faces)} faces (> {MAX_FACES})")
    return ProceduralObject(generator, seed, params, mesh)


def family(seed: int) -> str:
    """The ``revolution`` family of a seed, without meshing (the builder's first draw)."""
    seed = _check("revolution", seed)
    return FAMILIES[int(_rng("revolution", seed).integers(len(FAMILIES)))]


def shape_string(generator: str, seed: int) -> str:
    return f"{PREFIX}:{generator}:{_check(generator, seed)}"


def parse_shape(text: str) -> tuple[str, int] | None:
    """``(generator, seed)`` of "procedural:<generator>:<seed>"; None for any other shape name."""
    if not text.startswith(PREFIX + ":"):
        return None
    m = re.fullmatch(re.escape(PREFIX) + r":([a-z]+):(\d+)", text)
    if m is None:
        raise SpecError(f"malformed procedural shape {text!r}; expected '{PREFIX}:<generator>:<seed>'")
    return m.group(1), _check(m.group(1), int(m.group(2)))


def catalogue(n: int, global_seed: int) -> list[CatalogueEntry]:
    """n procedural dataset objects; entry j depends only on (global_seed, j). Meshes nothing."""
    if isinstance(n, bool) or not isinstance(n, (int, np.integer)) or n < 1:
        raise SpecError(f"catalogue size {n!r} must be an integer >= 1")
    if isinstance(global_seed, bool) or not isinstance(global_seed, (int, np.integer)) \
            or not 0 <= global_seed < SEED_LIMIT:
        raise SpecError(f"catalogue seed {global_seed!r} must be an integer in [0, 2**31)")
    materials = list(MATERIAL_SHARES)
    out = []
    for j in range(int(n)):
        rng = np.random.default_rng(np.random.SeedSequence([int(global_seed), _WORD, j]))
        material = materials[int(rng.choice(len(materials), p=list(MATERIAL_SHARES.values())))]
        gen = GENERATORS[int(rng.choice(len(GENERATORS), p=GENERATOR_SHARES[material]))]
        seed = int(rng.integers(0, SEED_LIMIT))
        kind = family(seed).capitalize() if gen == "revolution" else _KIND[gen]
        out.append(CatalogueEntry(f"Proc{j:04d}{kind}", shape_string(gen, seed), gen, seed, material))
    return out
