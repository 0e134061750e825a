"""The pinhole camera: intrinsics from size and field of view, extrinsics from a mount on the ego.

Frames. World: x east, y north, z up. Ego: origin at the ego's footprint centre on the ground,
x forward, y left, z up. Camera: OpenCV's, x right, y down, z along the optical axis, so a
point (X, Y, Z) lands on pixel (f X / Z + cx, f Y / Z + cy). Pixel centres sit on integer
coordinates (OpenCV's drawing convention), so the optical axis of a W-pixel-wide image lands on
u = (W - 1) / 2, exactly between the two middle columns when W is even.

The default mount is the public CARLA data's (TransFuser++, CarLLaVA): 1.5 m behind the ego's
centre, 2.0 m above the ground, looking straight ahead, 110 degrees horizontal field of view.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, replace

import numpy as np


@dataclass(frozen=True, slots=True)
class CameraSpec:
    """Image size, horizontal field of view (degrees) and the mount on the ego.

    `x, y, z` place the camera in the ego frame (metres); `yaw` turns it left (radians, counter-
    clockwise seen from above), `pitch` tilts it up (radians; negative looks down). `near` is the
    near clipping plane and `far` the distance beyond which nothing is drawn.
    """

    width: int = 512
    height: int = 256
    fov: float = 110.0
    x: float = -1.5
    y: float = 0.0
    z: float = 2.0
    yaw: float = 0.0
    pitch: float = 0.0
    near: float = 0.5
    far: float = 120.0

    def __post_init__(self) -> None:
        if self.width < 8 or self.height < 8:
            raise ValueError(f"camera image {self.width}x{self.height} is too small")
        if not 1.0 <= self.fov < 179.0:
            raise ValueError(f"camera field of view {self.fov} must lie in [1, 179) degrees")
        if not 0.0 < self.near < self.far:
            raise ValueError(f"camera near {self.near} and far {self.far} planes must satisfy 0 < near < far")

    @property
    def focal(self) -> float:
        """Focal length in pixels (square pixels: the same horizontally and vertically)."""
        return self.width / 2.0 / math.tan(math.radians(self.fov) / 2.0)

    @property
    def cx(self) -> float:
        return (self.width - 1) / 2.0

    @property
    def cy(self) -> float:
        return (self.height - 1) / 2.0

    @property
    def intrinsics(self) -> np.ndarray:
        """The 3x3 matrix K of the pinhole model."""
        f = self.focal
        return np.array([[f, 0.0, self.cx], [0.0, f, self.cy], [0.0, 0.0, 1.0]])

    def resized(self, width: int, height: int) -> CameraSpec:
        """The same camera at another image size (same horizontal field of view)."""
        return replace(self, width=width, height=height)

    def pose(self, ego_x: float, ego_y: float, ego_yaw: float) -> CameraPose:
        """Where this camera is in the world when the ego's footprint centre is at (ego_x, ego_y)."""
        c, s = math.cos(ego_yaw), math.sin(ego_yaw)
        position = np.array([ego_x + c * self.x - s * self.y, ego_y + s * self.x + c * self.y, self.z])
        return CameraPose.looking(position, ego_yaw + self.yaw, self.pitch)

    def ego_pose(self) -> CameraPose:
        """The camera's pose in the ego frame itself (as if the ego stood at the world origin)."""
        return self.pose(0.0, 0.0, 0.0)

    def project_ego(self, points: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Pixels (N, 2) and depths (N,) of ego-frame points (N, 2) on the ground or (N, 3).

        Depth is the distance along the optical axis; a point with depth <= 0 is behind the camera
        and its pixel meaningless.
        """
        return self.ego_pose().project(self, points)


@dataclass(frozen=True, slots=True)
class CameraPose:
    """A camera's rotation (world -> camera, rows are the camera's x, y, z axes) and position."""

    rotation: np.ndarray  # (3, 3)
    position: np.ndarray  # (3,)

    @staticmethod
    def looking(position: np.ndarray, yaw: float, pitch: float) -> CameraPose:
        """The pose of a camera at `position` whose optical axis points along `yaw`, tilted up by `pitch`."""
        cy, sy, cp, sp = math.cos(yaw), math.sin(yaw), math.cos(pitch), math.sin(pitch)
        # Rows: camera x (right = -left), camera y (down = -up), camera z (forward); up = forward x left.
        rotation = np.array([[sy, -cy, 0.0], [cy * sp, sy * sp, -cp], [cy * cp, sy * cp, sp]])
        return CameraPose(rotation, np.asarray(position, dtype=float))

    @property
    def forward(self) -> np.ndarray:
        return self.rotation[2]

    def to_camera(self, points: np.ndarray) -> np.ndarray:
        """World points (..., 3) in the camera frame (..., 3)."""
        return (np.asarray(points, dtype=float) - self.position) @ self.rotation.T

    def project(self, spec: CameraSpec, points: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Pixels (N, 2) and depths (N,) of world points (N, 2) on the ground or (N, 3)."""
        pts = np.asarray(points, dtype=float)
        if pts.shape[-1] == 2:
            pts = np.concatenate([pts, np.zeros(pts.shape[:-1] + (1,))], axis=-1)
        cam = self.to_camera(pts)
        z = cam[..., 2]
        safe = np.where(np.abs(z) > 1e-9, z, 1e-9)
        f = spec.focal
        uv = np.stack([f * cam[..., 0] / safe + spec.cx, f * cam[..., 1] / safe + spec.cy], axis=-1)
        return uv, z

    def horizon_row(self, spec: CameraSpec) -> float:
        """The image row of the horizon (exact for a camera without roll)."""
        forward = self.forward
        pitch = math.asin(max(-1.0, min(1.0, float(forward[2]))))
        return spec.cy + spec.focal * math.tan(pitch)


FRONT_CAMERA = CameraSpec()
# The low-resolution rear view of the paper's C2T1 configuration: half a metre behind the front
# camera's mount, looking backwards (what `datagen collect --rear` records).
REAR_CAMERA = CameraSpec(width=256, height=128, fov=110.0, x=-2.0, yaw=math.pi)
