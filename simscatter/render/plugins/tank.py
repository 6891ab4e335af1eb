"""``simscatter_tank``'s Mitsuba classes: the integrator (:class:`TankIntegrator`), its connection
through the walls (:class:`WallConnection`) and its two accumulators, one dose or a dose series. The
method, its sources and the variant-free mathematics (the layer solve, the Jacobian, Russian
roulette, the dose mix) are in :mod:`simscatter.render.tank`."""
from __future__ import annotations

from typing import NamedTuple

import drjit as dr
import mitsuba as mi

from ..tank import (
    NEWTON_STEPS,
    PLUGIN,
    IDS,
    RR_CAP_DEPTH,
    SAME_WALL_COS,
    UINT32_SCALE,
    WALL_EXIT_OFFSET_M,
    WALL_FLOOR,
    WALLS,
    Connection,
    WallGeometry,
    _axis_vec,
    _col0,
    _matvec,
    _mean4,
    _scale,
    _sum4,
    DOSE_MIXTURES,
    HERO_DOSE_PROFILES,
    dose_mix,
    hero_dose_probs,
    layer_jacobian,
    pick_dose,
    rr_survival,
    solve_layers,
)

VARIANT = mi.variant()


class WallConnection:
    """The refracted connection from a point in the water to a point outside the tank through
    one planar wall (module docstring), for the indices of refraction it was made with."""

    def __init__(self, n_w: float, n_g: float, n_a: float):
        self.n_w, self.n_g, self.n_a = float(n_w), float(n_g), float(n_a)

    @staticmethod
    def g(geo, n_Y):
        """d omega / dA_Y of a connection: the layers' jacobian times cos(theta_Y) / cos(theta_a)."""
        return geo.jac * (-dr.dot(geo.d_a, n_Y)) / geo.cos_a

    def g_estimate(self, P, Y, n_Y, n, hi, ho):
        """d omega / dA_Y through wall n from a one-step solve (0 where it finds no path). The
        wall choice and both MIS weights use this one function of (P, wall, Y)."""
        geo = self.wall_geometry(P, Y, n, hi, ho, steps=1, check=False)
        g = self.g(geo, n_Y)
        return dr.select(geo.ok & (g > 0), g, 0.0)

    def wall_probs(self, P, Y, n_Y, hi, ho):
        """Probabilities of the walls a connection P -> Y is tried through, and their one-step
        estimates: proportional to the estimate, plus 2% of the largest for every wall whose
        outer half-space holds Y (the only ones that can carry a connection). A deterministic
        function of (P, Y), positive wherever a connection can exist, so the choice is unbiased
        however rough the estimate."""
        est = [self.g_estimate(P, Y, n_Y, _axis_vec(mi, axis, sign), hi, ho) for axis, sign in WALLS]
        cand = [sign * Y[axis] > ho[axis] for axis, sign in WALLS]
        g_max = dr.maximum(dr.maximum(dr.maximum(est[0], est[1]), dr.maximum(est[2], est[3])), est[4])
        floor = dr.maximum(WALL_FLOOR * g_max, 1e-6)
        w = [e + dr.select(c, floor, 0.0) for e, c in zip(est, cand)]
        total = w[0] + w[1] + w[2] + w[3] + w[4]
        return [x / dr.maximum(total, 1e-30) for x in w], est

    @staticmethod
    def mis_pdf(g_est):
        """The connection's solid-angle density / p_A as the MIS weights see it, from the one-step
        estimate: the weights of the connection and of path sampling are the same function of
        the path, so they sum to 1 whatever its error (the connection's own estimate divides by
        its exact density); no one-step path gives 1e20, the whole weight to the connection."""
        return dr.select(g_est > 0, dr.rcp(dr.maximum(g_est, 1e-20)), 1e20)

    def wall_geometry(self, P, Y, n, hi, ho, steps=NEWTON_STEPS, check=True):
        """The refracted connection P -> Y through the wall with outward normal n (one of
        +-x, +y, +-z per lane): a :class:`WallGeometry` (validity, d omega / dA_perp (module
        docstring), the directions in water, glass and air, the face points and the cosines)."""
        hi_v, ho_v = mi.Vector3f(*hi), mi.Vector3f(*ho)
        an = dr.abs(n)
        h_w = dr.dot(an, hi_v) - dr.dot(n, P)
        h_g = dr.dot(an, ho_v - hi_v)
        h_a = dr.dot(n, Y) - dr.dot(an, ho_v)
        D = (Y - P) - dr.dot(Y - P, n) * n
        rho = dr.norm(D)
        u = dr.select(rho > 1e-9, D / dr.maximum(rho, 1e-30), dr.cross(n, mi.Vector3f(an.y, an.z, an.x)))
        ok = (h_a > 1e-6) & (h_w >= 0.0)
        h_w, h_a = dr.maximum(h_w, 0.0), dr.maximum(h_a, 1e-6)
        s, conv = solve_layers(dr, h_w, h_g, h_a, rho, self.n_w, self.n_g, self.n_a, steps)
        if check:
            ok &= conv
        jac, cos_w, cos_a = layer_jacobian(dr, s, h_w, h_g, h_a, self.n_w, self.n_g, self.n_a)
        # within 0.06 deg of grazing in air single precision cannot resolve the path (and it
        # carries nothing): no connection there, for the connection and its MIS weight alike
        ok &= cos_a > 1e-3
        cos_a = dr.maximum(cos_a, 1e-3)
        sin_g = s / self.n_g
        cos_g = dr.safe_sqrt(1.0 - sin_g * sin_g)
        q1 = P + h_w * n + (h_w * (s / self.n_w) / cos_w) * u
        inside = dr.abs(q1 - dr.dot(q1, n) * n)   # in-plane coordinates of the inner-face point
        ok &= (inside.x <= hi[0]) & (inside.y <= hi[1]) & (inside.z <= hi[2])
        q2 = q1 + h_g * n + (h_g * sin_g / cos_g) * u
        return WallGeometry(ok, jac, s, u, cos_w, cos_g, cos_a, h_w, q1, q2,
                            (s / self.n_w) * u + cos_w * n, (s / self.n_a) * u + cos_a * n)

    def chain(self, geo, n, wavelengths):
        """The two interfaces' transmitted lobes applied to unpolarized light, as Stokes vector
        in the basis of the light arriving at P (direction -d_w). Both interfaces share the
        plane of incidence, so Mitsuba's Fresnel transmission matrices (``mueller.
        specular_transmission``, s axis perpendicular to that plane, as the dielectric BSDF
        uses them) multiply in one basis; the radiance's (n_w / n_a)^2 factor is the one the
        dielectric BSDF applies on the two transmissions. One rotation to the world basis."""
        one = mi.UnpolarizedSpectrum(1.0)
        T1 = mi.mueller.specular_transmission(one * geo.cos_g, one * (self.n_w / self.n_g))
        T2 = mi.mueller.specular_transmission(one * geo.cos_a, one * (self.n_g / self.n_a))
        v = _matvec(T1, _col0(T2))
        k = (self.n_w / self.n_a) ** 2
        fwd = -geo.d_w
        s_axis = dr.normalize(dr.cross(n, fwd))
        s_axis = dr.select(dr.norm(dr.cross(n, fwd)) > 1e-7, s_axis, mi.mueller.stokes_basis(fwd))
        R = mi.mueller.rotate_stokes_basis(fwd, s_axis, mi.mueller.stokes_basis(fwd))
        return [(R[i, 0] * v[0] + R[i, 1] * v[1]) * k for i in range(4)]

    def connect(self, scene, tank, P, spawn_p, Y, n_Y, wavelengths, hi, ho, u_wall, active):
        """The refracted connection from P (in water) to Y through one wall: a :class:`Connection`."""
        probs, est = self.wall_probs(P, Y, n_Y, hi, ho)
        n, p_w, g_est, acc = mi.Vector3f(_axis_vec(mi, *WALLS[0])), probs[0], est[0], probs[0]
        for (axis, sign), pk, ek in zip(WALLS[1:], probs[1:], est[1:]):
            take = (u_wall >= acc) & (pk > 0)
            n = dr.select(take, _axis_vec(mi, axis, sign), n)
            p_w = dr.select(take, pk, p_w)
            g_est = dr.select(take, ek, g_est)
            acc = acc + pk
        geo = self.wall_geometry(P, Y, n, hi, ho)
        g = self.g(geo, n_Y)
        active = active & geo.ok & (g > 0) & (p_w > 0)
        # occlusion: P -> Q1 in water (the object), Q2 -> Y in air (the backdrop): the first
        # shapes met must be the water's boundary and the panel (no epsilon on the distance)
        d_w = geo.d_w
        hit1 = scene.ray_intersect_preliminary(mi.Ray3f(spawn_p(d_w), d_w), active)
        vis = active & hit1.is_valid() & (hit1.shape == mi.ShapePtr(tank["water"]))
        hit2 = scene.ray_intersect_preliminary(mi.Ray3f(geo.q2 + n * WALL_EXIT_OFFSET_M, geo.d_a), vis)
        vis &= hit2.is_valid() & (hit2.shape == mi.ShapePtr(tank["ceiling"]))
        chain = self.chain(geo, n, wavelengths)
        pdf = dr.select(active, p_w / g, 0.0)
        return Connection(d_w, geo.d_a, pdf, self.mis_pdf(g_est), geo.h_w / geo.cos_w, chain, vis)

    @staticmethod
    def connect_air(scene, ceiling, si, P, Y, n_Y, active):
        """From a vertex in air (the backdrop) to Y: a straight shadow ray whose first hit must
        be the panel, as a :class:`Connection` (no water, an unpolarized chain, the exact
        density for both weights)."""
        to_y = Y - P
        dist = dr.norm(to_y)
        d = to_y / dist
        cos_y = -dr.dot(d, n_Y)
        active = active & (cos_y > 0)
        hit = scene.ray_intersect_preliminary(si.spawn_ray(d), active)
        vis = active & hit.is_valid() & (hit.shape == mi.ShapePtr(ceiling))
        pdf = dr.square(dist) * dr.rcp(dr.maximum(cos_y, 1e-12))
        one, zero = mi.Float(1.0), mi.Float(0.0)
        return Connection(d, d, pdf, pdf, zero, [one, zero, zero, zero], vis)


