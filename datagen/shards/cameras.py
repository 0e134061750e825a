"""Where each camera is and how it projects, as Foxglove reads it: the `/tf` tree and one
`foxglove.CameraCalibration` per camera topic.

The tree, published whole every recorded frame at the frame's log time (so every image's frame
reaches `world` at that image's own stamp, also the augmented camera's, whose mount moves from one
segment to the next):

    world (x east, y north, z up)
      -> ego        the ego's pose: its footprint centre on the ground, x forward, y left (REP-103)
        -> front, front_aug, rear   one frame per camera topic, named as its images' frame_id

A camera's frame is an optical frame (x right, y down, z along the optical axis), the frame a
CameraCalibration's projection takes points in, placed and turned as `CameraSpec.ego_pose` places
the renderer's own camera; its calibration is the renderer's exact pinhole model (no distortion,
pixel centres on integer coordinates, as OpenCV and ROS count them). So Foxglove projects a
`/scene` box onto an image where the renderer drew it.
"""

from __future__ import annotations

import math
from functools import lru_cache

import numpy as np
from foxglove_schemas_protobuf.CameraCalibration_pb2 import CameraCalibration
from foxglove_schemas_protobuf.FrameTransform_pb2 import FrameTransform

from datagen.camera.camera import CameraSpec
from expert.world import WorldView

WORLD, EGO = "world", "ego"
_IDENTITY = (1.0, 0.0, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0, 1.0)
_NO_DISTORTION = (0.0,) * 5  # plumb_bob's k1, k2, p1, p2, k3


def frame_id(topic: str) -> str:
    """The frame of a camera topic's images: its last part (`/camera/front` -> `front`)."""
    return topic.rsplit("/", 1)[-1]


def calibration_topic(topic: str) -> str:
    """Where a camera topic's calibration is published (Foxglove's image panel pairs the two by the
    prefix they share)."""
    return f"{topic}/calibration"


def quaternion(rotation: np.ndarray) -> tuple[float, float, float, float]:
    """The unit quaternion (x, y, z, w), w >= 0, of a 3x3 rotation matrix (Shepperd's method: it
    divides by the largest of the four candidates, so no branch loses precision)."""
    m = np.asarray(rotation, dtype=float)
    trace = m[0, 0] + m[1, 1] + m[2, 2]
    if trace > max(m[0, 0], m[1, 1], m[2, 2]):
        s = 2.0 * math.sqrt(1.0 + trace)
        q = ((m[2, 1] - m[1, 2]) / s, (m[0, 2] - m[2, 0]) / s, (m[1, 0] - m[0, 1]) / s, s / 4)
    else:
        i = int(np.argmax(np.diag(m)))
        j, k = (i + 1) % 3, (i + 2) % 3
        s = 2.0 * math.sqrt(1.0 + m[i, i] - m[j, j] - m[k, k])
        v = [0.0, 0.0, 0.0]
        v[i], v[j], v[k] = s / 4, (m[j, i] + m[i, j]) / s, (m[k, i] + m[i, k]) / s
        q = (*v, (m[k, j] - m[j, k]) / s)
    sign = -1.0 if q[3] < 0 else 1.0  # q and -q are the same turn: give the one with w >= 0
    return tuple(sign * float(c) for c in q)


@lru_cache(maxsize=64)  # a frame's few cameras, and the augmented one's last segments
def _mount(spec: CameraSpec) -> tuple[tuple[float, ...], tuple[float, float, float, float]]:
    """The camera's optical frame in the ego frame: its position and rotation (the rows of the
    renderer's pose are the camera's axes in the ego frame, so its transpose turns camera to ego)."""
    pose = spec.ego_pose()
    return tuple(float(c) for c in pose.position), quaternion(pose.rotation.T)


def _transform(parent: str, child: str, stamp: int, position, rotation) -> bytes:
    tf = FrameTransform(parent_frame_id=parent, child_frame_id=child)
    tf.timestamp.FromNanoseconds(stamp)
    tf.translation.x, tf.translation.y, tf.translation.z = position
    r = tf.rotation
    r.x, r.y, r.z, r.w = rotation
    return tf.SerializeToString()


def transforms(view: WorldView, cameras: dict[str, CameraSpec], stamp: int) -> list[bytes]:
    """world -> ego (the ego's pose) and ego -> each camera's optical frame (its mount), stamped
    `stamp`; `cameras` by topic, as the frame rendered them."""
    ego = view.ego
    turn = (0.0, 0.0, math.sin(ego.yaw / 2), math.cos(ego.yaw / 2))  # about z; w >= 0 for |yaw| <= pi
    out = [_transform(WORLD, EGO, stamp, (ego.x, ego.y, 0.0), turn)]
    for topic, spec in cameras.items():
        out.append(_transform(EGO, frame_id(topic), stamp, *_mount(spec)))
    return out


@lru_cache(maxsize=8)
def _pinhole(spec: CameraSpec) -> tuple[list[float], list[float]]:
    """K and P, row-major, of the camera's pinhole model."""
    k = spec.intrinsics
    return k.flatten().tolist(), np.hstack([k, np.zeros((3, 1))]).flatten().tolist()


def calibration(topic: str, spec: CameraSpec, stamp: int) -> bytes:
    """The camera's pinhole model as a foxglove.CameraCalibration in its optical frame."""
    k, p = _pinhole(spec)
    msg = CameraCalibration(
        frame_id=frame_id(topic), width=spec.width, height=spec.height, distortion_model="plumb_bob",
        D=_NO_DISTORTION, K=k, R=_IDENTITY, P=p,
    )  # fmt: skip
    msg.timestamp.FromNanoseconds(stamp)
    return msg.SerializeToString()
