"""The rig's geometry in the tank frame (numpy only): the pinhole camera outside the front wall,
the backdrop behind the tank, the object placed about the tank centre.

World frame = tank frame: origin at the tank centre, +y up, +z towards the camera, metres.
"""
from __future__ import annotations

import dataclasses
from dataclasses import dataclass

import numpy as np
import trimesh

from .config import SceneSpec

AIR_IOR = 1.000277
BACKDROP_IOR = 1.5
#: the ids of the rig's shapes in every scene (render/scene.py builds them; the integrators and the
#: ground-truth trace look the shapes up by them)
OBJECT_ID, WATER_ID, GLASS_ID, BACKDROP_ID, CEILING_ID = "object", "tank_water", "tank_glass", "backdrop", "ceiling"


@dataclass(frozen=True)
class CameraGeometry:
    """Pinhole camera outside the front wall. Camera frame: x right, y up, z towards the camera."""
    origin_m: tuple
    right: tuple
    up: tuple
    forward: tuple
    fov_x_deg: float
    width_px: int
    height_px: int
    focal_length_px: float

    def intrinsics(self) -> dict:
        return {"fx_px": self.focal_length_px, "fy_px": self.focal_length_px,
                "cx_px": self.width_px / 2.0, "cy_px": self.height_px / 2.0,
                "width_px": self.width_px, "height_px": self.height_px, "fov_x_deg": self.fov_x_deg}

    def world_to_camera(self) -> np.ndarray:
        """4x4 matrix taking world points (m) to the camera frame (x right, y up, z to the camera)."""
        rot = np.array([self.right, self.up, [-c for c in self.forward]])
        m = np.eye(4)
        m[:3, :3] = rot
        m[:3, 3] = -rot @ np.asarray(self.origin_m)
        return m

    def to_dict(self) -> dict:
        d = dataclasses.asdict(self)
        d["world_to_camera"] = self.world_to_camera().tolist()
        d["intrinsics"] = self.intrinsics()
        return d


def camera_geometry(spec: SceneSpec) -> CameraGeometry:
    cam, tank = spec.camera, spec.tank
    z = 0.5 * tank.inner_depth_m + tank.wall_thickness_m + cam.standoff_m
    pitch_mm = cam.sensor_width_mm / spec.width_px  # effective pitch of one output pixel
    return CameraGeometry(origin_m=(0.0, 0.0, z), right=(1.0, 0.0, 0.0), up=(0.0, 1.0, 0.0),
                          forward=(0.0, 0.0, -1.0), fov_x_deg=cam.fov_x_deg, width_px=spec.width_px,
                          height_px=spec.height_px, focal_length_px=cam.focal_length_mm / pitch_mm)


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
