"""``simscatter_tank``: the polarized volumetric path tracer every capture renders with.

It estimates the same light transport as Mitsuba's ``volpath`` (full Mueller-matrix throughput,
Mitsuba's own geometry, BSDFs, phase functions and media) with two variance reductions that
``volpath`` cannot do in this scene:

**Spectral MIS (hero wavelength).** Each path carries the sensor's four wavelengths. Free-flight
distances and phase-function directions are sampled for the first (hero) wavelength, and every
wavelength's contribution is divided by the mean over the four wavelengths of the path densities
they would have given (balance heuristic over "which wavelength was the hero": Wilkie et al. 2014,
Miller, Georgiev & Jarosz 2019; the ratio bookkeeping of Pharr, Jakob & Humphreys, PBRT 4th ed.,
sect. 14.2). The throughput ``T`` is the Mueller product f / p_hero, ``r_u[k]`` the ratio
p_k / p_hero of the path so far, and a contribution is ``T Le / mean_k(r_u[k] + r_l[k])``.
Only scalar densities change, so the Mueller algebra is untouched. The weights are bounded
(f_i / mean_k p_k <= 4 f_i / p_i), which removes the heavy tails of ``volpath``'s transmittance
ratios in a medium whose sigma_t changes 2x over the visible range.

**Next-event estimation through the planar tank walls.** Smooth glass gives a shadow ray zero
throughput, so ``volpath`` finds the ceiling panel from the water only by path sampling. Here a
point Y on the panel is sampled uniformly, and from a vertex P in the water (a medium scattering
point or the object's surface) the refracted connection P -> Q1 (inner face) -> Q2 (outer face)
-> Y through one wall is found exactly: the Snell invariant s = n_i sin(theta_i) is shared by the
water, glass and air layers, and the in-plane offset rho(s) = sum_i h_i s / sqrt(n_i^2 - s^2)
must equal the in-plane distance between P and Y (Walter, Zhao, Holzschuch & Bala 2009,
specialised to parallel planes, where the root is unique: :func:`solve_layers`). The solid angle at
P per area at Y replaces 1/r^2 (:func:`layer_jacobian`)::

    d omega_P / dA_Y = cos(theta_Y) / (n_w^2 cos(theta_w) cos(theta_a) q(s) rho'(s)),
    q = rho / s = sum_i h_i / sqrt(n_i^2 - s^2),   rho' = sum_i h_i n_i^2 / (n_i^2 - s^2)^(3/2)

(it tends to cos(theta_Y) / r^2 when all indices are equal). Every wall whose outer half-space
holds Y is a candidate; one is chosen with probability proportional to a one-step estimate of its
d omega / dA (plus a floor, so every candidate keeps a chance: the choice is unbiased however rough
the estimate), and the connection divides by its exact density p_A p(wall) / (d omega / dA); a
wall whose refracted path misses its inner face gives nothing. Both interfaces share the plane of
incidence, so their Fresnel transmission Mueller matrices (``mueller.specular_transmission``, as
Mitsuba's dielectric BSDF uses them, with its n^2 radiance factor) multiply in one basis and are
rotated once (a test compares them with the two dielectric BSDFs themselves). The water segment
is attenuated by exp(-sigma_t d) and both open segments (P -> Q1, Q2 -> Y) must meet nothing but
the water's boundary and the panel (the object and the backdrop shadow). Paths that reach the
panel through the same two transmissions after phase or BSDF sampling are weighted against the
connection by the balance heuristic, with the connection's density estimated by a one-step solve
of that wall on both sides (the two weights are the same function of the path and sum to 1);
paths that reflect in a wall or leave through two faces cannot be made by the connection and keep
their full weight. Total internal reflection needs no special case: a connection exists only for
s < n_air, and paths beyond it are path-sampled. From vertices in air (the backdrop) the panel is
sampled with an ordinary shadow ray.

The environment, emitting objects (the oracle's transmission renders) and panels seen through any
other chain are found by path sampling, as in ``volpath``. Russian roulette on the MIS-weighted
throughput, as in ``volpath``, but without ``volpath``'s 0.95 cap on the survival probability for
the first :data:`RR_CAP_DEPTH` events (:func:`rr_survival`): the water-filled glass box traps light
by total internal reflection (directions near the box's diagonals reflect at every face), whose
throughput does not fall, and a 0.95 cap at each of its reflections multiplied the rare surviving
paths by 0.95^-n (depth-60 paths of weight ~600 in clean water, docs/experiments.md).
``max_depth`` counts scattering and interface events (the connection's two interfaces included),
-1 = unlimited. Random numbers inside the loop come from a per-path PCG32 seeded by the scene's
sampler (whose pixel, lens and wavelength samples keep their stratification). Only JIT polarized
spectral variants (one Dr.Jit symbolic loop, traced into the same kernel in LLVM and CUDA).

**A dose series in one pass** (``dose_count`` > 0, rendered through ``simscatter_sensor``'s
``sample_doses``): the water's sigma_t and albedo per dose come as device arrays, each path draws a
hero dose (stratified) and samples its free flights with that dose's sigma_t at the hero
wavelength, and the free-flight factors leave T and r_u: the loop carries the scattering count n
and the water length L, and every contribution is weighted per dose by :func:`dose_mix`, the
balance heuristic over (wavelength, dose) techniques in log space (docs/dose-series.md).

Parameters: ``max_depth`` (-1), ``rr_depth`` (5), ``rr_cap_depth`` (:data:`RR_CAP_DEPTH`),
``water_ior`` / ``glass_ior`` / ``air_ior``, the switches ``wall_nee`` and ``spectral_mis`` (both
on: the integrator; off: the benchmark's ablations), and for a dose series ``dose_count``,
``dose_wavelength_min_nm``, ``dose_wavelength_step_nm``, ``dose_wavelength_count``,
``dose_sigma_t_per_m`` and ``dose_albedo`` (dose-major, comma-separated: :func:`dose_props`).
"""
from __future__ import annotations

