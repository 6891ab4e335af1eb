"""Ground truth traced through the refracting tank walls.

Mitsuba's AOVs stop at the first hit, which through a glass tank is the wall. Here one ray per pixel
centre is followed through the air|glass and glass|water interfaces with Snell's law (total internal
reflection follows the mirror direction) until it meets the object, the backdrop or nothing.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from ..camera import CameraGeometry
from ..geometry import AIR_IOR, GLASS_ID, OBJECT_ID, WATER_ID

MAX_INTERFACES = 12


@dataclass(frozen=True)
class GroundTruth:
    mask: np.ndarray        # (H, W) bool, object seen through the walls
    normal_cam: np.ndarray  # (H, W, 3) float32 unit normals, camera frame (x right, y up, z to camera); 0 off-mask
    depth_m: np.ndarray     # (H, W) float32 camera-frame z distance to the surface point [m]; 0 off-mask
    # The pixel-centre ray's first stretch of water (world frame, metres): where it enters through the
    # front wall's inner face, its unit direction there, and its length to the object (on the mask) or
    # to the next wall (off it). Eq. 1's line of sight, and the path of the direct transmission t.
    water_entry_m: np.ndarray | None = None  # (H, W, 3) float32
    water_dir: np.ndarray | None = None      # (H, W, 3) float32
    water_path_m: np.ndarray | None = None   # (H, W) float32; 0 where the ray never reaches the water
    # where the ray meets the object (world frame): the hit point and the mesh face; -1 off the mask
    point_m: np.ndarray | None = None        # (H, W, 3) float64, 0 off the mask
    face_index: np.ndarray | None = None     # (H, W) int64


def _shape(scene, shape_id: str):
    for s in scene.shapes():
        if s.id() == shape_id:
            return s
    raise KeyError(shape_id)


def _follow(scene, ray, ptrs, iors, origin, forward):
    """Follow ``ray`` (one or a wavefront) through the walls; works in scalar and JIT variants."""
    import drjit as dr
    import mitsuba as mi
    obj, glass, water = ptrs
    glass_ior, water_ior = iors
    active = mi.Bool(True)
    hit = mi.Bool(False)
    normal = mi.Vector3f(0.0)
    depth = mi.Float(0.0)
    point, face = mi.Point3f(0.0), mi.UInt32(0)
    back = mi.Bool(False)  # the object's hit faces away from the ray (seen from inside it)
    in_water = mi.Bool(False)  # on the first stretch of water (entered, not yet left)
    w_entry, w_dir, w_len = mi.Point3f(0.0), mi.Vector3f(0.0), mi.Float(0.0)
    for _ in range(MAX_INTERFACES):
        si = scene.ray_intersect(ray, active)
        valid = active & si.is_valid()
        on_obj = valid & (si.shape == obj)
        on_glass = valid & (si.shape == glass)
        on_water = valid & (si.shape == water)
        w_len = dr.select(in_water & valid, si.t, w_len)
        in_water = mi.Bool(False)
        n_sh = si.sh_frame.n
        n_sh = dr.select(dr.dot(n_sh, ray.d) > 0, -n_sh, n_sh)  # face the viewer (open scans)
        hit |= on_obj
        normal = dr.select(on_obj, n_sh, normal)
        depth = dr.select(on_obj, dr.dot(si.p - origin, forward), depth)
        point = dr.select(on_obj, si.p, point)
        face = dr.select(on_obj, si.prim_index, face)
        back = dr.select(on_obj, dr.dot(si.n, ray.d) > 0, back)

        active = on_glass | on_water
        if not dr.any(active):
            break
        n_int = dr.select(on_glass, glass_ior, water_ior)
        n_ext = dr.select(on_glass, AIR_IOR, glass_ior)
        ng = si.n
        cos_i = -dr.dot(ray.d, ng)
        entering = cos_i > 0
        ng = dr.select(entering, ng, -ng)
        cos_i = dr.abs(cos_i)
        eta = dr.select(entering, n_ext / n_int, n_int / n_ext)
        k = 1.0 - eta * eta * (1.0 - cos_i * cos_i)
        refracted = eta * ray.d + (eta * cos_i - dr.sqrt(dr.maximum(k, 0.0))) * ng
        reflected = ray.d + 2.0 * cos_i * ng
        d_new = dr.normalize(dr.select(k < 0.0, reflected, refracted))
        enters = on_water & entering & (k >= 0.0) & (w_len == 0.0)  # w_len > 0 once it has left
        w_entry = dr.select(enters, si.p, w_entry)
        w_dir = dr.select(enters, d_new, w_dir)
        in_water = enters
        ray = dr.select(active, si.spawn_ray(d_new), ray)
    return hit, normal, depth, (w_entry, w_dir, w_len), (point, face, back)


def _closed(shape) -> bool:
    """Whether a Mitsuba mesh is closed (every edge shared by exactly two triangles)."""
    import mitsuba as mi
    try:
        f = np.asarray(mi.traverse(shape)["faces"], np.int64).reshape(-1, 3)
    except Exception:  # noqa: BLE001 - not a mesh with a face buffer: treat as open
        return False
    e = np.sort(np.concatenate([f[:, [0, 1]], f[:, [1, 2]], f[:, [2, 0]]]), axis=1)
    key = np.sort(e[:, 0] * (int(f.max(initial=0)) + 1) + e[:, 1])   # one integer per undirected edge
    if not len(key):
        return False
    starts = np.flatnonzero(np.r_[True, key[1:] != key[:-1], True])
    return bool((np.diff(starts) == 2).all())


#: where a pixel-centre ray slips through a closed mesh between two triangles (the intersection test
#: is not watertight) it is traced again this far off the centre [px]
RETRACE_OFFSET_PX = 1e-3


def trace(scene, cam: CameraGeometry, glass_ior: float, water_ior: float, window=None, sensor=None) -> GroundTruth:
    """The ground truth of the frame of ``cam``, or of its ``window`` (x, y, width, height) [px]
    only: then ``sensor`` must be the whole frame's camera (:func:`simscatter.render.scene.frame_sensor`),
    so that every ray is the one the frame traces through that pixel and the window's ground truth
    equals the frame's, bit for bit."""
    return _trace(scene, cam, glass_ior, water_ior, window, sensor)


