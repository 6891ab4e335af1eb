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
hero dose (stratified; ``dose_mixture``: 1 / N each, or by the surface ahead of the path's first
flight in the water with the probabilities of :func:`hero_dose_probs`) and samples its free
flights with that dose's sigma_t at the hero wavelength, and the free-flight factors leave T and
r_u: the loop carries the scattering count n and the water length L, and every contribution is
weighted per dose by :func:`dose_mix`, the balance heuristic over (wavelength, dose) techniques in
log space (docs/dose-series.md).

Parameters: ``max_depth`` (-1), ``rr_depth`` (5), ``rr_cap_depth`` (:data:`RR_CAP_DEPTH`),
``water_ior`` / ``glass_ior`` / ``air_ior``, the switches ``wall_nee`` and ``spectral_mis`` (both
on: the integrator; off: the benchmark's ablations), and for a dose series ``dose_count``,
``dose_wavelength_min_nm``, ``dose_wavelength_step_nm``, ``dose_wavelength_count``,
``dose_sigma_t_per_m`` and ``dose_albedo`` (dose-major, comma-separated: :func:`dose_props`) and
``dose_mixture`` (:data:`DOSE_MIXTURES`; "regions").
"""
from __future__ import annotations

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


#: The hero dose's probabilities over a dose series, by what lies ahead of the path's first flight
#: in the water, the object or not (:func:`hero_dose_probs`): (a, b) of q_j ~ 1 + a (1 - x_j)^p +
#: b x_j^p, p = HERO_DOSE_POWER, x_j in [0, 1] the dose's rank from the lowest to the highest. An
#: end dose has neighbours on one side only, so a uniform choice leaves it 1.3x noisier than its
#: own render; where the worst dose is differs: the object's is the highest (its light reaches the
#: camera attenuated, and paths sampled for lower doses run too far), the backdrop's the lowest (its
#: light is the unscattered transmission across the tank, which paths sampled for higher doses
#: rarely keep). Measured on the default rig at 128x107, 16 spp (docs/experiments.md): each
#: region's worst-dose variance 0.78-0.79x (object) and 0.87-0.89x (backdrop) the uniform choice's.
HERO_DOSE_PROFILES = {"object": (3.0, 8.0), "backdrop": (7.0, 3.5)}
HERO_DOSE_POWER = 6
#: the integrator's ``dose_mixture``: the hero dose by region (the profiles above) or 1 / N each.
#: A pass that will be denoised takes ``uniform`` (:func:`dose_mixture`).
DOSE_MIXTURES = ("regions", "uniform")


def dose_mixture(spec) -> str:
    """The hero-dose mixture of a scene's passes: ``uniform`` when its images are denoised, else
    ``regions``. The regions' profiles lower each region's worst dose (the object's 60 ml, the
    backdrop's 10 ml) at the other doses' cost; after OIDN the object's 60 ml error is the
    denoiser's own (unchanged where its input's error fell 14%), so there only the cost would show
    (docs/experiments.md)."""
    return "uniform" if spec.render.denoise != "off" else "regions"


def hero_dose_probs(ranks, profile) -> list[float]:
    """The hero dose's probability per dose of a series (sum 1): ``ranks`` the doses' ranks by
    concentration (0 = the lowest), ``profile`` (a, b) of :data:`HERO_DOSE_PROFILES`. One dose: [1]."""
    n = len(ranks)
    if sorted(ranks) != list(range(n)):
        raise ValueError(f"ranks must be a permutation of 0..{n - 1}, got {ranks}")
    if n == 1:
        return [1.0]
    a, b = profile
    w = [1.0 + a * (1.0 - r / (n - 1)) ** HERO_DOSE_POWER + b * (r / (n - 1)) ** HERO_DOSE_POWER for r in ranks]
    return [x / sum(w) for x in w]


def pick_dose(dr, mi, u, q):
    """The index j drawn with probability ``q[j]`` (Python floats or per lane, sum 1) by the inverse
    of q's cumulative sum at ``u`` in [0, 1): monotone in u, so the sampler's stratification of u
    carries over to the dose."""
    j, c = mi.UInt32(0), 0.0
    for d in range(len(q) - 1):
        c = c + q[d]
        j = dr.select(u >= c, d + 1, j)
    return j


def dose_mix(dr, n, L_f, doses, terms, q=None):
    """The balance heuristic over (wavelength, dose) techniques, in log space.

    ``doses``: per dose j, (log sigma_s, sigma_s, log sigma_t, sigma_t) at the path's four
    wavelengths [1/m]; ``n``: scattering events; ``L_f`` [m]: the path's length in the water;
    ``terms``: the sampling strategies the path could have come from, each (c, L): ``c`` per
    wavelength k the product of its dose-independent densities over the hero's (direction ratios,
    the connection's density), ``L`` its free-flight length in the water [m]. Returns per dose d the
    spectrum W_d[k] = sigma_s(k, d)^n exp(-sigma_t(k, d) L_f) / mean_(k', j) sum_terms c[k'] F_k'j,
    F_kj = sigma_t(k, j)^n exp(-sigma_t(k, j) L). Every factor is taken relative to the largest
    log F, so (c_d / c_j)^n never overflows (n runs to hundreds); W_d <= 4 N / c[k] for the
    technique (k, d) itself (bounded weights: a dose far from the hero's costs variance, not tails).
    ``q``: the hero dose's probabilities (Python floats or per lane, sum 1; None: 1 / N each), which
    weight the mean over the doses (W_d <= 4 / (q_d c[k]) for the technique (k, d))."""
    logs = [[dose_log_factor(dr, n, term[1], dose[2], dose[3]) for dose in doses] for term in terms]
    m = None
    for row in logs:
        for lf in row:
            mk = dr.maximum(dr.maximum(lf[0], lf[1]), dr.maximum(lf[2], lf[3]))
            m = mk if m is None else dr.maximum(m, mk)
    den = 0.0
    for term, row in zip(terms, logs):
        for j, lf in enumerate(row):
            x = _sum4(term[0] * dr.exp(lf - m))
            den = den + (x if q is None else q[j] * x)
    inv = dr.select(den > 0, (4.0 * len(doses) if q is None else 4.0) / den, 0.0)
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

