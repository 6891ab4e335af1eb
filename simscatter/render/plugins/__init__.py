"""simscatter's Mitsuba plugins as classes at module level, as Mitsuba's own Python plugins are: each
module subclasses the active variant's classes, so it is imported only after the variant is chosen
(:func:`simscatter.render.variant.setup`), by :func:`register`. The methods, their parameters and
the variant-free mathematics are in the modules of the same names one level up (:mod:`..tank`,
:mod:`..single`, :mod:`..phase`, :mod:`..sensor`). One variant per process: :func:`register`
refuses another.
"""
from __future__ import annotations


def check_variant(bound: str) -> None:
    """Refuse to register plugins built for variant ``bound`` under another active variant."""
    import mitsuba as mi
    if mi.variant() != bound:
        raise RuntimeError(f"simscatter's plugins were built for the {bound} variant; this process now runs "
                           f"{mi.variant()} (one variant per process)")


def register() -> None:
    """Register every plugin with the active variant: ``simscatter_tank``, ``simscatter_single``,
    ``simscatter_sensor`` (integrators), ``simscatter_mie`` and ``simscatter_rayleigh`` (phase
    functions)."""
    from .. import variant
    from ..phase import MIE_PLUGIN, RAYLEIGH_PLUGIN
    from . import phase, sensor, single, tank
    for m in (phase, sensor, single, tank):
        check_variant(m.VARIANT)
    variant.register_plugin("phase", MIE_PLUGIN, phase.MiePhase)
    variant.register_plugin("phase", RAYLEIGH_PLUGIN, phase.RayleighPhase)
    variant.register_plugin("integrator", sensor.PLUGIN, sensor.SensorIntegrator)
    variant.register_plugin("integrator", tank.PLUGIN, tank.TankIntegrator)
    variant.register_plugin("integrator", single.PLUGIN, single.SingleScatter)
