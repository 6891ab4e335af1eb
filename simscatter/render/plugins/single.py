"""``simscatter_single``'s Mitsuba integrator class (the method and its parameters:
:mod:`simscatter.render.single`)."""
from __future__ import annotations

import drjit as dr
import mitsuba as mi
import numpy as np

from ...geometry import BACKDROP_ID, CEILING_ID, GLASS_ID, WATER_ID
from ..single import MAX_SEGMENTS, PLUGIN

VARIANT = mi.variant()


def scale(M, w):
    """Every entry of the Mueller matrix M times the per-wavelength spectrum w."""
    out = mi.Spectrum(M)
    for i in range(4):
        for j in range(4):
            out[i, j] = M[i, j] * w
    return out

class SingleScatter(mi.SamplingIntegrator):
    def __init__(self, props):
        mi.SamplingIntegrator.__init__(self, props)
        self.mode = str(props.get("mode", "rig"))
        if self.mode not in ("rig", "point"):
            raise ValueError(f"{PLUGIN}: mode must be 'rig' or 'point', not {self.mode!r}")
        self.max_segments = int(props.get("max_segments", MAX_SEGMENTS))
        self.ids = {"glass": GLASS_ID, "water": WATER_ID, "backdrop": BACKDROP_ID, "ceiling": CEILING_ID}
        self.table = None
        self.cos_cone = float(np.cos(np.radians(float(props.get("cone_deg", 35.0)))))
        mix = np.array([float(props.get("mix_phase", 0.4)), float(props.get("mix_uniform", 0.2)),
                        float(props.get("mix_cone", 0.4))])
        self.mix = tuple((mix / mix.sum()).tolist())
        if "backdrop_data" in props:
            t = np.array(props["backdrop_data"], dtype=np.float64)
            self.tab_ny, self.tab_nx = t.shape
            self.table = mi.Float(np.ascontiguousarray(t, np.float32).ravel())
            self.tab_half = float(props["backdrop_half"])

    def _shapes(self, scene):
        found = {}
        for s in scene.shapes():
            for k, v in self.ids.items():
                if s.id() == v:
                    found[k] = mi.ShapePtr(s)
        return found

    def _backdrop(self, p):
        """Bilinear lookup of the backdrop table at world (x, y), as RigLights.backdrop_lookup."""
        nx, ny, h = self.tab_nx, self.tab_ny, self.tab_half
        fx = dr.clip((p.x + h) / (2 * h) * nx - 0.5, 0.0, nx - 1.0)
        fy = dr.clip((h - p.y) / (2 * h) * ny - 0.5, 0.0, ny - 1.0)
        ix = dr.minimum(mi.UInt32(fx), max(nx - 2, 0))
        iy = dr.minimum(mi.UInt32(fy), max(ny - 2, 0))
        ax, ay = fx - mi.Float(ix), fy - mi.Float(iy)
        jx, jy = dr.minimum(ix + 1, nx - 1), dr.minimum(iy + 1, ny - 1)
        g = lambda yy, xx: dr.gather(mi.Float, self.table, yy * nx + xx)
        top = dr.lerp(g(iy, ix), g(iy, jx), ax)
        bot = dr.lerp(g(jy, ix), g(jy, jx), ax)
        return dr.lerp(top, bot, ay)

    def sample(self, scene, sampler, ray, medium=None, active=True):
        sh = self._shapes(scene)
        ray = mi.Ray3f(ray)
        alive = mi.Bool(active)
        thr = mi.Spectrum(1.0)
        ctx = mi.BSDFContext()
        # 1. the front wall: air|glass then glass|water, transmitted
        for want in ("glass", "water"):
            si = scene.ray_intersect(ray, alive)
            alive &= si.is_valid() & (si.shape == sh[want])
            bsdf = si.bsdf(ray)
            bs, w = bsdf.sample(ctx, si, sampler.next_1d(alive), sampler.next_2d(alive), alive)
            d_new = si.to_world(bs.wo)
            alive &= (dr.dot(d_new, si.n) < 0) & (dr.dot(ray.d, si.n) < 0)
            thr = dr.select(alive, thr @ si.to_world_mueller(w, -bs.wo, si.wi), thr)
            ray = si.spawn_ray(d_new)
        water = sh["water"]
        # 2. one scattering point on the first stretch of water
        si = scene.ray_intersect(ray, alive)
        alive &= si.is_valid() & (si.shape == water)
        med = water.interior_medium()
        mei = dr.zeros(mi.MediumInteraction3f)
        mei.wavelengths = ray.wavelengths
        mei.time = ray.time
        mei.p = ray.o
        sig_s, _, sig_t = med.get_scattering_coefficients(mei, alive)
        L = dr.select(alive, si.t, 0.0)
        s0 = dr.maximum(sig_t[0], 1e-12)
        norm = 1.0 - dr.exp(-s0 * L)
        u = sampler.next_1d(alive)
        t = -dr.log(dr.maximum(1.0 - u * norm, 1e-30)) / s0
        t = dr.minimum(t, L)
        pdf = s0 * dr.exp(-s0 * t) / dr.maximum(norm, 1e-30)
        alive &= (pdf > 0) & (L > 0)
        thr = scale(thr, sig_s * dr.exp(-sig_t * t) / dr.maximum(pdf, 1e-30))
        mei.p = ray(t)
        mei.t = t
        mei.wi = -ray.d
        mei.sh_frame = mi.Frame3f(mei.wi)
        mei.medium = mi.MediumPtr(med)
        phase = med.phase_function()
        pctx = mi.PhaseFunctionContext(sampler)
        result = dr.zeros(mi.Spectrum)
        if self.mode == "point":
            ds, em_w = scene.sample_emitter_direction(mei, sampler.next_2d(alive), False, alive)
            M, _ = phase.eval_pdf(pctx, mei, ds.d, alive)
            val = thr @ M @ scale(em_w, dr.exp(-sig_t * ds.dist))
            result = dr.select(alive & (ds.pdf > 0), val, result)
            return result, mi.Bool(True), []
        # 3. rig: a direction from the phase function, then out through the walls
        # the direction from a mixture (one-sample MIS, Veach 1997 sect. 9.2.4): the phase function,
        # uniform on the sphere, and a cone about +y (the panel seen through the top wall); weight
        # M / p_mix, so light at 90 deg from the forward-peaked Mie lobe is found often enough
        wo_ph, _, _ = phase.sample(pctx, mei, sampler.next_1d(alive), sampler.next_2d(alive), alive)
        u = sampler.next_2d(alive)
        wo_un = mi.warp.square_to_uniform_sphere(u)
        c = mi.warp.square_to_uniform_cone(u, self.cos_cone)
        wo_cn = mi.Vector3f(c.x, c.z, -c.y)          # the cone's axis +z turned to +y
        pick = sampler.next_1d(alive)
        wo = dr.select(pick < self.mix[0], wo_ph, dr.select(pick < self.mix[0] + self.mix[1], wo_un, wo_cn))
        M, p_ph = phase.eval_pdf(pctx, mei, wo, alive)
        p_mix = (self.mix[0] * p_ph + self.mix[1] * dr.inv_four_pi
                 + self.mix[2] * dr.select(wo.y >= self.cos_cone, 1.0 / (2.0 * dr.pi * (1.0 - self.cos_cone)), 0.0))
        thr = thr @ scale(M, dr.select(p_mix > 0, 1.0 / p_mix, 0.0))
        ray = mei.spawn_ray(wo)
        in_water = mi.Bool(True)
        env = scene.environment()
        for _ in range(self.max_segments):
            si = scene.ray_intersect(ray, alive)
            valid = si.is_valid()
            thr = dr.select(alive & in_water & valid, scale(thr, dr.exp(-sig_t * si.t)), thr)
            miss = alive & ~valid
            if env is not None:
                result = dr.select(miss, result + thr @ env.eval(si, miss), result)
            if "ceiling" in sh:
                on_c = alive & valid & (si.shape == sh["ceiling"])
                result = dr.select(on_c, result + thr @ si.emitter(scene).eval(si, on_c), result)
            else:
                on_c = mi.Bool(False)
            if "backdrop" in sh and self.table is not None:
                on_b = alive & valid & (si.shape == sh["backdrop"])
                result = dr.select(on_b, result + thr @ mi.depolarizer(mi.UnpolarizedSpectrum(self._backdrop(si.p))),
                                   result)
            iface = alive & valid & ((si.shape == sh["glass"]) | (si.shape == water))
            alive = iface | on_c
            bsdf = si.bsdf(ray)
            bs, w = bsdf.sample(ctx, si, sampler.next_1d(iface), sampler.next_2d(iface), iface)
            d_new = dr.select(iface, si.to_world(bs.wo), ray.d)
            thr = dr.select(iface, thr @ si.to_world_mueller(w, -bs.wo, si.wi), thr)
            in_water = iface & (si.shape == water) & (dr.dot(d_new, si.n) < 0)
            ray = si.spawn_ray(d_new)
            dr.eval(thr, ray, alive, in_water, result)
            if not dr.any(alive):
                break
        return result, mi.Bool(True), []

    def aov_names(self):
        return []

    def to_string(self):
        return f"SingleScatter[mode={self.mode}]"

