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
from google.protobuf.timestamp_pb2 import Timestamp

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


def stamped(unstamped: bytes, stamp: int) -> bytes:
    """A serialised message whose field 1 is its timestamp (FrameTransform, CameraCalibration),
    given without it, with that timestamp set to `stamp` ns: byte for byte what the message with it
    serialises to (protobuf writes fields in order), so a message that changes from frame to frame
    only in its stamp is serialised once."""
    return _timestamp_field(stamp) + unstamped


@lru_cache(maxsize=1)  # every message of a frame carries the frame's stamp
def _timestamp_field(stamp: int) -> bytes:
    ts = Timestamp()
    ts.FromNanoseconds(stamp)
    data = ts.SerializeToString()  # at most 17 bytes: its length is one byte
    return b"\n" + bytes((len(data),)) + data


def _transform(parent: str, child: str, position, rotation) -> bytes:
    """An unstamped FrameTransform: child's origin at `position`, turned by quaternion `rotation`."""
    tf = FrameTransform(parent_frame_id=parent, child_frame_id=child)
    tf.translation.x, tf.translation.y, tf.translation.z = position
    r = tf.rotation
    r.x, r.y, r.z, r.w = rotation
    return tf.SerializeToString()


@lru_cache(maxsize=64)  # a frame's few cameras, and the augmented one's last segments
def _mount(child: str, spec: CameraSpec) -> bytes:
    """ego -> the camera's optical frame, unstamped: the rows of the renderer's pose are the
    camera's axes in the ego frame, so its transpose turns camera coordinates into the ego's."""
    pose = spec.ego_pose()
    return _transform(EGO, child, tuple(float(c) for c in pose.position), quaternion(pose.rotation.T))


def transforms(view: WorldView, cameras: dict[str, CameraSpec], stamp: int) -> list[bytes]:
    """world -> ego (the ego's pose) and ego -> each camera's optical frame (its mount), stamped
    `stamp`; `cameras` by topic, as the frame rendered them."""
    ego = view.ego
    turn = (0.0, 0.0, math.sin(ego.yaw / 2), math.cos(ego.yaw / 2))  # about z; w >= 0 for |yaw| <= pi
    out = [stamped(_transform(WORLD, EGO, (ego.x, ego.y, 0.0), turn), stamp)]
    for topic, spec in cameras.items():
        out.append(stamped(_mount(frame_id(topic), spec), stamp))
    return out


@lru_cache(maxsize=8)
def _pinhole(topic: str, spec: CameraSpec) -> bytes:
    """The unstamped CameraCalibration of a camera topic."""
    k = spec.intrinsics
    return CameraCalibration(
        frame_id=frame_id(topic), width=spec.width, height=spec.height, distortion_model="plumb_bob",
        D=_NO_DISTORTION, K=k.flatten().tolist(), R=_IDENTITY,
        P=np.hstack([k, np.zeros((3, 1))]).flatten().tolist(),
    ).SerializeToString()  # fmt: skip


def calibration(topic: str, spec: CameraSpec, stamp: int) -> bytes:
    """The camera's pinhole model as a foxglove.CameraCalibration in its optical frame."""
    return stamped(_pinhole(topic, spec), stamp)
