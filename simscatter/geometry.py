"""The rig's geometry in the tank frame (numpy only): the backdrop behind the tank, the object placed
about the tank centre (the camera outside the front wall: :mod:`simscatter.camera`).

World frame = tank frame: origin at the tank centre, +y up, +z towards the camera, metres.
"""
from __future__ import annotations

import numpy as np
import trimesh

from .config import SceneSpec

AIR_IOR = 1.000277
BACKDROP_IOR = 1.5
#: the ids of the rig's shapes in every scene (render/scene.py builds them; the integrators and the
#: ground-truth trace look the shapes up by them)
OBJECT_ID, WATER_ID, GLASS_ID, BACKDROP_ID, CEILING_ID = "object", "tank_water", "tank_glass", "backdrop", "ceiling"


def place_object(mesh: trimesh.Trimesh, rotation: np.ndarray, offset_m) -> trimesh.Trimesh:
    """Rotate a normalised mesh about the tank centre and move it by ``offset_m``."""
    m = np.eye(4)
    m[:3, :3] = rotation
    m[:3, 3] = offset_m
    out = mesh.copy()
    out.vertex_normals = mesh.vertex_normals  # a copy drops stored normals (subdivided, scanned)
    out.apply_transform(m)                    # ...which this then rotates with the mesh
    return out


def backdrop_geometry(spec: SceneSpec) -> tuple[float, float]:
    """(z of the backdrop plane, half size of the square backdrop) [m]: ``gap_m`` behind the back
    wall's outer face, large enough to fill every view through the tank."""
    ho = 0.5 * np.array([spec.tank.inner_width_m, spec.tank.inner_height_m, spec.tank.inner_depth_m]) \
        + spec.tank.wall_thickness_m
    return -(float(ho[2]) + spec.backdrop.gap_m), 4.0 * float(ho.max()) + 2.0 * spec.backdrop.gap_m