def trace_mask(scene, cam: CameraGeometry, glass_ior: float, water_ior: float, px: np.ndarray, py: np.ndarray,
               sensor=None) -> np.ndarray:
    """Whether the rays through frame positions (px, py) [px] meet the object (bool per position)."""
    return _trace(scene, cam, glass_ior, water_ior, None, sensor, points=(px, py))


def _trace(scene, cam, glass_ior, water_ior, window, sensor, points=None):
    import drjit as dr
    import mitsuba as mi

    W, H = cam.width_px, cam.height_px
    as_ptr = getattr(mi, "ShapePtr", lambda s: s)  # scalar variants compare Shape objects directly
    shapes = tuple(_shape(scene, k) for k in (OBJECT_ID, GLASS_ID, WATER_ID))
    ptrs = tuple(as_ptr(x) for x in shapes)
    sensor = sensor if sensor is not None else scene.sensors()[0]
    origin = mi.Point3f(*cam.origin_m)
    forward = mi.Vector3f(*cam.forward)
    iors = (glass_ior, water_ior)

    def run(px: np.ndarray, py: np.ndarray):
        """Trace the rays through film positions (px, py) [px]; numpy arrays per ray."""
        n = len(px)
        if mi.variant().startswith("scalar"):
            # one Python call per pixel: slow, but the scalar variant is only the no-LLVM fallback
            out = [np.zeros(n, bool), np.zeros((n, 3)), np.zeros(n), np.zeros((n, 3)), np.zeros((n, 3)),
                   np.zeros(n), np.zeros((n, 3)), np.zeros(n, np.int64), np.zeros(n, bool)]
            for i in range(n):
                pos = mi.Point2f(px[i] / W, py[i] / H)
                ray, _ = sensor.sample_ray(0.0, 0.5, pos, mi.Point2f(0.5, 0.5))
                h, nn, d, (we, wd, wl), (hp, hf, hb) = _follow(scene, mi.Ray3f(ray), ptrs, iors, origin, forward)
                vals = (bool(h), (nn[0], nn[1], nn[2]), float(d), (we[0], we[1], we[2]), (wd[0], wd[1], wd[2]),
                        float(wl), (hp[0], hp[1], hp[2]), int(hf), bool(hb))
                for a, v in zip(out, vals):
                    a[i] = v
            return out
        # copied into Dr.Jit's memory: mi.Float(ndarray) maps numpy's buffer, and the kernels' packet
        # loads depend on its alignment, so each capture would trace the rays with new kernels
        pos = mi.Point2f(mi.Float((px / W).tolist()), mi.Float((py / H).tolist()))
        ray, _ = sensor.sample_ray(dr.zeros(mi.Float, n), mi.Float(0.5), pos, mi.Point2f(0.5, 0.5))
        hit, normal, depth, (we, wd, wl), (hp, hf, hb) = _follow(scene, mi.Ray3f(ray), ptrs, iors, origin, forward)

        def vec(v):
            return np.stack([np.array(c, dtype=np.float64) for c in (v.x, v.y, v.z)], axis=-1)
        return [np.array(hit, dtype=bool), vec(normal), np.array(depth, dtype=np.float64), vec(we), vec(wd),
                np.array(wl, dtype=np.float64), vec(hp), np.array(hf, dtype=np.int64), np.array(hb, dtype=bool)]

    if points is not None:
        fx, fy = np.asarray(points[0], np.float64), np.asarray(points[1], np.float64)
    else:
        x0, y0, w, h = window if window is not None else (0, 0, W, H)
        idx = np.arange(w * h)
        fx, fy = x0 + idx % w + 0.5, y0 + idx // w + 0.5
    res = run(fx, fy)
    if _closed(shapes[0]):  # a closed object seen from outside is never hit from inside: a leak
        for dx, dy in ((RETRACE_OFFSET_PX, RETRACE_OFFSET_PX), (-RETRACE_OFFSET_PX, RETRACE_OFFSET_PX)):
            leak = np.flatnonzero(res[0] & res[8])
            if not len(leak):
                break
            again = run(fx[leak] + dx, fy[leak] + dy)
            fixed = ~(again[0] & again[8])
            for a, b in zip(res, again):
                a[leak[fixed]] = b[fixed]
    if points is not None:
        return res[0]
    mask, n_world, depth_np, entry, wdir, wlen, point, face = res[:8]
    W, H = w, h  # the arrays' size from here on

    mask = mask.reshape(H, W)
    rot = cam.world_to_camera()[:3, :3]
    n_cam = (n_world @ rot.T).reshape(H, W, 3)
    norm = np.linalg.norm(n_cam, axis=-1, keepdims=True)
    n_cam = np.where(mask[..., None], n_cam / np.maximum(norm, 1e-12), 0.0).astype(np.float32)
    depth_np = np.where(mask, depth_np.reshape(H, W), 0.0).astype(np.float32)
    wlen = np.where(np.isfinite(wlen), wlen, 0.0)  # a miss after entering cannot happen inside a closed box
    return GroundTruth(mask=mask, normal_cam=n_cam, depth_m=depth_np,
                       water_entry_m=entry.reshape(H, W, 3).astype(np.float32),
                       water_dir=wdir.reshape(H, W, 3).astype(np.float32),
                       water_path_m=wlen.reshape(H, W).astype(np.float32),
                       point_m=np.where(mask[..., None], point.reshape(H, W, 3), 0.0),
                       face_index=np.where(mask, face.reshape(H, W), -1))
