"""Low-poly shapes of everything that moves or stands on the road, and the colours they wear.

A model is a `Template`: faces in a unit frame (x forward in [-0.5, 0.5], y left in [-0.5, 0.5],
z up in [0, 1]) that the renderer scales by each actor's length, width and height, turns by its
yaw and moves to its position, all actors of a frame in one vectorised gather. Each face has a
`Role` that says how it is coloured (the actor's own paint, glass, a lamp that lights when the
actor brakes...) and an `order`: faces are drawn by increasing order within an object, and faces
of one object sharing an order never overlap on screen, so the renderer may fill them in one call.
Parts side by side (a truck's cab and box) carry `flip` (+1 front, -1 rear): the part on the
camera's side is drawn last, whichever way the actor faces.

Colours are stable per actor id (a CRC of the id picks from a palette), so a car keeps its colour
from frame to frame and from run to run.
"""

from __future__ import annotations

from dataclasses import dataclass
from enum import IntEnum
from functools import partial

import numpy as np

from expert.world import ActorKind

K = 4  # vertices per face row: quads, and triangles padded (octagons are cut into three quads)


class Role(IntEnum):
    """How a face gets its colour. Palette roles take the actor's colours, lamps depend on state."""

    FIXED = 0  # the face's own base colour (static scenery)
    BODY = 1  # the actor's paint
    SHIRT = 2
    TROUSERS = 3
    SKIN = 4
    CARGO = 5  # a truck's box: pale colours
    GLASS = 6
    DARK = 7  # tyres, bumpers, frames
    WHITE = 8
    RED = 9
    ORANGE = 10
    GREY = 11
    BROWN = 12
    TAIL = 13  # lights when braking (and dimly at night)
    HEADLAMP = 14  # lights at night
    IND_LEFT = 15  # blink with the backend's indicator bits
    IND_RIGHT = 16
    BAR_RED = 17  # an emergency vehicle's light bar, alternating
    BAR_BLUE = 18
    LAMP_RED = 19  # a traffic light's lamps: lit when the head shows that state
    LAMP_YELLOW = 20
    LAMP_GREEN = 21
    HALO_RED = 22  # the glow around a lit lamp: drawn only while the lamp is lit
    HALO_YELLOW = 23
    HALO_GREEN = 24
    WINDOW = 25  # building glass
    WINDOW_LIT = 26  # building glass lit at night
    STREETLAMP = 27  # a street lamp's bulb: lit at night
    HOUSING = 28  # a signal head's body


# A traffic light's lamps from the top, each with its halo: red, yellow, green.
SIGNAL_LAMPS = (
    (Role.LAMP_RED, Role.HALO_RED),
    (Role.LAMP_YELLOW, Role.HALO_YELLOW),
    (Role.LAMP_GREEN, Role.HALO_GREEN),
)

# Base colours (BGR) of the roles that do not come from a palette.
ROLE_COLOUR = np.zeros((len(Role), 3))
for _role, _bgr in {
    Role.GLASS: (70, 58, 48),
    Role.DARK: (38, 38, 40),
    Role.WHITE: (225, 225, 225),
    Role.RED: (40, 40, 200),
    Role.ORANGE: (20, 110, 245),
    Role.GREY: (120, 120, 120),
    Role.BROWN: (50, 75, 100),
    Role.TAIL: (30, 30, 120),
    Role.HEADLAMP: (190, 195, 200),
    Role.IND_LEFT: (30, 80, 130),
    Role.IND_RIGHT: (30, 80, 130),
    Role.BAR_RED: (30, 30, 120),
    Role.BAR_BLUE: (120, 40, 30),
    Role.LAMP_RED: (25, 25, 55),
    Role.LAMP_YELLOW: (25, 50, 60),
    Role.LAMP_GREEN: (35, 55, 25),
    Role.WINDOW: (95, 80, 68),
    Role.WINDOW_LIT: (95, 80, 68),
    Role.STREETLAMP: (170, 190, 200),
    Role.HOUSING: (30, 32, 34),
}.items():
    ROLE_COLOUR[_role] = _bgr

# What a lit lamp looks like (BGR), used whatever the weather.
LIT = {
    Role.TAIL: (50, 50, 255),
    Role.HEADLAMP: (225, 250, 255),
    Role.IND_LEFT: (0, 170, 255),
    Role.IND_RIGHT: (0, 170, 255),
    Role.BAR_RED: (40, 40, 255),
    Role.BAR_BLUE: (255, 90, 40),
    Role.LAMP_RED: (40, 40, 255),
    Role.LAMP_YELLOW: (0, 200, 255),
    Role.LAMP_GREEN: (120, 255, 40),
    Role.HALO_RED: (40, 40, 170),
    Role.HALO_YELLOW: (10, 130, 170),
    Role.HALO_GREEN: (80, 170, 30),
    Role.WINDOW_LIT: (90, 190, 240),
    Role.STREETLAMP: (140, 220, 255),
}
PALETTE_ROLES = {Role.BODY: 0, Role.SHIRT: 0, Role.CARGO: 0, Role.TROUSERS: 1, Role.SKIN: 2}

