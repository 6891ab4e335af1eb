"""The simulation layer: one shot (spec, material, view, dose) and every scene rendered of it.

:class:`Shot` provides the medium, the placed object and the camera geometry once, builds the
scenes a capture, the oracle's truth (:mod:`.truth`), the separation, validation (:mod:`.rig`) and
the benchmarks need, and renders and traces them through :mod:`simscatter.render`, the only
package that imports Mitsuba and Dr.Jit.
"""
from ..render.groundtruth import GroundTruth
from ..render.scene import polarizer_sheet, tank_integrator  # the benchmarks' scene changes
from ..render.stokes import render_film, render_stokes
from ..render.variant import set_threads
from .shot import (
    UNIT_GLOW,
    ObjectInTank,
    Shot,
    absorber,
    object_in_tank,
    rendered_spec,
)


def backend():
    """The Mitsuba variant in use (set up on first call): :class:`simscatter.render.variant.VariantInfo`."""
    from ..render import variant
    return variant.setup()


__all__ = ["UNIT_GLOW", "GroundTruth", "ObjectInTank", "Shot", "absorber", "backend", "object_in_tank",
           "polarizer_sheet", "render_film", "render_stokes", "rendered_spec", "set_threads", "tank_integrator"]