class TankIntegrator(mi.SamplingIntegrator):
    """``simscatter_tank``: polarized volumetric path tracing with spectral MIS and next-event
    estimation through the tank walls (:mod:`simscatter.render.tank` says how and why).

    .. list-table:: parameters
       :header-rows: 1

       * - parameter
         - default
         - meaning
       * - ``max_depth``
         - -1
         - scattering and interface events per path (the connection's two interfaces included); -1 = unlimited
       * - ``rr_depth``
         - 5
         - events before Russian roulette starts
       * - ``rr_cap_depth``
         - :data:`RR_CAP_DEPTH`
         - events after which the survival probability is capped at 0.95
       * - ``water_ior``, ``glass_ior``, ``air_ior``
         - 1.333, 1.5, 1.000277
         - the layers' indices of refraction (the connection through a wall)
       * - ``wall_nee``, ``spectral_mis``
         - true, true
         - the two techniques; off only for the integrator benchmark's ablations (Python switches: no
           branch in the kernel)
       * - ``dose_count``
         - 0
         - > 0: a dose series in one pass (rendered through ``simscatter_sensor``'s ``sample_doses``)
       * - ``dose_wavelength_min_nm``, ``dose_wavelength_step_nm``, ``dose_wavelength_count``
         - 
         - the regular wavelength grid [nm] of the doses' tables
       * - ``dose_sigma_t_per_m``, ``dose_albedo``
         - 
         - per dose the water's sigma_t [1/m] and albedo on that grid, dose-major, comma-separated
           (:func:`simscatter.render.tank.dose_props`)
       * - ``dose_mixture``
         - regions
         - a series' hero dose: ``regions`` (:data:`simscatter.render.tank.HERO_DOSE_PROFILES`, by
           what the path meets first in the water) or ``uniform`` (1 / N each)
    """

    def __init__(self, props):
        mi.SamplingIntegrator.__init__(self, props)
        self.max_depth = int(props.get("max_depth", -1))
        self.rr_depth = int(props.get("rr_depth", 5))
        self.rr_cap_depth = int(props.get("rr_cap_depth", RR_CAP_DEPTH))
        self.n_w = float(props.get("water_ior", 1.333))
        self.n_g = float(props.get("glass_ior", 1.5))
        self.n_a = float(props.get("air_ior", 1.000277))
        # switches for tests and benchmarks; both on is the integrator
        self.wall_nee = bool(props.get("wall_nee", True))
        self.spectral_mis = bool(props.get("spectral_mis", True))
        self.conn = WallConnection(self.n_w, self.n_g, self.n_a)
        # a dose series in one pass (dose_props): the water's sigma_t and albedo per dose on a
        # regular wavelength grid, as device arrays (never literals in the kernel)
        self.n_doses = int(props.get("dose_count", 0))
        if self.n_doses:
            self.dose_grid = (float(props["dose_wavelength_min_nm"]), float(props["dose_wavelength_step_nm"]),
                              int(props["dose_wavelength_count"]))
            n_grid = self.dose_grid[2]
            vals = {}
            for key in ("dose_sigma_t_per_m", "dose_albedo"):
                vals[key] = [float(v) for v in str(props[key]).split(",")]
                if len(vals[key]) != self.n_doses * n_grid:
                    raise ValueError(f"{PLUGIN}: {key} needs dose_count x dose_wavelength_count values")
            self.dose_sigma_t, self.dose_albedo = (mi.Float(v) for v in vals.values())
            # the hero dose's probabilities per dose, by the doses' ranks in concentration
            # (their sigma_t summed over the grid)
            sig = vals["dose_sigma_t_per_m"]
            total = [sum(sig[d * n_grid:(d + 1) * n_grid]) for d in range(self.n_doses)]
            order = sorted(range(self.n_doses), key=lambda d: total[d])
            ranks = [order.index(d) for d in range(self.n_doses)]
            self.hero_q = {k: hero_dose_probs(ranks, v) for k, v in HERO_DOSE_PROFILES.items()}
            if not self.spectral_mis:
                raise ValueError(f"{PLUGIN}: a dose series needs spectral_mis")
        self.dose_mixture = str(props.get("dose_mixture", "regions"))
        if self.dose_mixture not in DOSE_MIXTURES:
            raise ValueError(f"{PLUGIN}: dose_mixture must be one of {', '.join(DOSE_MIXTURES)}, "
                             f"got {self.dose_mixture!r}")
        if self.max_depth < -1 or self.max_depth == 0:
            raise ValueError(f"{PLUGIN}: max_depth must be -1 (unlimited) or >= 1")
        if self.rr_cap_depth < 0:
            raise ValueError(f"{PLUGIN}: rr_cap_depth must be >= 0")

    # -- the scene's tank -----------------------------------------------------------------
    def _tank(self, scene):
        found = {}
        for s in scene.shapes():
            for k, v in IDS.items():
                if s.id() == v:
                    found[k] = s
        for k in ("glass", "water"):
            if k not in found:
                raise ValueError(f"{PLUGIN}: the scene has no shape '{IDS[k]}' (render/scene.py builds it)")
        for em in scene.emitters():
            if mi.has_flag(em.flags(), mi.EmitterFlags.Delta):
                raise ValueError(f"{PLUGIN}: a point, spot or directional light ({em}) can only be reached by "
                                 "next-event estimation, which this integrator does for the ceiling panel only; "
                                 "render such scenes with volpath")
        return found

    def _dose_coefficients(self, wl):
        """Per dose of the series: (log sigma_s, sigma_s, log sigma_t, sigma_t) at the path's
        wavelengths [1/m], linearly interpolated as Mitsuba's regular spectra are (sigma_s =
        albedo x sigma_t, as the homogeneous medium computes it)."""
        lo, step, count = self.dose_grid
        x = dr.clip((wl - lo) / step, 0.0, count - 1.0)
        i = mi.UnpolarizedSpectrum(dr.minimum(dr.floor(x), count - 2.0))
        f = x - i
        out = []
        for d in range(self.n_doses):
            vals = []
            for table in (self.dose_sigma_t, self.dose_albedo):
                a, b = mi.UnpolarizedSpectrum(0.0), mi.UnpolarizedSpectrum(0.0)
                for k in range(4):
                    idx = mi.UInt32(i[k]) + d * count
                    a[k] = dr.gather(mi.Float, table, idx)
                    b[k] = dr.gather(mi.Float, table, idx + 1)
                vals.append(a * (1.0 - f) + b * f)
            st = dr.maximum(vals[0], 1e-12)
            ss = vals[1] * vals[0]
            out.append((dr.log(ss), ss, dr.log(st), st))
        return out

    def sample(self, scene, sampler, ray_, medium=None, active=True):
        if self.n_doses:
            raise RuntimeError(f"{PLUGIN}: a dose series renders through simscatter_sensor (sample_doses)")
        return self._trace(scene, sampler, ray_, active, None)

    def sample_doses(self, scene, sampler, ray_, resp_w, active=True):
        """Every dose of the series from one set of paths: per dose the four Stokes components,
        each the sum over the path's wavelengths of ``resp_w`` [k] (the sensor's response weight)
        times the dose's spectral Stokes value, in the frame of the camera ray."""
        return self._trace(scene, sampler, ray_, active, resp_w)

    @dr.syntax
    def _trace(self, scene, sampler, ray_, active, resp_w):
        """One path per lane, as a loop of named steps: free flight (:meth:`_free_flight`), the
        emitters the path hits (:meth:`_emitted`), the connection to the ceiling panel
        (:meth:`_connect`), direction sampling (:meth:`_sample_direction`), the chain of interfaces
        since the last vertex (:meth:`_chain`) and Russian roulette. Contributions go to one
        accumulator: a single dose (:class:`_OneDose`) or a dose series (:class:`_DoseSeries`)."""
        import drjit as dr      # dr.syntax recompiles this method without the closure
        import mitsuba as mi
        UnpolSpec = mi.UnpolarizedSpectrum
        rig = self._rig(scene)
        phase = rig.medium.phase_function()

        ray = mi.Ray3f(ray_)
        wl = ray.wavelengths
        mei0 = dr.zeros(mi.MediumInteraction3f)
        mei0.wavelengths = wl
        coeffs = rig.medium.get_scattering_coefficients(mei0, True)
        sig_s, sig_t = coeffs[0], coeffs[2]
        sig_t0 = dr.maximum(sig_t[0], 1e-12)
        acc = _DoseSeries(self, self._dose_coefficients(wl), resp_w) if resp_w is not None else _OneDose(self)

        # The path's own generator, seeded from the sampler: Mitsuba's stratified and
        # low-discrepancy samplers keep their dimension counter outside the symbolic loop, so
        # inside it every bounce would reuse the first bounce's strata (correlated, biased).
        # The sensor's pixel, lens and wavelength samples keep the sampler's stratification.
        seed_hi = mi.UInt64(mi.UInt32(sampler.next_1d() * UINT32_SCALE))
        seed_lo = mi.UInt64(mi.UInt32(sampler.next_1d() * UINT32_SCALE))
        rng = mi.PCG32(dr.width(ray.o.x), (seed_hi << 32) | seed_lo, dr.arange(mi.UInt64, dr.width(ray.o.x)))
        u_hero, sig_t0 = acc.hero_sigma_t(sampler, sig_t0)
        chosen = mi.Bool(False)               # the hero dose is drawn (at the first flight in the water)
        obj = mi.Bool(False)                  # ... by the object's probabilities (else the backdrop's)
        T = mi.Spectrum(1.0)                  # Mueller throughput f / p_hero
        r_u = UnpolSpec(1.0)                  # p_k / p_hero of the path so far
        r_l = UnpolSpec(0.0)                  # (p_k of the prefix) / p_hero, per unit connection pdf
        L = acc.zero()                        # the Stokes contributions (per dose for a series)
        active = mi.Bool(active)
        in_water = mi.Bool(False)
        depth = mi.UInt32(0)
        eta = mi.Float(1.0)
        has_vertex = mi.Bool(False)           # a non-delta vertex (medium or rough surface) exists
        vert_p = mi.Point3f(0.0)
        vert_water = mi.Bool(False)
        chain_n = mi.UInt32(0)                # interfaces crossed since the vertex
        chain_ok = mi.Bool(False)
        chain_normal = mi.Vector3f(0.0)
        max_depth = self.max_depth if self.max_depth > 0 else 2**31 - 1
        # a dose series: the free-flight factors live in (n_sc, len_w), not in T and r_u
        n_sc = mi.Float(0.0)                  # medium scattering events so far
        len_w = mi.Float(0.0)                 # path length in the water so far [m]
        vert_len = mi.Float(0.0)              # len_w at the last vertex

        while dr.hint(active, label="simscatter_tank", max_iterations=-1):
            si = scene.ray_intersect(ray, active)
            chosen, obj, sig_t0 = acc.hero_dose(si, rig, in_water & active, chosen, obj, sig_t0, u_hero)
            t, scatter, surf, flight, d_fl, tr, tr0, ratio, w_fl = self._free_flight(si, rng, active, in_water,
                                                                                    sig_t0, sig_s, sig_t)
            T, r_u, r_l, n_sc, len_w = acc.flight(T, r_u, r_l, n_sc, len_w, scatter, flight, d_fl, tr0, ratio, w_fl)

            has_e, Le, denom, c_conn = self._emitted(scene, rig, si, ray, surf, r_u, r_l, has_vertex, chain_ok,
                                                     vert_water, chain_n, vert_p, chain_normal)
            L = acc.emission(L, T, Le, has_e, denom, c_conn, r_u, n_sc, len_w, vert_len, obj)

            surf &= si.is_valid()
            bsdf = si.bsdf(ray)
            smooth = surf & mi.has_flag(bsdf.flags(), mi.BSDFFlags.Smooth)
            vertex = scatter | smooth
            depth = dr.select(scatter, depth + 1, depth)
            mei = dr.zeros(mi.MediumInteraction3f)
            mei.t = t
            mei.p = ray(t)
            mei.wi = -ray.d
            mei.sh_frame = mi.Frame3f(mei.wi)
            mei.wavelengths = wl
            mei.time = ray.time
            mei.medium = mi.MediumPtr(rig.medium)
            pctx = mi.PhaseFunctionContext(sampler)
            ctx = mi.BSDFContext()
            P = dr.select(scatter, mei.p, si.p)
            if rig.use_nee:
                L = self._connect(scene, rig, acc, L, rng, ray, si, mei, bsdf, phase, pctx, ctx, P, T, r_u, n_sc,
                                  len_w, sig_t, wl, scatter, smooth, vertex, in_water, depth, max_depth, obj)

            T, r_u, r_l, bs, wo_b, wo_p, ok_p = self._sample_direction(rng, si, mei, bsdf, phase, pctx, ctx, T, r_u,
                                                                       r_l, scatter, surf, vertex)
            null = surf & mi.has_flag(bs.sampled_type, mi.BSDFFlags.Null)
            delta = surf & ~null & mi.has_flag(bs.sampled_type, mi.BSDFFlags.Delta)
            depth = dr.select(surf & ~null, depth + 1, depth)
            eta = dr.select(surf, eta * bs.eta, eta)
            chain_ok, chain_normal, chain_n = self._chain(rig, si, bs, wo_b, null, delta, vertex, vert_water,
                                                          chain_ok, chain_normal, chain_n)
            vert_p = dr.select(vertex, P, vert_p)
            vert_len = dr.select(vertex, len_w, vert_len)
            vert_water = dr.select(vertex, in_water, vert_water)
            has_vertex |= vertex
            # the medium the path is in after a water-cube interface
            on_water = surf & (si.shape == mi.ShapePtr(rig.water))
            in_water = dr.select(on_water, dr.dot(wo_b, si.n) < 0, in_water)

            ray = dr.select(scatter, mei.spawn_ray(wo_p), si.spawn_ray(wo_b))
            active = (ok_p | (surf & (bs.pdf > 0))) & (depth < max_depth)
            active &= dr.any(T[0, 0] != 0)          # a black surface ends the path
            # Russian roulette on the MIS-weighted throughput, as volpath does (with eta^2)
            rr = active & (depth > self.rr_depth)
            q = rr_survival(dr, acc.throughput(T, r_u, n_sc, len_w, rr, obj) * dr.square(eta), depth,
                            self.rr_cap_depth)
            active &= ~rr | (rng.next_float32() < q)
            T = dr.select(rr, T * dr.rcp(q), T)
        return acc.result(L)

    def _rig(self, scene) -> "_Rig":
        """The scene's tank as the path needs it (Python values: read once per trace)."""
        tank = self._tank(scene)
        water, glass, ceiling = tank["water"], tank["glass"], tank.get("ceiling")
        panel = ceiling.emitter() if ceiling is not None else None
        bw, bg = water.bbox(), glass.bbox()
        return _Rig(tank, water, glass, ceiling, panel, self.wall_nee and panel is not None,
                    1.0 / ceiling.surface_area() if ceiling is not None else 0.0,
                    [0.5 * (bw.max[a] - bw.min[a]) for a in range(3)], [0.5 * (bg.max[a] - bg.min[a]) for a in range(3)],
                    water.interior_medium())

    def _free_flight(self, si, rng, active, in_water, sig_t0, sig_s, sig_t):
        """A free flight in the water at the hero wavelength's sigma_t (to the next surface outside
        it): (t, scatter, surf, flight, d_fl, tr, tr0, ratio, w_fl), the spectral MIS ratios
        p_k / p_hero and the Mueller weight f / p_hero of the flight per wavelength."""
        u_t = rng.next_float32()
        t = -dr.log(1.0 - u_t) / sig_t0
        scatter = active & in_water & (t < si.t)
        surf = active & ~scatter
        flight = active & in_water
        d_fl = dr.select(scatter, t, si.t)
        tr = dr.exp(-sig_t * d_fl)
        tr0 = tr[0]
        ratio = dr.select(scatter, sig_t * tr / (sig_t0 * tr0), tr / tr0)
        w_fl = dr.select(scatter, sig_s * tr / (sig_t0 * tr0), ratio)
        if not self.spectral_mis:   # volpath's weights: f / p_hero, no ratios
            ratio = mi.UnpolarizedSpectrum(1.0)
        return t, scatter, surf, flight, d_fl, tr, tr0, ratio, w_fl

    def _emitted(self, scene, rig, si, ray, surf, r_u, r_l, has_vertex, chain_ok, vert_water, chain_n, vert_p,
                 chain_normal):
        """The emitters the path hits (surfaces, the environment on a miss): (has_e, Le, denom,
        c_conn), the MIS denominator's path-sampling part and, for the panel reached through the
        connection's chain, its connection part."""
        emitter = si.emitter(scene, surf)
        has_e = surf & (emitter != None)  # noqa: E711 (a Dr.Jit pointer comparison)
        Le = emitter.eval(si, has_e)
        mis_ok = has_e & has_vertex & chain_ok
        if rig.panel is not None:
            on_panel = mis_ok & (si.shape == mi.ShapePtr(rig.ceiling))
            wall_path = on_panel & vert_water & (chain_n == 2)
            air_path = on_panel & ~vert_water & (chain_n == 0)
            cos_y = -dr.dot(ray.d, si.n)
            p_conn = dr.select(wall_path, self.conn.mis_pdf(self.conn.g_estimate(vert_p, si.p, si.n, chain_normal,
                                                                                 rig.hi, rig.ho)),
                               dr.square(si.t) * dr.rcp(dr.maximum(cos_y, 1e-12))) * rig.p_area
            use_mis = (wall_path | air_path) & (cos_y > 0) & rig.use_nee
            denom = dr.select(use_mis, r_u + r_l * p_conn, r_u)
            c_conn = dr.select(use_mis, r_l * p_conn, 0.0)
        else:
            denom = r_u
            c_conn = mi.UnpolarizedSpectrum(0.0)
        return has_e, Le, denom, c_conn

    @dr.syntax
    def _connect(self, scene, rig, acc, L, rng, ray, si, mei, bsdf, phase, pctx, ctx, P, T, r_u, n_sc, len_w, sig_t,
                 wl, scatter, smooth, vertex, in_water, depth, max_depth, obj):
        """Next-event estimation to the ceiling panel from a vertex: through a wall from the water
        (:meth:`WallConnection.connect`), a straight shadow ray from air; returns ``L`` with it."""
        import drjit as dr      # dr.syntax recompiles this method without the closure
        import mitsuba as mi
        conn = self.conn
        nee = vertex & (depth + 3 <= max_depth)

        def spawn_p(d):
            return dr.select(scatter, mei.p, si.spawn_ray(d).o)

        # drawn before the symbolic branch: every lane's generator advances alike (docs/experiments.md)
        u_y = mi.Point2f(rng.next_float32(), rng.next_float32())
        u_wall = rng.next_float32()
        if nee:   # symbolic: packets with no vertex skip the connection
            ps = rig.ceiling.sample_position(ray.time, u_y, nee)
            cw = conn.connect(scene, rig.tank, P, spawn_p, ps.p, ps.n, wl, rig.hi, rig.ho, u_wall, nee & in_water)
            ca = conn.connect_air(scene, rig.ceiling, si, P, ps.p, ps.n, nee & ~in_water)
            wo = dr.select(in_water, cw.d_out, ca.d_out)
            d_arrive = dr.select(in_water, cw.d_arrive, ca.d_arrive)
            pdf_c = dr.select(in_water, cw.pdf, ca.pdf) * rig.p_area
            pdf_m = dr.select(in_water, cw.pdf_mis, ca.pdf_mis) * rig.p_area      # for the MIS weight
            vis = dr.select(in_water, cw.visible, ca.visible)
            chain = [dr.select(in_water, cw.chain[i], ca.chain[i]) for i in range(4)]
            dist_w = cw.water_m
            tr_c = dr.select(in_water, dr.exp(-sig_t * dist_w), 1.0)
            # the light leaving Y along -d_arrive
            si_y = mi.SurfaceInteraction3f(ps, wl)
            si_y.wi = si_y.to_local(-d_arrive)
            Le_y = rig.panel.eval(si_y, vis)
            # the vertex's Mueller matrix and direction densities per wavelength
            M_ph, pdf_ph = phase.eval_pdf(pctx, mei, wo, vis & scatter)
            wo_l = si.to_local(wo)
            f_s, p_s = bsdf.eval_pdf(ctx, si, wo_l, vis & smooth)
            f_s = si.to_world_mueller(f_s, -wo_l, si.wi)
            f_v = dr.select(scatter, M_ph, f_s)
            p_dir = dr.select(scatter, M_ph[0, 0], mi.UnpolarizedSpectrum(p_s))
            v = _matvec(T, _matvec(f_v, chain))
            L = acc.connection(L, v, Le_y, vis, pdf_c, pdf_m, p_dir, tr_c, r_u, n_sc, len_w, in_water, dist_w,
                               obj)
        return L

    def _sample_direction(self, rng, si, mei, bsdf, phase, pctx, ctx, T, r_u, r_l, scatter, surf, vertex):
        """The next direction: the phase function in the medium, the BSDF on surfaces, with the
        per-wavelength densities of spectral MIS: (T, r_u, r_l, bs, wo_b, wo_p, ok_p)."""
        wo_p, w_p, pdf_p = phase.sample(pctx, mei, rng.next_float32(), mi.Point2f(rng.next_float32(), rng.next_float32()), scatter)
        bs, w_b = bsdf.sample(ctx, si, rng.next_float32(), mi.Point2f(rng.next_float32(), rng.next_float32()), surf)
        w_b = si.to_world_mueller(w_b, -bs.wo, si.wi)
        wo_b = si.to_world(bs.wo)
        ok_p = scatter & (pdf_p > 0)
        # per-wavelength direction densities: s11(lambda_k) for the phase function
        p_k = dr.select(scatter, w_p[0, 0] * pdf_p, mi.UnpolarizedSpectrum(bs.pdf))
        if not self.spectral_mis:
            p_k = mi.UnpolarizedSpectrum(dr.select(scatter, pdf_p, bs.pdf))
        p0 = dr.select(scatter, pdf_p, bs.pdf)
        T = dr.select(scatter | surf, T @ dr.select(scatter, w_p, w_b), T)
        ok_dir = p0 > 0                       # False for NaN too
        r_l = dr.select(vertex & ok_dir, r_u / p0, r_l)
        r_u = dr.select(scatter & ok_dir, r_u * p_k / p0, r_u)
        return T, r_u, r_l, bs, wo_b, wo_p, ok_p

    @staticmethod
    def _chain(rig, si, bs, wo_b, null, delta, vertex, vert_water, chain_ok, chain_normal, chain_n):
        """The chain of interfaces since the last vertex, which decides whether the panel, reached
        through it, is weighted against the connection: (chain_ok, chain_normal, chain_n)."""
        out_w = dr.dot(wo_b, si.n) > 0
        transmit = mi.has_flag(bs.sampled_type, mi.BSDFFlags.DeltaTransmission)
        first = chain_n == 0
        step_ok = transmit & out_w & vert_water & dr.select(
            first, si.shape == mi.ShapePtr(rig.water),
            (si.shape == mi.ShapePtr(rig.glass)) & (dr.dot(si.n, chain_normal) > SAME_WALL_COS))
        chain_ok = dr.select(delta, chain_ok & step_ok, chain_ok)
        chain_normal = dr.select(delta & first, si.n, chain_normal)
        chain_n = dr.select(delta, chain_n + 1, chain_n)
        chain_ok = dr.select(null, False, chain_ok)   # past the panel: nothing to weight
        chain_ok = dr.select(vertex, True, chain_ok)
        chain_n = dr.select(vertex, 0, chain_n)
        return chain_ok, chain_normal, chain_n

    def aov_names(self):
        return []

    def to_string(self):
        return f"TankIntegrator[max_depth={self.max_depth}, wall_nee={self.wall_nee}, doses={self.n_doses}]"


