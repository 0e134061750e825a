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

import numpy as np
from foxglove_schemas_protobuf.CameraCalibration_pb2 import CameraCalibration
from foxglove_schemas_protobuf.FrameTransform_pb2 import FrameTransform

from datagen.camera.camera import CameraSpec
from expert.world import WorldView

WORLD, EGO = "world", "ego"
_IDENTITY = (1.0, 0.0, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0, 1.0)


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


def _transform(parent: str, child: str, stamp: int, position, rotation: np.ndarray) -> bytes:
    tf = FrameTransform(parent_frame_id=parent, child_frame_id=child)
    tf.timestamp.FromNanoseconds(stamp)
    tf.translation.x, tf.translation.y, tf.translation.z = (float(c) for c in position)
    r = tf.rotation
    r.x, r.y, r.z, r.w = quaternion(rotation)
    return tf.SerializeToString()


def transforms(view: WorldView, cameras: dict[str, CameraSpec], stamp: int) -> list[bytes]:
    """world -> ego (the ego's pose) and ego -> each camera's optical frame (its mount), stamped
    `stamp`; `cameras` by topic, as the frame rendered them."""
    c, s = math.cos(view.ego.yaw), math.sin(view.ego.yaw)
    yaw = np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])
    out = [_transform(WORLD, EGO, stamp, (view.ego.x, view.ego.y, 0.0), yaw)]
    for topic, spec in cameras.items():
        mount = spec.ego_pose()  # rows: the camera's axes in the ego frame
        out.append(_transform(EGO, frame_id(topic), stamp, mount.position, mount.rotation.T))
    return out


def calibration(topic: str, spec: CameraSpec, stamp: int) -> bytes:
    """The camera's pinhole model as a foxglove.CameraCalibration in its optical frame."""
    k = spec.intrinsics
    msg = CameraCalibration(
        frame_id=frame_id(topic),
        width=spec.width,
        height=spec.height,
        distortion_model="plumb_bob",
        D=[0.0] * 5,
        K=k.flatten().tolist(),
        R=_IDENTITY,
        P=np.hstack([k, np.zeros((3, 1))]).flatten().tolist(),
    )
    msg.timestamp.FromNanoseconds(stamp)
    return msg.SerializeToString()