SHADOW = -2  # the layer of a template's shadow: a dark ground quad under the actor


class Emit(IntEnum):
    """Which actor state lights a lamp face (per frame, per actor)."""

    NONE = 0
    TAIL = 1
    HEADLAMP = 2
    IND_LEFT = 3
    IND_RIGHT = 4
    BAR_RED = 5
    BAR_BLUE = 6


EMIT_OF_ROLE = {
    Role.TAIL: Emit.TAIL,
    Role.HEADLAMP: Emit.HEADLAMP,
    Role.IND_LEFT: Emit.IND_LEFT,
    Role.IND_RIGHT: Emit.IND_RIGHT,
    Role.BAR_RED: Emit.BAR_RED,
    Role.BAR_BLUE: Emit.BAR_BLUE,
}


@dataclass(frozen=True)
class Template:
    """Faces of one model in the unit frame: verts (T, K, 3), outward normals (T, 3) and per face
    role, order, detail, flip and layer (-1 upright, SHADOW for the shadow quad).

    `detail` faces are drawn only near the camera (small things: lamps, tyres), unless lit.
    """

    verts: np.ndarray
    normal: np.ndarray
    role: np.ndarray
    order: np.ndarray
    detail: np.ndarray
    flip: np.ndarray
    layer: np.ndarray


class _Builder:
    """Collects faces; every face is stored counter-clockwise seen from outside."""

    def __init__(self) -> None:
        self.faces: list[tuple] = []
        self.flip = 0  # the part being built: 0 none, +1 front, -1 rear

    def face(self, pts, outward, role: Role, order: int, detail: bool = False, layer: int = -1) -> None:
        p = np.asarray(pts, dtype=float)
        n = np.cross(p[1] - p[0], p[2] - p[0])
        if n @ np.asarray(outward, dtype=float) < 0:
            p, n = p[::-1].copy(), -n
        self.faces.append((p, n / np.linalg.norm(n), int(role), order, detail, self.flip, layer))

    def shadow(self, grow: float = 0.04) -> None:
        """The actor's shadow: its footprint, a little larger, on the ground."""
        h = 0.5 + grow
        self.face([(h, -h, 0), (h, h, 0), (-h, h, 0), (-h, -h, 0)], (0, 0, 1), Role.DARK, 0, layer=SHADOW)

    def box(
        self, x0, x1, y0, y1, z0, z1, role: Role, order: int, *, top=True, sides=None, top_role=None,
        detail: bool = False,
    ) -> None:  # fmt: skip
        """An axis-aligned box; `sides` overrides the role of the four vertical faces."""
        side = sides if sides is not None else role
        self.frustum((x0, x1, y0, y1), (x0, x1, y0, y1), z0, z1, side, top_role or role, order, top=top,
                     detail=detail)  # fmt: skip

    def frustum(self, bottom, upper, z0, z1, sides: Role, roof: Role, order: int, *, top=True, detail=False):
        """A box whose top rectangle differs from its bottom one (a car's cabin, a cone)."""
        bx0, bx1, by0, by1 = bottom
        tx0, tx1, ty0, ty1 = upper
        lo = [(bx1, by0, z0), (bx1, by1, z0), (bx0, by1, z0), (bx0, by0, z0)]
        hi = [(tx1, ty0, z1), (tx1, ty1, z1), (tx0, ty1, z1), (tx0, ty0, z1)]
        centre = np.mean(lo + hi, axis=0)
        for i in range(4):
            j = (i + 1) % 4
            quad = [lo[i], lo[j], hi[j], hi[i]]
            self.face(quad, np.mean(quad, axis=0) - centre, sides, order, detail)
        if top:
            self.face(hi, (0, 0, 1), roof, order, detail)

    def decal(self, axis: str, a0, a1, z0, z1, role: Role, order: int, at: float, detail=True) -> None:
        """A rectangle on the plane x = at (axis "x", spanning y in [a0, a1]) or y = at (axis "y")."""
        eps = 0.004 if at > 0 else -0.004
        if axis == "x":
            pts = [(at + eps, a0, z0), (at + eps, a1, z0), (at + eps, a1, z1), (at + eps, a0, z1)]
            out = (at, 0, 0)
        else:
            pts = [(a0, at + eps, z0), (a1, at + eps, z0), (a1, at + eps, z1), (a0, at + eps, z1)]
            out = (0, at, 0)
        self.face(pts, out, role, order, detail)

    def lamps(self, axis_at: float, y0: float, y1: float, z0: float, z1: float, role: Role, order: int):
        """A pair of lamps mirrored about the centre line, on the front (at > 0) or rear face."""
        self.decal("x", y0, y1, z0, z1, role, order, axis_at)
        self.decal("x", -y1, -y0, z0, z1, role, order, axis_at)

    def build(self) -> Template:
        cols = list(zip(*self.faces, strict=True))
        return Template(
            verts=np.array(cols[0], dtype=np.float32),
            normal=np.array(cols[1], dtype=np.float32),
            role=np.array(cols[2], dtype=np.int16),
            order=np.array(cols[3], dtype=np.int16),
            detail=np.array(cols[4], dtype=bool),
            flip=np.array(cols[5], dtype=np.int8),
            layer=np.array(cols[6], dtype=np.int16),
        )