class _Rig(NamedTuple):
    """The scene's tank as a path reads it: its shapes, the panel, its half sizes [m], the water."""
    tank: dict
    water: object
    glass: object
    ceiling: object
    panel: object         # the ceiling's emitter, or None
    use_nee: bool         # the connection to the panel is on (wall_nee and a panel)
    p_area: float         # 1 / the panel's area [1/m^2]
    hi: list              # the water box's half sizes
    ho: list              # the glass box's half sizes
    medium: object


class _OneDose:
    """The accumulator of a single dose: the free flights' factors in T and the MIS ratios, the
    Stokes contribution per wavelength (spectral MIS's balance heuristic over the wavelengths)."""

    def __init__(self, integrator):
        self.spectral_mis = integrator.spectral_mis

    @staticmethod
    def hero_sigma_t(sampler, sig_t0):
        return None, sig_t0

    @staticmethod
    def hero_dose(si, rig, in_water, chosen, obj, sig_t0, u_hero):
        return chosen, obj, sig_t0

    @staticmethod
    def zero():
        return [mi.UnpolarizedSpectrum(0.0) for _ in range(4)]

    @staticmethod
    def flight(T, r_u, r_l, n_sc, len_w, scatter, flight, d_fl, tr0, ratio, w_fl):
        T = dr.select(flight, _scale(T, w_fl), T)
        r_u = dr.select(flight, r_u * ratio, r_u)
        r_l = dr.select(flight & ~scatter, r_l / tr0, r_l)
        return T, r_u, r_l, n_sc, len_w

    @staticmethod
    def emission(L, T, Le, has_e, denom, c_conn, r_u, n_sc, len_w, vert_len, obj):
        w_e = dr.select(has_e, dr.rcp(_mean4(denom)), 0.0)
        e = [T[i, 0] * Le[0, 0] * w_e for i in range(4)]
        return [L[i] + e[i] for i in range(4)]

    def connection(self, L, v, Le_y, vis, pdf_c, pdf_m, p_dir, tr_c, r_u, n_sc, len_w, in_water, dist_w, obj):
        p_dir = p_dir * tr_c  # survival to the wall
        if not self.spectral_mis:
            p_dir = mi.UnpolarizedSpectrum(p_dir[0])
        den_c = _mean4(r_u * (pdf_m + p_dir))
        # (a black BSDF may report a NaN pdf: such lanes contribute nothing)
        w_c = dr.select(vis & (pdf_c > 0) & (den_c > 0), Le_y[0, 0] * tr_c * pdf_m / (pdf_c * den_c), 0.0)
        return [L[i] + v[i] * w_c for i in range(4)]

    @staticmethod
    def throughput(T, r_u, n_sc, len_w, rr, obj):
        """The MIS-weighted throughput Russian roulette plays on (before eta^2)."""
        return dr.max(mi.UnpolarizedSpectrum(T[0, 0])) / _mean4(r_u)

    @staticmethod
    def result(L):
        out = dr.zeros(mi.Spectrum)
        out[0, 0], out[1, 0], out[2, 0], out[3, 0] = L
        return out, mi.Bool(True), []


