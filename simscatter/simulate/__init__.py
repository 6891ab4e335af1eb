"""The simulation layer: one shot (spec, material, view, dose) and every scene rendered of it.

:class:`Shot` provides the medium, the placed object and the camera geometry once, builds the
scenes a capture, the oracle's truth (:mod:`.truth`), the separation, validation (:mod:`.rig`) and
the benchmarks need, and renders and traces them through :mod:`simscatter.render`, the only
package that imports Mitsuba and Dr.Jit.
"""
from ..render.groundtruth import GroundTruth
from ..render.scene import polarizer_sheet, tank_integrator  # the benchmarks' scene changes
from ..render.stokes import LUMINANCE, render_film, render_stokes
from ..render.variant import set_threads
from .shot import (
    UNIT_GLOW,
    ObjectInTank,
    Shot,
    absorber,
    develop,
    object_in_tank,
    rendered_spec,
    sensor_noise,
    to_output_size,
)


def backend():
    """The Mitsuba variant in use (set up on first call): :class:`simscatter.render.variant.VariantInfo`."""
    from ..render import variant
    return variant.setup()


def scene_response(spec):
    """(wavelength_nm, response) of the scene camera's spectral response."""
    from ..render.sensor import scene_response as _response
    return _response(spec)


__all__ = ["LUMINANCE", "UNIT_GLOW", "GroundTruth", "ObjectInTank", "Shot", "absorber", "backend", "develop", "object_in_tank",
           "polarizer_sheet", "render_film", "render_stokes", "rendered_spec", "scene_response", "set_threads",
           "tank_integrator", "sensor_noise", "to_output_size"]