def _car(emergency: bool = False, lit: bool = True) -> Template:
    b = _Builder()
    b.shadow()
    b.box(-0.5, 0.5, -0.47, 0.47, 0.0, 0.22, Role.DARK, 0, top=False, detail=True)
    b.box(-0.5, 0.5, -0.5, 0.5, 0.2, 0.56, Role.BODY, 1)
    if lit:
        b.lamps(-0.5, 0.28, 0.46, 0.42, 0.53, Role.TAIL, 2)
        b.decal("x", 0.2, 0.28, 0.42, 0.53, Role.IND_LEFT, 2, -0.5)
        b.decal("x", -0.28, -0.2, 0.42, 0.53, Role.IND_RIGHT, 2, -0.5)
        b.lamps(0.5, 0.26, 0.44, 0.38, 0.5, Role.HEADLAMP, 2)
        b.decal("x", 0.44, 0.5, 0.38, 0.5, Role.IND_LEFT, 2, 0.5)
        b.decal("x", -0.5, -0.44, 0.38, 0.5, Role.IND_RIGHT, 2, 0.5)
    if emergency:
        for side in (0.5, -0.5):
            b.decal("y", -0.45, 0.45, 0.34, 0.44, Role.RED, 2, side)
    b.frustum((-0.38, 0.2, -0.46, 0.46), (-0.3, 0.04, -0.4, 0.4), 0.56, 1.0 if not emergency else 0.92,
              Role.GLASS, Role.BODY, 3)  # fmt: skip
    if emergency:
        b.box(-0.12, 0.0, 0.02, 0.36, 0.92, 1.0, Role.BAR_RED, 4)
        b.box(-0.12, 0.0, -0.36, -0.02, 0.92, 1.0, Role.BAR_BLUE, 4)
    return b.build()


def _truck() -> Template:
    b = _Builder()
    b.shadow()
    b.box(-0.5, 0.5, -0.46, 0.46, 0.0, 0.13, Role.DARK, 0, top=False, detail=True)
    b.flip = -1
    b.box(-0.5, 0.3, -0.5, 0.5, 0.12, 1.0, Role.CARGO, 1)
    b.lamps(-0.5, 0.32, 0.46, 0.14, 0.2, Role.TAIL, 2)
    b.decal("x", 0.22, 0.32, 0.14, 0.2, Role.IND_LEFT, 2, -0.5)
    b.decal("x", -0.32, -0.22, 0.14, 0.2, Role.IND_RIGHT, 2, -0.5)
    b.flip = 1
    b.box(0.32, 0.5, -0.48, 0.48, 0.12, 0.78, Role.BODY, 3)
    b.decal("x", -0.42, 0.42, 0.48, 0.74, Role.GLASS, 4, 0.5)
    b.lamps(0.5, 0.3, 0.44, 0.18, 0.26, Role.HEADLAMP, 4)
    for side in (0.5, -0.5):
        b.decal("y", 0.38, 0.48, 0.48, 0.72, Role.GLASS, 4, side)
    return b.build()