import functools
from typing import NamedTuple

from ..geometry import AIR_IOR, CEILING_ID, GLASS_ID, WATER_ID

PLUGIN = "simscatter_tank"
#: shape ids the integrator reads the tank from (render/scene.py builds them)
IDS = {"glass": GLASS_ID, "water": WATER_ID, "ceiling": CEILING_ID}
#: the walls a connection may cross: (axis, sign); the bottom never faces a light above the tank
WALLS = ((1, 1.0), (0, 1.0), (0, -1.0), (2, 1.0), (2, -1.0))
NEWTON_STEPS = 4
#: events (scattering and interfaces) below which Russian roulette never culls a path whose
#: throughput has not fallen; beyond, the survival probability is capped at 0.95 so that light
#: trapped without absorption (in the glass walls) still ends
RR_CAP_DEPTH = 256
#: every wall that can carry a connection keeps at least this share of the largest one-step
#: estimate in the wall choice (unbiased for any positive floor: it only bounds the variance)
WALL_FLOOR = 0.02
#: cosine above which an interface's normal is the chain's first one (the same planar wall)
SAME_WALL_COS = 0.999
#: offset [m] of the air-side shadow ray's origin off the outer wall face
WALL_EXIT_OFFSET_M = 1e-5
#: a sampler's [0, 1) sample to a 32-bit seed word
UINT32_SCALE = 4294967295.0


class WallGeometry(NamedTuple):
    """The refracted connection through one wall (:meth:`WallConnection.wall_geometry`)."""
    ok: object       # a connection exists (and converged, when checked)
    jac: object      # d omega_P / dA_perp
    s: object        # the Snell invariant
    u: object        # in-plane unit direction from P towards Y
    cos_w: object    # cosines in water, glass, air
    cos_g: object
    cos_a: object
    h_w: object      # P's distance to the inner face [m]
    q1: object       # the inner-face point
    q2: object       # the outer-face point
    d_w: object      # direction in water (from P)
    d_a: object      # direction in air (towards Y)