class _DoseSeries:
    """The accumulator of a dose series in one pass (docs/dose-series.md): the free flights' factors
    as the scattering count and the water length, every contribution weighted per dose by
    :func:`simscatter.render.tank.dose_mix` and summed over the wavelengths with the sensor's
    weights ``resp_w``; four Stokes values per dose."""

    def __init__(self, integrator, doses, resp_w):
        self.n_doses, self.doses, self.resp_w = integrator.n_doses, doses, resp_w
        self.regions = integrator.dose_mixture == "regions" and self.n_doses > 1
        self.q_obj, self.q_bd = integrator.hero_q["object"], integrator.hero_q["backdrop"]

    def hero_sigma_t(self, sampler, sig_t0):
        """(u, sigma_t): the hero dose's uniform sample, stratified over the pixel's samples as the
        hero wavelength is, and the hero wavelength's sigma_t at that dose, with which free flights
        are sampled. ``uniform``: the dose drawn now, each with 1 / N; ``regions``: at the path's
        first flight in the water (:meth:`hero_dose`). One dose: no sample (the sampler's
        dimensions as without)."""
        sig_t0 = self.doses[0][3][0]
        if self.n_doses == 1:
            return None, sig_t0
        u = sampler.next_1d()
        if not self.regions:
            hero = mi.UInt32(dr.minimum(u * self.n_doses, self.n_doses - 1))
            for d in range(1, self.n_doses):
                sig_t0 = dr.select(hero == d, self.doses[d][3][0], sig_t0)
        return u, sig_t0

    def hero_dose(self, si, rig, in_water, chosen, obj, sig_t0, u_hero):
        """At the path's first flight in the water, its hero dose: drawn with the object's
        probabilities if the surface ahead is the object's, else the backdrop's
        (:data:`simscatter.render.tank.HERO_DOSE_PROFILES`); free flights are then sampled with
        sigma_t of the hero wavelength at that dose. Before it the path has no length in the water,
        and every dose weighs it alike. Returns (chosen, obj, sig_t0)."""
        if not self.regions:
            return chosen, obj, sig_t0
        first = in_water & ~chosen
        obj = dr.select(first, si.is_valid() & (si.shape != mi.ShapePtr(rig.water)), obj)
        hero = pick_dose(dr, mi, u_hero, self.q(obj))
        s0 = self.doses[0][3][0]
        for d in range(1, self.n_doses):
            s0 = dr.select(hero == d, self.doses[d][3][0], s0)
        return chosen | first, obj, dr.select(first, s0, sig_t0)

    def q(self, obj):
        """The hero dose's probabilities of the path (per lane; None: 1 / N each)."""
        if not self.regions:
            return None
        return [dr.select(obj, a, b) for a, b in zip(self.q_obj, self.q_bd)]

    def zero(self):
        return [mi.Float(0.0) for _ in range(4 * self.n_doses)]

    @staticmethod
    def flight(T, r_u, r_l, n_sc, len_w, scatter, flight, d_fl, tr0, ratio, w_fl):
        n_sc = dr.select(scatter, n_sc + 1.0, n_sc)
        len_w = dr.select(flight, len_w + d_fl, len_w)
        return T, r_u, r_l, n_sc, len_w

    def emission(self, L, T, Le, has_e, denom, c_conn, r_u, n_sc, len_w, vert_len, obj):
        def hit(L, T, Le, r_u, c_conn, n_sc, len_w, vert_len, obj):
            W = dose_mix(dr, n_sc, len_w, self.doses, [(r_u, len_w), (c_conn, vert_len)], self.q(obj))
            e = [T[i, 0] * Le[0, 0] * self.resp_w for i in range(4)]
            return tuple(L[i] + _sum4(e[i % 4] * W[i // 4]) for i in range(len(L)))

        # symbolic: packets where no path meets an emitter skip the per-dose weights
        return list(dr.if_stmt(args=(tuple(L), T, Le, r_u, c_conn, n_sc, len_w, vert_len, obj), cond=has_e,
                               true_fn=hit, false_fn=lambda L, *_: L, label="simscatter_tank_emission"))

    def connection(self, L, v, Le_y, vis, pdf_c, pdf_m, p_dir, tr_c, r_u, n_sc, len_w, in_water, dist_w, obj):
        len_c = dr.select(in_water, dist_w, 0.0)
        W = dose_mix(dr, n_sc, len_w + len_c, self.doses, [(r_u * pdf_m, len_w), (r_u * p_dir, len_w + len_c)],
                     self.q(obj))
        ok_c = vis & (pdf_c > 0) & dr.all(dr.isfinite(p_dir))
        w_c = dr.select(ok_c, Le_y[0, 0] * pdf_m / pdf_c * self.resp_w, 0.0)
        return [L[i] + dr.select(ok_c, _sum4(v[i % 4] * w_c * W[i // 4]), 0.0) for i in range(len(L))]

    def throughput(self, T, r_u, n_sc, len_w, rr, obj):
        """The MIS-weighted throughput Russian roulette plays on (before eta^2), of the dose that
        weights the path most: a path a far dose depends on is not cut for the others (the
        mean over doses cut the ends' long paths: their noise 6% higher). Computed only in lanes
        that play (``rr``); 1 elsewhere."""
        def play(T, r_u, n_sc, len_w, obj):
            W = dose_mix(dr, n_sc, len_w, self.doses, [(r_u, len_w)], self.q(obj))
            w_max = W[0]
            for d in range(1, self.n_doses):
                w_max = dr.maximum(w_max, W[d])
            return dr.max(mi.UnpolarizedSpectrum(T[0, 0]) * w_max)

        return dr.if_stmt(args=(T, r_u, n_sc, len_w, obj), cond=rr, true_fn=play,
                          false_fn=lambda *_: mi.Float(1.0), label="simscatter_tank_roulette")

    def result(self, L):
        return [L[4 * d: 4 * d + 4] for d in range(self.n_doses)]