def _bus() -> Template:
    b = _Builder()
    b.shadow()
    b.box(-0.5, 0.5, -0.47, 0.47, 0.0, 0.11, Role.DARK, 0, top=False, detail=True)
    b.box(-0.5, 0.5, -0.5, 0.5, 0.1, 1.0, Role.BODY, 1)
    for side in (0.5, -0.5):
        b.decal("y", -0.46, 0.42, 0.5, 0.86, Role.GLASS, 2, side, detail=False)
    b.decal("x", -0.44, 0.44, 0.42, 0.9, Role.GLASS, 2, 0.5, detail=False)
    b.decal("x", -0.4, 0.4, 0.6, 0.88, Role.GLASS, 2, -0.5)
    b.lamps(-0.5, 0.3, 0.45, 0.14, 0.24, Role.TAIL, 2)
    b.decal("x", 0.2, 0.3, 0.14, 0.24, Role.IND_LEFT, 2, -0.5)
    b.decal("x", -0.3, -0.2, 0.14, 0.24, Role.IND_RIGHT, 2, -0.5)
    b.lamps(0.5, 0.28, 0.44, 0.14, 0.24, Role.HEADLAMP, 2)
    return b.build()


def _rider() -> Template:
    """A bicycle or motorcycle with its rider (SUMO gives one box for both)."""
    b = _Builder()
    b.shadow(0.0)
    b.box(-0.5, 0.5, -0.12, 0.12, 0.12, 0.5, Role.DARK, 0)
    b.decal("x", -0.1, 0.1, 0.38, 0.46, Role.TAIL, 1, -0.5)
    b.box(-0.22, 0.1, -0.3, 0.3, 0.5, 0.84, Role.SHIRT, 2)
    b.box(-0.14, 0.06, -0.15, 0.15, 0.85, 1.0, Role.SKIN, 3)
    return b.build()


def _barrier() -> Template:
    """A white barrier with red stripes."""
    b = _Builder()
    b.shadow()
    b.box(-0.5, 0.5, -0.5, 0.5, 0.0, 1.0, Role.WHITE, 0)
    for axis in ("x", "y"):  # red stripes on all four sides: a barrier may stand either way round
        for side in (0.5, -0.5):
            for a0 in (-0.5, -0.1, 0.3):
                b.decal(axis, a0, a0 + 0.2, 0.25, 0.95, Role.RED, 1, side, detail=False)
    return b.build()


def _sign() -> Template:
    """A construction sign: two legs and an orange panel with a white bar, readable from both sides."""
    b = _Builder()
    for y0 in (-0.5, 0.38):
        b.box(-0.5, 0.5, y0, y0 + 0.12, 0.0, 0.45, Role.DARK, 0)
    b.box(-0.5, 0.5, -0.5, 0.5, 0.45, 1.0, Role.ORANGE, 1)
    for at in (0.5, -0.5):
        b.decal("x", -0.35, 0.35, 0.66, 0.78, Role.WHITE, 2, at, detail=False)
    return b.build()


def _stack(*boxes: tuple, shadow: bool = True) -> Template:
    """A model of boxes stacked bottom to top (drawn in that order, right for a camera above them):
    each (x0, x1, y0, y1, z0, z1, role) or with a top role last."""
    b = _Builder()
    if shadow:
        b.shadow()
    for order, (*bounds, role, top) in enumerate(box if len(box) == 8 else (*box, None) for box in boxes):
        b.box(*bounds, role, order, top_role=top)
    return b.build()


# Walkers: legs, shirt, head; far away a single box. An open car door: a thin panel, paint below
# and a window above. Debris: a heap and a lump on it. Anything else: a box.
_WHOLE = (-0.5, 0.5, -0.5, 0.5)
_walker = partial(
    _stack,
    (-0.25, 0.25, -0.3, 0.3, 0.0, 0.48, Role.TROUSERS),
    (-0.35, 0.35, -0.4, 0.4, 0.48, 0.84, Role.SHIRT),
    (-0.22, 0.22, -0.2, 0.2, 0.86, 1.0, Role.SKIN),
    shadow=False,
)
_far_walker = partial(_stack, (-0.3, 0.3, -0.35, 0.35, 0.0, 1.0, Role.SHIRT), shadow=False)
_door = partial(_stack, (*_WHOLE, 0.2, 0.62, Role.BODY), (*_WHOLE, 0.62, 1.0, Role.GLASS), shadow=False)
_debris = partial(_stack, (*_WHOLE, 0.0, 0.55, Role.BROWN), (-0.3, 0.2, -0.35, 0.25, 0.55, 1.0, Role.GREY))
_generic = partial(_stack, (*_WHOLE, 0.0, 1.0, Role.BROWN, Role.GREY))


def _cone() -> Template:
    """A traffic cone: an orange tapered body with a white band, on a dark foot."""
    b = _Builder()
    b.box(-0.5, 0.5, -0.5, 0.5, 0.0, 0.06, Role.DARK, 0)
    b.frustum((-0.4, 0.4, -0.4, 0.4), (-0.07, 0.07, -0.07, 0.07), 0.06, 1.0, Role.ORANGE, Role.ORANGE, 1)
    b.frustum((-0.27, 0.27, -0.27, 0.27), (-0.19, 0.19, -0.19, 0.19), 0.42, 0.66, Role.WHITE, Role.WHITE, 2,
              top=False)  # fmt: skip
    return b.build()


