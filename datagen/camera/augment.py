"""Camera augmentation in the manner of TransFuser++ and CarLLaVA: a second camera shifted sideways
and turned, with the transform recorded so that labels can be moved into its frame.

A model trained only on the expert's centred, aligned view never sees what it looks like to be
off the lane or at an angle, so it cannot learn to recover. The augmented view shows the scene
from a camera up to 1.5 m to the side and turned up to 20 degrees; its labels (path, waypoints,
target points) say how to get back. The shift is drawn anew for every SEGMENT_FRAMES recorded
frames of a route (2 s at 5 Hz), so a route shows some twenty offsets rather than one: recovery
is learnt from a spread of offsets in every kind of scene. Within a segment the shift holds, so a
frame and the one before it (C1T2) are seen from the same camera, and the renderer's per-camera
fog and night images are worked out once per segment, not per frame.

Offset and turn are drawn uniformly. Tried and not kept: triangular draws over the same ranges,
peaked at zero. On the demo's data (tiny CNN, 2,500 steps, seeds 0 / 1) they lowered the held-out
error at 1 s from 0.52 / 0.64 m to 0.42 / 0.49 m (the point 1 s ahead put 0.23 m to the side where
the expert drove straight on, against 0.33 m: a model that must read its heading off the image
reads it more finely near zero when most views are nearly aligned), and drove far worse on the 16
eval routes: DS(B2D) 54.3 / 37.3 with the creep rule against 64.3 / 62.9, 11 / 15 collisions against
9 / 7. The large offsets, which the held-out frames of the front camera never show, are what teach
the recovery the closed loop needs.

Convention (exact, by construction): the shifted camera is the camera of a virtual ego standing
at (0, lateral) in the real ego frame, turned by `yaw`, with the same mount. The virtual ego's
frame is "that camera's ego-like frame": `CameraShift.to_frame` moves ego-frame label points into
it, and projecting those with the original camera spec gives the same pixels as projecting the
original points with `CameraShift.camera(spec)`. (TF++ turns the camera about its own mount and
the labels about the ego centre, a mismatch of up to 1.5 m * sin 20 deg; here the two agree.)
"""

from __future__ import annotations

import math
from dataclasses import dataclass, replace

import numpy as np

from datagen.camera.camera import CameraSpec

MAX_LATERAL = 1.5  # metres, CarLLaVA
MAX_YAW_DEG = 20.0
SEGMENT_FRAMES = 10  # recorded frames that share one shift


@dataclass(frozen=True, slots=True)
class CameraShift:
    """The augmented camera's offset: `lateral` metres to the left (negative: right) and `yaw`
    radians turned to the left, of a virtual ego carrying the same camera mount."""

    lateral: float = 0.0
    yaw: float = 0.0

    def camera(self, spec: CameraSpec) -> CameraSpec:
        """The shifted camera as a mount on the real ego."""
        c, s = math.cos(self.yaw), math.sin(self.yaw)
        return replace(
            spec,
            x=c * spec.x - s * spec.y,
            y=self.lateral + s * spec.x + c * spec.y,
            yaw=spec.yaw + self.yaw,
        )

    def to_frame(self, points: np.ndarray) -> np.ndarray:
        """Ego-frame points (N, 2) or (N, 3) in the shifted camera's ego-like frame (z unchanged)."""
        return to_frames(points, self.lateral, self.yaw)

    def from_frame(self, points: np.ndarray) -> np.ndarray:
        """The inverse of `to_frame`: points of the shifted frame back in the real ego frame."""
        p = np.array(points, dtype=float)
        c, s = math.cos(self.yaw), math.sin(self.yaw)
        out = p.copy()
        out[..., 0] = c * p[..., 0] - s * p[..., 1]
        out[..., 1] = s * p[..., 0] + c * p[..., 1] + self.lateral
        return out

    def to_dict(self) -> dict[str, float]:
        """For the shard's records: lateral metres and yaw in radians and degrees."""
        return {"lateral": self.lateral, "yaw": self.yaw, "yaw_deg": math.degrees(self.yaw)}


def to_frames(points: np.ndarray, lateral, yaw) -> np.ndarray:
    """`CameraShift.to_frame` for many frames at once: points (..., N, 2 or 3) moved by shifts whose
    `lateral` and `yaw` broadcast against points[..., 0] (one per frame: shape (F, 1))."""
    p = np.array(points, dtype=float)
    c, s = np.cos(yaw), np.sin(yaw)
    x, y = p[..., 0], p[..., 1] - lateral
    out = p.copy()
    out[..., 0] = c * x + s * y
    out[..., 1] = -s * x + c * y
    return out


def draw_shift(
    seed: int, segment: int = 0, max_lateral: float = MAX_LATERAL, max_yaw_deg: float = MAX_YAW_DEG
) -> CameraShift:
    """The camera shift of one segment of a route, drawn uniformly from the route's seed and the
    segment (the same pair, the same shift, in any process): lateral in [-max_lateral,
    max_lateral] m, yaw in +-max_yaw_deg."""
    rng = np.random.default_rng([int(seed) & 0xFFFFFFFF, 0xCA3E7A, int(segment)])
    lateral = float(rng.uniform(-max_lateral, max_lateral))
    yaw = math.radians(float(rng.uniform(-max_yaw_deg, max_yaw_deg)))
    return CameraShift(lateral, yaw)
