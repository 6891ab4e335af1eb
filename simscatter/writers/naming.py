"""The dose index k in a sample's name ``<Object>_<view>_<k>``: one rule for every command.

The real MuS-Polar3D dataset names the dose k x 10 ml (k = 0 is clean water). :func:`dose_indices`
keeps that meaning wherever a dose allows it: a dose that is a multiple of 10 ml is k = dose / 10.
A dose that is not (5 ml, 25 ml) cannot be named by that rule; in a set of doses (a sweep's
``--doses``) such doses take the next free indices above every index the rule could give a dose of
the set, in increasing order of dose: ``0, 5, 10, 15, 20`` ml -> k = 0, 3, 1, 4, 2. Their names then
do not say the dose; the sidecar's ``dose_ml`` does (``calibrate`` reads it, or is told the doses).
A pretraining set names each drawn sample its own object, its turbid capture k = 1.
"""
from __future__ import annotations

import math

#: k x this is the dose of sample k in the real dataset
DOSE_STEP_ML = 10.0

#: the rule as the sidecars' conventions state it
K_RULE = ("k in <Object>_<view>_<k>: k = dose_ml / 10 where the dose is a multiple of 10 ml (the real dataset's "
          "rule, k = 0 clean water); other doses of a sweep take the next free indices above the largest "
          "dose / 10 of the sweep, in increasing order of dose, and only dose_ml says their dose; a pretraining "
          "set's turbid sample is k = 1 whatever its (drawn) dose")


def real_index(dose_ml: float) -> int | None:
    """k = dose / 10 ml when the dose is a (non-negative) multiple of 10 ml, else None."""
    q = dose_ml / DOSE_STEP_ML
    return int(round(q)) if dose_ml >= 0 and math.isclose(q, round(q), rel_tol=0.0, abs_tol=1e-9) else None


def dose_indices(doses_ml) -> list[int]:
    """k for each dose of a set (distinct doses, any order), by the rule above."""
    doses = [float(d) for d in doses_ml]
    ks = [real_index(d) for d in doses]
    top = max(math.ceil(max(doses) / DOSE_STEP_ML), max((k for k in ks if k is not None), default=0)) if doses else 0
    odd = sorted(i for i, k in enumerate(ks) if k is None)
    for j, i in enumerate(sorted(odd, key=lambda i: doses[i])):
        ks[i] = top + 1 + j
    return ks


def all_real(doses_ml) -> bool:
    """Every dose's name says it (k x 10 ml)."""
    return all(real_index(float(d)) is not None for d in doses_ml)


def sample_index(dose_ml: float, levels_ml, index: int | None = None) -> int:
    """k of a single sample (``render``): ``index`` when given; else dose / 10 ml for a multiple of
    10 ml; else the dose's k among ``levels_ml`` (the scene's levels, as a sweep over them names
    it); otherwise there is no k to give it, and the caller must pass one."""
    from ..config import SpecError
    if index is not None:
        if index < 0:
            raise SpecError(f"--index = {index} must be >= 0")
        return index
    k = real_index(dose_ml)
    if k is not None:
        return k
    levels = [float(v) for v in levels_ml]
    for v, kk in zip(levels, dose_indices(levels)):
        if abs(v - dose_ml) < 1e-9:
            return kk
    raise SpecError(f"dose {dose_ml:g} ml is not a multiple of {DOSE_STEP_ML:g} ml (k = dose / {DOSE_STEP_ML:g}) "
                    f"nor one of the scene's dose levels {levels}; pass --index K to name the sample")