def _far_car() -> Template:
    """A car far away, where its parts are a pixel or two: one box, lamps only when lit."""
    b = _Builder()
    b.shadow()
    b.box(-0.5, 0.5, -0.5, 0.5, 0.0, 0.8, Role.BODY, 0)
    b.lamps(-0.5, 0.28, 0.46, 0.42, 0.53, Role.TAIL, 1)
    b.lamps(0.5, 0.26, 0.44, 0.38, 0.5, Role.HEADLAMP, 1)
    return b.build()


class Model(IntEnum):
    """The model drawn for an actor or obstacle; also the index into `TEMPLATES`."""

    CAR = 0
    TRUCK = 1
    BUS = 2
    RIDER = 3
    EMERGENCY = 4
    WALKER = 5
    PARKED_CAR = 6
    BARRIER = 7
    SIGN = 8
    DOOR = 9
    DEBRIS = 10
    BOX = 11
    CONE = 12
    FAR_CAR = 13  # level-of-detail stand-ins beyond ACTOR_LOD_DISTANCE
    FAR_WALKER = 14


TEMPLATES: tuple[Template, ...] = (
    _car(),
    _truck(),
    _bus(),
    _rider(),
    _car(emergency=True),
    _walker(),
    _car(lit=False),
    _barrier(),
    _sign(),
    _door(),
    _debris(),
    _generic(),
    _cone(),
    _far_car(),
    _far_walker(),
)
ACTOR_LOD_DISTANCE = 50.0
# The model drawn instead beyond ACTOR_LOD_DISTANCE (itself where there is no simpler one).
FAR_MODEL = np.arange(len(TEMPLATES))
FAR_MODEL[[Model.CAR, Model.EMERGENCY, Model.PARKED_CAR]] = Model.FAR_CAR
FAR_MODEL[Model.WALKER] = Model.FAR_WALKER

KIND_MODEL = {
    ActorKind.CAR: Model.CAR,
    ActorKind.TRUCK: Model.TRUCK,
    ActorKind.BUS: Model.BUS,
    ActorKind.MOTORCYCLE: Model.RIDER,
    ActorKind.BICYCLE: Model.RIDER,
    ActorKind.EMERGENCY: Model.EMERGENCY,
    ActorKind.WALKER: Model.WALKER,
}
# StaticObstacle.kind -> model; car-like kinds are parked cars, anything unknown a plain box.
OBSTACLE_MODEL = {
    "cone": Model.CONE,
    "barrier": Model.BARRIER,
    "sign": Model.SIGN,
    "door": Model.DOOR,
    "debris": Model.DEBRIS,
    "car": Model.PARKED_CAR,
    "parked_car": Model.PARKED_CAR,
    "vehicle": Model.PARKED_CAR,
    "accident": Model.PARKED_CAR,
}


def obstacle_model(kind: str) -> Model:
    return OBSTACLE_MODEL.get(kind.lower(), Model.BOX)


@dataclass(frozen=True)
class TemplateTable(Template):
    """All templates stacked, with each model's first face and face count, for one-shot gathers.

    `slot` is the palette slot a face's colour comes from (-1: its role's fixed colour), `emit`
    the actor state that lights it (Emit), `colour` its role's fixed colour.
    """

    slot: np.ndarray
    emit: np.ndarray
    colour: np.ndarray  # (sum T, 3)
    start: np.ndarray  # (models,)
    count: np.ndarray  # (models,)


def _table() -> TemplateTable:
    counts = np.array([len(t.role) for t in TEMPLATES])
    start = np.concatenate([[0], np.cumsum(counts)[:-1]])

    def cat(name: str) -> np.ndarray:
        return np.concatenate([getattr(t, name) for t in TEMPLATES])

    role = cat("role").astype(int)
    return TemplateTable(
        verts=cat("verts"),
        normal=cat("normal"),
        role=role,
        order=cat("order").astype(int),
        detail=cat("detail"),
        flip=cat("flip"),
        layer=cat("layer").astype(int),
        slot=np.array([PALETTE_ROLES.get(Role(r), -1) for r in role]),
        emit=np.array([EMIT_OF_ROLE.get(Role(r), Emit.NONE) for r in role], dtype=int),
        colour=ROLE_COLOUR[role].astype(np.float32),
        start=start,
        count=counts,
    )


TABLE = _table()