class Connection(NamedTuple):
    """A sampled connection from a vertex to a panel point (:meth:`WallConnection.connect`,
    :meth:`WallConnection.connect_air`)."""
    d_out: object    # direction leaving the vertex
    d_arrive: object  # direction arriving at the panel point
    pdf: object      # solid-angle density at the vertex / p_A, exact (0: none)
    pdf_mis: object  # the same as the MIS weights see it (one-step estimate)
    water_m: object  # water path length [m]
    chain: object    # the interfaces' Stokes vector (unpolarized light in)
    visible: object


def rr_survival(dr, thr, depth, cap_depth: int = RR_CAP_DEPTH):
    """Russian roulette's survival probability for a path of MIS-weighted throughput ``thr`` (times
    eta^2, as ``volpath``) after ``depth`` events: thr itself where it is below 1 (the survivors
    carry throughput 1 again), 1 where it is not, and at most 0.95 beyond ``cap_depth``. Unbiased for
    any value in (0, 1]; the cap only has to make every path end."""
    return dr.minimum(thr, dr.select(depth > cap_depth, 0.95, 1.0))


def solve_layers(dr, h_w, h_g, h_a, rho, n_w, n_g, n_a, steps: int = NEWTON_STEPS):
    """Snell invariant s of the path through parallel layers of water (h_w), glass (h_g) and air
    (h_a) [m] whose in-plane offset is ``rho`` [m]. Solved in x = tan(theta_air): rho(x) = h_a x +
    g(x), where g (the water and glass terms) rises from slope c = n_a (h_w/n_w + h_g/n_g) at 0
    and saturates at g_max = sum h_i n_a / sqrt(n_i^2 - n_a^2). rho is concave, so it lies below
    both lines (h_a + c) x and h_a x + g_max: the root is >= the larger of their roots, and Newton
    steps from there climb to it monotonically, never overshooting. Returns (s, converged): s in
    [0, n_a), converged where the offset matches to 1e-5 m + 1e-4 rho (a deterministic function of
    the inputs, so treating the rest as having no connection keeps the estimator unbiased)."""
    c = n_a * (h_w / n_w + h_g / n_g)
    g_max = n_a * (h_w / dr.sqrt(n_w * n_w - n_a * n_a) + h_g / dr.sqrt(n_g * n_g - n_a * n_a))
    x = dr.maximum(rho / (h_a + c), (rho - g_max) / h_a)
    f = 0.0 * x
    for i in range(steps + 1):
        q = dr.rsqrt(1.0 + x * x)
        s = n_a * x * q
        f, df = h_a * x - rho, h_a + 0.0 * x
        for h, n in ((h_w, n_w), (h_g, n_g)):
            k = dr.rsqrt(n * n - s * s)
            f += h * s * k
            df += h * n * n * k * k * k * (n_a * q * q * q)
        if i < steps:
            x = dr.maximum(x - f / df, x)      # from the left: steps only climb
    return s, dr.abs(f) <= 1e-5 + 1e-4 * rho


def layer_jacobian(dr, s, h_w, h_g, h_a, n_w, n_g, n_a):
    """d omega_P / dA_perp: the solid angle at P (in water) per area on a plane parallel to the
    layers at the far point, for Snell invariant s. Times cos(theta_Y) / cos(theta_a) it is the
    solid angle per area of a light whose normal makes theta_Y with the ray (the module docstring).
    Returns (jacobian, cos_w, cos_a)."""
    q, dq = 0.0 * s, 0.0 * s
    for h, n in ((h_w, n_w), (h_g, n_g), (h_a, n_a)):
        k = dr.rsqrt(dr.maximum(n * n - s * s, 1e-12))
        q += h * k
        dq += h * n * n * k * k * k
    cos_w = dr.safe_sqrt(1.0 - dr.square(s / n_w))
    cos_a = dr.safe_sqrt(1.0 - dr.square(s / n_a))
    return dr.rcp(n_w * n_w * cos_w * q * dq), cos_w, cos_a


