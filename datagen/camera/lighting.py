"""The light model of the synthetic camera: sun and sky shading, the ego's headlights, lit lamps
and fog, for upright faces (`face_colours`), for the ground layers (`ground_colours`) and, per
pixel, for the flat ground under fog or at night (`ground_pass`), with the sky behind it all
(`background`). One set of constants for every surface, so the ground and the faces agree.
"""

from __future__ import annotations

import functools
import math

import numpy as np

from datagen.camera.camera import CameraSpec
from datagen.camera.faces import GROUND_LAYERS, TWO_SIDED, Faces
from datagen.camera.models import LIT, SIGNAL_LAMPS, Role
from datagen.camera.weather import Weather
from expert.geometry import world_to_frame
from expert.world import WorldView

GROUND_BASE = {
    "road": (80, 80, 82),
    "sidewalk": (150, 152, 152),
    "kerb": (190, 190, 190),
    "yellow": (40, 180, 225),
    "white": (222, 222, 222),
    "shadow": (34, 34, 36),
}
WET = {"road": 0.6, "sidewalk": 0.8, "kerb": 0.85, "yellow": 0.85, "white": 0.82, "shadow": 1.0}
HEADLIGHT_GAIN = 0.85  # the low beams' light at full strength, on the ground and on faces
FOG_DENSITY = 3.0  # fog hides this many e-foldings of contrast at the weather's fog distance
LIT_FOG = 0.6  # a lit lamp shows through fog this much better
SKY_FILL = 0.08  # light from the sky on faces turned up (per unit of the normal's z)
TWO_SIDED_SUN = 0.45  # the share of the sun on a two-sided face (a leaf, a sign), either side
GROUND_BOOST = 0.05  # the ground's extra light by day (an upward face sees the whole sky)
LAYER_MATERIALS = [material for _, material in GROUND_LAYERS]

LIT_TABLE = np.zeros((len(Role), 3))
for _role, _bgr in LIT.items():
    LIT_TABLE[_role] = _bgr
LIT_FAR = LIT_TABLE.copy()  # far away, where a signal's lamp is left out, its halo takes the lamp's colour
for _lamp, _halo in SIGNAL_LAMPS:
    LIT_FAR[_halo] = LIT[_lamp]


def sky_light(w: Weather) -> float:
    """The ambient and sun light on an upward face."""
    return w.ambient + w.sun_strength * max(0.0, w.sun[2])


def fog_alpha(dist, fog_distance: float):
    """How much of the fog colour covers something `dist` metres from the camera."""
    return 1.0 - np.exp(-FOG_DENSITY * dist / fog_distance)


def ground_light(w: Weather) -> float:
    """The light on an upward face; at night the ground pass applies it per pixel instead."""
    return 1.0 if w.night else sky_light(w) + GROUND_BOOST


# The per-camera and per-weather images and colours below are pure functions of their arguments,
# worked out once per process (every renderer, every route) and shared read-only.
@functools.lru_cache(maxsize=64)
def ground_colours(w: Weather) -> tuple[tuple[float, float, float], ...]:
    """One BGR colour per ground layer (GROUND_LAYERS, then shadows) in this weather."""
    light = ground_light(w)
    out = []
    for material in LAYER_MATERIALS:
        c = np.array(GROUND_BASE[material]) * np.array(w.tint) * light * (WET[material] if w.wet else 1.0)
        out.append(tuple(float(v) for v in np.clip(c, 0, 255)))
    return tuple(out)  # shared by every caller: immutable


def face_colours(
    faces: Faces, sel, emit, item, near, dist, centres, view: WorldView, w: Weather
) -> np.ndarray:
    """Final BGR per upright face: shaded by the sun and the sky, lit by the headlights at night,
    glowing where it is a lit lamp (far away, where a signal's lamp is left out, its halo takes
    the lamp's colour), and faded into the fog by its item's distance (`dist`, per face) from the
    face's camera."""
    rows = faces.f[sel]
    n = rows[:, 12:15]
    sun = np.asarray(w.sun) / math.sqrt(sum(c * c for c in w.sun))
    two_sided = (faces.flags[sel] & TWO_SIDED) > 0
    shade = w.ambient + w.sun_strength * np.maximum(n @ sun, 0.0) + SKY_FILL * n[:, 2]
    shade[two_sided] = w.ambient + TWO_SIDED_SUN * w.sun_strength
    if w.night:
        ego = view.ego
        fx, fy = math.cos(ego.yaw), math.sin(ego.yaw)
        local = world_to_frame(centres[item, :2], ego.x, ego.y, ego.yaw)
        toward = np.where(two_sided, 0.7, np.maximum(-(n[:, 0] * fx + n[:, 1] * fy), 0.0))
        shade = shade + HEADLIGHT_GAIN * headlight(local) * (0.3 + 0.7 * toward)
    col = rows[:, 15:18] * (np.asarray(w.tint) * shade[:, None])
    if emit.any():
        e = emit[:, None]
        role = faces.role[sel]
        glow = np.where(near[:, None], LIT_TABLE[role], LIT_FAR[role])
        col = col * (1 - e) + glow * e
    if w.fog_distance:
        alpha = fog_alpha(dist, w.fog_distance)
        alpha = np.where(emit > 0, alpha * LIT_FOG, alpha)[:, None]
        col = col * (1 - alpha) + np.asarray(w.fog_colour) * alpha
    return np.clip(col, 0, 255).astype(np.uint8)