def _mean4(x):
    return 0.25 * (x[0] + x[1] + x[2] + x[3])


def _sum4(x):
    return x[0] + x[1] + x[2] + x[3]


def dose_log_factor(dr, n, L, log_sig, sig_t):
    """log of sig^n exp(-sigma_t L) per wavelength, a path's free-flight factor after ``n``
    scattering events and ``L`` [m] in the water: its density with sig = sigma_t, its contribution
    with sig = sigma_s [1/m]. ``log_sig`` = log(sig), -inf where sig = 0 (the factor is then
    exp(-sigma_t L) at n = 0 and 0 beyond)."""
    return dr.select(n > 0, n * log_sig, 0.0) - sig_t * L


def dose_mix(dr, n, L_f, doses, terms):
    """The balance heuristic over (wavelength, dose) techniques, in log space.

    ``doses``: per dose j, (log sigma_s, sigma_s, log sigma_t, sigma_t) at the path's four
    wavelengths [1/m]; ``n``: scattering events; ``L_f`` [m]: the path's length in the water;
    ``terms``: the sampling strategies the path could have come from, each (c, L): ``c`` per
    wavelength k the product of its dose-independent densities over the hero's (direction ratios,
    the connection's density), ``L`` its free-flight length in the water [m]. Returns per dose d the
    spectrum W_d[k] = sigma_s(k, d)^n exp(-sigma_t(k, d) L_f) / mean_(k', j) sum_terms c[k'] F_k'j,
    F_kj = sigma_t(k, j)^n exp(-sigma_t(k, j) L). Every factor is taken relative to the largest
    log F, so (c_d / c_j)^n never overflows (n runs to hundreds); W_d <= 4 N / c[k] for the
    technique (k, d) itself (bounded weights: a dose far from the hero's costs variance, not tails)."""
    logs = [[dose_log_factor(dr, n, term[1], dose[2], dose[3]) for dose in doses] for term in terms]
    m = None
    for row in logs:
        for lf in row:
            mk = dr.maximum(dr.maximum(lf[0], lf[1]), dr.maximum(lf[2], lf[3]))
            m = mk if m is None else dr.maximum(m, mk)
    den = 0.0
    for term, row in zip(terms, logs):
        for lf in row:
            den = den + _sum4(term[0] * dr.exp(lf - m))
    inv = dr.select(den > 0, (4.0 * len(doses)) / den, 0.0)
    return [dr.exp(dose_log_factor(dr, n, L_f, dose[0], dose[3]) - m) * inv for dose in doses]


def _col0(M):
    """Column 0 of a Mueller matrix: its response to unpolarized light (the only light here)."""
    return [M[i, 0] for i in range(4)]


def _matvec(M, v):
    return [M[i, 0] * v[0] + M[i, 1] * v[1] + M[i, 2] * v[2] + M[i, 3] * v[3] for i in range(4)]


def _scale(M, w):
    """Every entry of the Mueller matrix M times the per-wavelength spectrum w."""
    out = type(M)(M)
    for i in range(4):
        for j in range(4):
            out[i, j] = M[i, j] * w
    return out


def _axis_vec(mi, axis, value):
    v = [0.0, 0.0, 0.0]
    v[axis] = value
    return mi.Vector3f(*v)