def headlight(points: np.ndarray) -> np.ndarray:
    """The ego's low beams on ground points (N, 2) in the ego frame, in [0, 1]: a beam from the
    front bumper, about 2.6 m wide there and widening ahead, with soft edges, fading with distance."""
    x, y = points[..., 0], points[..., 1]
    d = np.maximum(x - 2.2, 0.0)
    half = 1.3 + 0.34 * d
    edge = np.clip((1.6 * half - np.abs(y)) / (0.6 * half), 0.0, 1.0)
    start = np.clip((x - 0.2) / 2.5, 0.0, 1.0)
    return edge * start / (1.0 + (d / 18.0) ** 2)


@functools.lru_cache(maxsize=64)
def background(spec: CameraSpec, w: Weather) -> np.ndarray:
    """The sky gradient above the horizon and the bare ground below it (stars at night); the
    horizon row depends on the camera's pitch alone, never on where the ego is or faces."""
    horizon, light = spec.ego_pose().horizon_row(spec), ground_light(w)
    h, width = spec.height, spec.width
    rows = np.arange(h, dtype=float)
    t = np.clip(rows / max(horizon, 1.0), 0.0, 1.0)[:, None] ** 0.7
    sky = np.asarray(w.sky_top) * (1 - t) + np.asarray(w.sky_horizon) * t
    ground = np.clip(np.asarray(w.ground) * np.asarray(w.tint) * light, 0, 255)
    col = np.where((rows >= horizon)[:, None], ground, sky)
    img = np.repeat(col[:, None, :], width, axis=1).astype(np.uint8)
    if w.night:
        rng = np.random.default_rng(spec.width * 7 + spec.height)
        n = spec.width * spec.height // 900
        ys = rng.integers(0, max(1, int(horizon * 0.8)), n)
        img[ys, rng.integers(0, width, n)] = rng.integers(90, 200, (n, 1))
    img.flags.writeable = False
    return img


@functools.lru_cache(maxsize=64)
def ground_pass(spec: CameraSpec, w: Weather) -> tuple[int, np.ndarray, np.ndarray] | None:
    """The per-pixel multiply and add images that put fog and headlights on the flat ground.

    Only the rows below the horizon are covered; above it the sky already wears the weather.
    """
    if not w.fog_distance and not w.night:
        return None
    pose = spec.ego_pose()
    row0 = int(max(0, min(spec.height - 1, math.floor(pose.horizon_row(spec)))))
    v, u = np.mgrid[row0 : spec.height, 0 : spec.width].astype(float)
    f = spec.focal
    rays = np.stack([(u - spec.cx) / f, (v - spec.cy) / f, np.ones_like(u)], axis=-1) @ pose.rotation
    down = rays[..., 2] < -1e-6
    t = np.where(down, -pose.position[2] / np.where(down, rays[..., 2], -1.0), 0.0)
    hit = pose.position[:2] + rays[..., :2] * t[..., None]
    mul = np.ones(u.shape)
    if w.night:
        light = sky_light(w) + HEADLIGHT_GAIN * np.where(down, headlight(hit), 0.0)
        mul = np.clip(light, 0.0, 1.0)
    alpha = np.zeros(u.shape)
    if w.fog_distance:
        dist = t * np.linalg.norm(rays, axis=-1)
        alpha = np.where(down, fog_alpha(dist, w.fog_distance), 1.0)
    m = np.clip(255.0 * (mul * (1 - alpha))[..., None] * np.ones(3), 0, 255).astype(np.uint8)
    a = np.clip(alpha[..., None] * np.asarray(w.fog_colour), 0, 255).astype(np.uint8)
    m.flags.writeable = a.flags.writeable = False
    return row0, m, a