@functools.cache
def _class(variant: str):
    import drjit as dr
    import mitsuba as mi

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
                tables = []
                for key in ("dose_sigma_t_per_m", "dose_albedo"):
                    vals = [float(v) for v in str(props[key]).split(",")]
                    if len(vals) != self.n_doses * self.dose_grid[2]:
                        raise ValueError(f"{PLUGIN}: {key} needs dose_count x dose_wavelength_count values")
                    tables.append(mi.Float(vals))
                self.dose_sigma_t, self.dose_albedo = tables
                if not self.spectral_mis:
                    raise ValueError(f"{PLUGIN}: a dose series needs spectral_mis")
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
            import drjit as dr      # dr.syntax recompiles this method without the closure
            import mitsuba as mi
            UnpolSpec = mi.UnpolarizedSpectrum
            multi = resp_w is not None
            tank = self._tank(scene)
            conn = self.conn
            water, glass = tank["water"], tank["glass"]
            ceiling = tank.get("ceiling")
            panel_emitter = ceiling.emitter() if ceiling is not None else None
            use_nee = self.wall_nee and panel_emitter is not None
            p_area = 1.0 / ceiling.surface_area() if ceiling is not None else 0.0
            bw, bg = water.bbox(), glass.bbox()
            hi = [0.5 * (bw.max[a] - bw.min[a]) for a in range(3)]
            ho = [0.5 * (bg.max[a] - bg.min[a]) for a in range(3)]
            med = water.interior_medium()
            phase = med.phase_function()

            ray = mi.Ray3f(ray_)
            wl = ray.wavelengths
            mei0 = dr.zeros(mi.MediumInteraction3f)
            mei0.wavelengths = wl
            coeffs = med.get_scattering_coefficients(mei0, True)
            sig_s, sig_t = coeffs[0], coeffs[2]
            sig_t0 = dr.maximum(sig_t[0], 1e-12)
            if dr.hint(multi, mode="scalar"):
                doses = self._dose_coefficients(wl)

            # The path's own generator, seeded from the sampler: Mitsuba's stratified and
            # low-discrepancy samplers keep their dimension counter outside the symbolic loop, so
            # inside it every bounce would reuse the first bounce's strata (correlated, biased).
            # The sensor's pixel, lens and wavelength samples keep the sampler's stratification.
            seed_hi = mi.UInt64(mi.UInt32(sampler.next_1d() * UINT32_SCALE))
            seed_lo = mi.UInt64(mi.UInt32(sampler.next_1d() * UINT32_SCALE))
            rng = mi.PCG32(dr.width(ray.o.x), (seed_hi << 32) | seed_lo, dr.arange(mi.UInt64, dr.width(ray.o.x)))
            if dr.hint(multi, mode="scalar"):
                # the hero dose, stratified over the pixel's samples as the hero wavelength is; free
                # flights are sampled with sigma_t of the hero wavelength at that dose
                sig_t0 = doses[0][3][0]
                if dr.hint(self.n_doses > 1, mode="scalar"):   # (one dose: the sampler's dimensions as without)
                    hero = mi.UInt32(dr.minimum(sampler.next_1d() * self.n_doses, self.n_doses - 1))
                    for d in range(1, self.n_doses):
                        sig_t0 = dr.select(hero == d, doses[d][3][0], sig_t0)
            T = mi.Spectrum(1.0)                  # Mueller throughput f / p_hero
            r_u = UnpolSpec(1.0)                  # p_k / p_hero of the path so far
            r_l = UnpolSpec(0.0)                  # (p_k of the prefix) / p_hero, per unit connection pdf
            L0, L1, L2, L3 = UnpolSpec(0.0), UnpolSpec(0.0), UnpolSpec(0.0), UnpolSpec(0.0)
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
            acc = [mi.Float(0.0) for _ in range(4 * max(self.n_doses, 1))]   # Stokes per dose

            while dr.hint(active, label="simscatter_tank", max_iterations=-1):
                si = scene.ray_intersect(ray, active)
                # --- free flight in the water (hero wavelength), spectral MIS ratios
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
                    ratio = UnpolSpec(1.0)
                if dr.hint(multi, mode="scalar"):
                    n_sc = dr.select(scatter, n_sc + 1.0, n_sc)
                    len_w = dr.select(flight, len_w + d_fl, len_w)
                else:
                    T = dr.select(flight, _scale(T, w_fl), T)
                    r_u = dr.select(flight, r_u * ratio, r_u)
                    r_l = dr.select(flight & ~scatter, r_l / tr0, r_l)

                # --- emitters hit by the path (surfaces, the environment on a miss)
                emitter = si.emitter(scene, surf)
                has_e = surf & (emitter != None)
                Le = emitter.eval(si, has_e)
                mis_ok = has_e & has_vertex & chain_ok
                if panel_emitter is not None:
                    on_panel = mis_ok & (si.shape == mi.ShapePtr(ceiling))
                    wall_path = on_panel & vert_water & (chain_n == 2)
                    air_path = on_panel & ~vert_water & (chain_n == 0)
                    cos_y = -dr.dot(ray.d, si.n)
                    p_conn = dr.select(wall_path, conn.mis_pdf(conn.g_estimate(vert_p, si.p, si.n, chain_normal, hi, ho)),
                                       dr.square(si.t) * dr.rcp(dr.maximum(cos_y, 1e-12))) * p_area
                    use_mis = (wall_path | air_path) & (cos_y > 0) & use_nee
                    denom = dr.select(use_mis, r_u + r_l * p_conn, r_u)
                    c_conn = dr.select(use_mis, r_l * p_conn, 0.0)
                else:
                    denom = r_u
                    c_conn = UnpolSpec(0.0)
                if dr.hint(multi, mode="scalar"):
                    W = dose_mix(dr, n_sc, len_w, doses, [(r_u, len_w), (c_conn, vert_len)])
                    e = [T[i, 0] * Le[0, 0] * resp_w for i in range(4)]
                    acc = [acc[i] + dr.select(has_e, _sum4(e[i % 4] * W[i // 4]), 0.0) for i in range(len(acc))]
                else:
                    w_e = dr.select(has_e, dr.rcp(_mean4(denom)), 0.0)
                    e = [T[i, 0] * Le[0, 0] * w_e for i in range(4)]
                    L0, L1, L2, L3 = L0 + e[0], L1 + e[1], L2 + e[2], L3 + e[3]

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
                mei.medium = mi.MediumPtr(med)
                pctx = mi.PhaseFunctionContext(sampler)
                ctx = mi.BSDFContext()
                P = dr.select(scatter, mei.p, si.p)

                # --- next-event estimation to the ceiling panel
                if use_nee:
                    nee = vertex & (depth + 3 <= max_depth)

                    def spawn_p(d):
                        return dr.select(scatter, mei.p, si.spawn_ray(d).o)

                    # drawn before the symbolic branch: every lane's generator advances alike (docs/experiments.md)
                    u_y = mi.Point2f(rng.next_float32(), rng.next_float32())
                    u_wall = rng.next_float32()
                    if nee:   # symbolic: packets with no vertex skip the connection
                        ps = ceiling.sample_position(ray.time, u_y, nee)

                        # vertices in water: through a wall; in air (the backdrop): a straight shadow ray
                        cw = conn.connect(scene, tank, P, spawn_p, ps.p, ps.n, wl, hi, ho, u_wall, nee & in_water)
                        ca = conn.connect_air(scene, ceiling, si, P, ps.p, ps.n, nee & ~in_water)
                        wo = dr.select(in_water, cw.d_out, ca.d_out)
                        d_arrive = dr.select(in_water, cw.d_arrive, ca.d_arrive)
                        pdf_c = dr.select(in_water, cw.pdf, ca.pdf) * p_area
                        pdf_m = dr.select(in_water, cw.pdf_mis, ca.pdf_mis) * p_area      # for the MIS weight
                        vis = dr.select(in_water, cw.visible, ca.visible)
                        chain = [dr.select(in_water, cw.chain[i], ca.chain[i]) for i in range(4)]
                        dist_w = cw.water_m
                        tr_c = dr.select(in_water, dr.exp(-sig_t * dist_w), 1.0)
                        # the light leaving Y along -d_arrive
                        si_y = mi.SurfaceInteraction3f(ps, wl)
                        si_y.wi = si_y.to_local(-d_arrive)
                        Le_y = panel_emitter.eval(si_y, vis)
                        # the vertex's Mueller matrix and direction densities per wavelength
                        M_ph, pdf_ph = phase.eval_pdf(pctx, mei, wo, vis & scatter)
                        wo_l = si.to_local(wo)
                        f_s, p_s = bsdf.eval_pdf(ctx, si, wo_l, vis & smooth)
                        f_s = si.to_world_mueller(f_s, -wo_l, si.wi)
                        f_v = dr.select(scatter, M_ph, f_s)
                        p_dir = dr.select(scatter, M_ph[0, 0], UnpolSpec(p_s))
                        v = _matvec(T, _matvec(f_v, chain))
                        if dr.hint(multi, mode="scalar"):
                            len_c = dr.select(in_water, dist_w, 0.0)
                            W = dose_mix(dr, n_sc, len_w + len_c, doses,
                                         [(r_u * pdf_m, len_w), (r_u * p_dir, len_w + len_c)])
                            ok_c = vis & (pdf_c > 0) & dr.all(dr.isfinite(p_dir))
                            w_c = dr.select(ok_c, Le_y[0, 0] * pdf_m / pdf_c * resp_w, 0.0)
                            acc = [acc[i] + dr.select(ok_c, _sum4(v[i % 4] * w_c * W[i // 4]), 0.0)
                                   for i in range(len(acc))]
                        else:
                            p_dir = p_dir * tr_c  # survival to the wall
                            if not self.spectral_mis:
                                p_dir = UnpolSpec(p_dir[0])
                            den_c = _mean4(r_u * (pdf_m + p_dir))
                            # (a black BSDF may report a NaN pdf: such lanes contribute nothing)
                            w_c = dr.select(vis & (pdf_c > 0) & (den_c > 0), Le_y[0, 0] * tr_c * pdf_m / (pdf_c * den_c), 0.0)
                            L0, L1, L2, L3 = L0 + v[0] * w_c, L1 + v[1] * w_c, L2 + v[2] * w_c, L3 + v[3] * w_c

                # --- direction sampling: the phase function in the medium, the BSDF on surfaces
                wo_p, w_p, pdf_p = phase.sample(pctx, mei, rng.next_float32(), mi.Point2f(rng.next_float32(), rng.next_float32()), scatter)
                bs, w_b = bsdf.sample(ctx, si, rng.next_float32(), mi.Point2f(rng.next_float32(), rng.next_float32()), surf)
                w_b = si.to_world_mueller(w_b, -bs.wo, si.wi)
                wo_b = si.to_world(bs.wo)
                ok_p = scatter & (pdf_p > 0)
                # per-wavelength direction densities: s11(lambda_k) for the phase function
                p_k = dr.select(scatter, w_p[0, 0] * pdf_p, UnpolSpec(bs.pdf))
                if not self.spectral_mis:
                    p_k = UnpolSpec(dr.select(scatter, pdf_p, bs.pdf))
                p0 = dr.select(scatter, pdf_p, bs.pdf)
                T = dr.select(scatter | surf, T @ dr.select(scatter, w_p, w_b), T)
                ok_dir = p0 > 0                       # False for NaN too
                r_l = dr.select(vertex & ok_dir, r_u / p0, r_l)
                r_u = dr.select(scatter & ok_dir, r_u * p_k / p0, r_u)

                null = surf & mi.has_flag(bs.sampled_type, mi.BSDFFlags.Null)
                delta = surf & ~null & mi.has_flag(bs.sampled_type, mi.BSDFFlags.Delta)
                depth = dr.select(surf & ~null, depth + 1, depth)
                eta = dr.select(surf, eta * bs.eta, eta)
                # the chain of interfaces since the vertex (for the connection's MIS weight)
                out_w = dr.dot(wo_b, si.n) > 0
                transmit = mi.has_flag(bs.sampled_type, mi.BSDFFlags.DeltaTransmission)
                first = chain_n == 0
                step_ok = transmit & out_w & vert_water & dr.select(
                    first, si.shape == mi.ShapePtr(water),
                    (si.shape == mi.ShapePtr(glass)) & (dr.dot(si.n, chain_normal) > SAME_WALL_COS))
                chain_ok = dr.select(delta, chain_ok & step_ok, chain_ok)
                chain_normal = dr.select(delta & first, si.n, chain_normal)
                chain_n = dr.select(delta, chain_n + 1, chain_n)
                chain_ok = dr.select(null, False, chain_ok)   # past the panel: nothing to weight
                chain_ok = dr.select(vertex, True, chain_ok)
                chain_n = dr.select(vertex, 0, chain_n)
                vert_p = dr.select(vertex, P, vert_p)
                vert_len = dr.select(vertex, len_w, vert_len)
                vert_water = dr.select(vertex, in_water, vert_water)
                has_vertex |= vertex
                # the medium the path is in after a water-cube interface
                on_water = surf & (si.shape == mi.ShapePtr(water))
                in_water = dr.select(on_water, dr.dot(wo_b, si.n) < 0, in_water)

                ray = dr.select(scatter, mei.spawn_ray(wo_p), si.spawn_ray(wo_b))
                active = (ok_p | (surf & (bs.pdf > 0))) & (depth < max_depth)
                active &= dr.any(T[0, 0] != 0)          # a black surface ends the path
                # Russian roulette on the MIS-weighted throughput, as volpath does (with eta^2)
                if dr.hint(multi, mode="scalar"):   # on the dose-averaged throughput
                    W = dose_mix(dr, n_sc, len_w, doses, [(r_u, len_w)])
                    w_mean = W[0]
                    for d in range(1, self.n_doses):
                        w_mean = w_mean + W[d]
                    thr = dr.max(UnpolSpec(T[0, 0]) * w_mean) / self.n_doses * dr.square(eta)
                else:
                    thr = dr.max(UnpolSpec(T[0, 0])) / _mean4(r_u) * dr.square(eta)
                q = rr_survival(dr, thr, depth, self.rr_cap_depth)
                rr = active & (depth > self.rr_depth)
                active &= ~rr | (rng.next_float32() < q)
                T = dr.select(rr, T * dr.rcp(q), T)

            out = dr.zeros(mi.Spectrum)
            out[0, 0], out[1, 0], out[2, 0], out[3, 0] = L0, L1, L2, L3
            return (out, mi.Bool(True), []) if not multi else [acc[4 * d: 4 * d + 4] for d in range(self.n_doses)]

        def aov_names(self):
            return []

        def to_string(self):
            return f"TankIntegrator[max_depth={self.max_depth}, wall_nee={self.wall_nee}, doses={self.n_doses}]"

    return TankIntegrator


def register() -> None:
    import mitsuba as mi

    from .variant import register_plugin
    register_plugin("integrator", PLUGIN, _class(mi.variant()))


def integrator_dict(spec) -> dict:
    """The inner integrator's dict for a scene spec (wrap it with the sensor's response)."""
    return {"type": PLUGIN, "max_depth": spec.render.max_depth, "water_ior": spec.tank.water_ior,
            "glass_ior": spec.tank.glass_ior, "air_ior": AIR_IOR}


def dose_props(mediums) -> dict:
    """The integrator's entries for a dose series rendered in one pass: the water's sigma_t [1/m]
    and albedo of each :class:`simscatter.medium.MediumCoefficients` on their common regular
    wavelength grid [nm]. The scene's own medium must carry the series' phase function (the same
    for every dose: :func:`simscatter.medium.shared_phase`)."""
    import numpy as np
    grid = np.asarray(mediums[0].wavelength_nm, float)
    if any(tuple(m.wavelength_nm) != tuple(mediums[0].wavelength_nm) for m in mediums):
        raise ValueError("the doses of a pass must share one wavelength grid")
    step = float(grid[1] - grid[0])
    if len(grid) < 2 or not np.allclose(np.diff(grid), step):
        raise ValueError("a dose series needs a regular wavelength grid of >= 2 points")

    def flat(name):
        return ", ".join(repr(float(v)) for m in mediums for v in np.asarray(getattr(m, name), float))
    return {"dose_count": len(mediums), "dose_wavelength_min_nm": float(grid[0]), "dose_wavelength_step_nm": step,
            "dose_wavelength_count": len(grid), "dose_sigma_t_per_m": flat("sigma_t_per_m"),
            "dose_albedo": flat("albedo")}

