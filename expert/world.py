"""The simulator-neutral world view the expert reads, and the controls it returns.

Every backend (SUMO today, highway-env later) converts its own conventions at its boundary and
hands the expert a `WorldView` in the project's world frame: metres, x east, y north, yaw in
radians counter-clockwise from +x, positions at the centre of an object's footprint on the ground.

The view splits into a static `RoadMap` (built once per map and shared by every snapshot, so a
snapshot costs only its dynamic part) and per-step dynamic state. Actors are stored as columns
(`Actors`) rather than one object each: a town holds a few hundred of them, the expert works on
them vectorised (forecast boxes, distance gates), and building columns keeps a snapshot cheap
enough to make one at every 20 Hz tick.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from enum import Enum

import numpy as np

from expert.geometry import box_corners


@dataclass(frozen=True, slots=True)
class Control:
    """One tick of driver input. steer in [-1, 1] (positive turns left), throttle and brake in [0, 1]."""

    steer: float = 0.0
    throttle: float = 0.0
    brake: float = 0.0

    def clipped(self) -> Control:
        return Control(
            steer=min(max(float(self.steer), -1.0), 1.0),
            throttle=min(max(float(self.throttle), 0.0), 1.0),
            brake=min(max(float(self.brake), 0.0), 1.0),
        )


@dataclass(frozen=True, slots=True)
class EgoState:
    """The ego at one tick. (x, y) is the centre of its footprint; speed is along its heading."""

    x: float
    y: float
    yaw: float
    speed: float
    accel: float
    yaw_rate: float
    steer_angle: float
    length: float
    width: float
    height: float

    @property
    def velocity(self) -> tuple[float, float]:
        return (self.speed * float(np.cos(self.yaw)), self.speed * float(np.sin(self.yaw)))

    def corners(self) -> np.ndarray:
        """Footprint corners (4, 2), counter-clockwise from front-left."""
        return box_corners(self.x, self.y, self.yaw, self.length, self.width)


class ActorKind(str, Enum):
    CAR = "car"
    TRUCK = "truck"
    BUS = "bus"
    MOTORCYCLE = "motorcycle"
    BICYCLE = "bicycle"
    EMERGENCY = "emergency"
    WALKER = "walker"


@dataclass(frozen=True, slots=True)
class Actor:
    """One row of `Actors`, for code that reads a single actor."""

    id: str
    kind: ActorKind
    x: float
    y: float
    yaw: float
    speed: float
    accel: float
    length: float
    width: float
    height: float
    braking: bool
    signals: int


@dataclass(frozen=True, slots=True)
class Actors:
    """Moving actors as columns. Row i of every array belongs to `ids[i]`.

    `accel` is the longitudinal acceleration; `braking` is the brake light, and `signals` the
    backend's raw signal bits (indicators) where it knows them, else 0: the "current control
    where known" of another road user.
    """

    ids: tuple[str, ...]
    kinds: tuple[ActorKind, ...]
    xy: np.ndarray  # (N, 2)
    yaw: np.ndarray  # (N,)
    speed: np.ndarray
    accel: np.ndarray
    length: np.ndarray
    width: np.ndarray
    height: np.ndarray
    braking: np.ndarray  # bool
    signals: np.ndarray  # int

    def __len__(self) -> int:
        return len(self.ids)

    def __getitem__(self, i: int) -> Actor:
        return Actor(
            id=self.ids[i],
            kind=self.kinds[i],
            x=float(self.xy[i, 0]),
            y=float(self.xy[i, 1]),
            yaw=float(self.yaw[i]),
            speed=float(self.speed[i]),
            accel=float(self.accel[i]),
            length=float(self.length[i]),
            width=float(self.width[i]),
            height=float(self.height[i]),
            braking=bool(self.braking[i]),
            signals=int(self.signals[i]),
        )

    def __iter__(self):
        return (self[i] for i in range(len(self)))

    def index(self, actor_id: str) -> int:
        return self.ids.index(actor_id)

    @staticmethod
    def empty() -> Actors:
        z = np.zeros(0)
        return Actors((), (), np.zeros((0, 2)), z, z, z, z, z, z, np.zeros(0, bool), np.zeros(0, int))


@dataclass(frozen=True, slots=True)
class StaticObstacle:
    """Something that does not move and is not part of the road: a cone, a barrier, a parked car."""

    id: str
    kind: str
    x: float
    y: float
    yaw: float
    length: float
    width: float
    height: float

    def corners(self) -> np.ndarray:
        return box_corners(self.x, self.y, self.yaw, self.length, self.width)


class LaneKind(str, Enum):
    DRIVING = "driving"
    SIDEWALK = "sidewalk"
    CROSSING = "crossing"
    WALKINGAREA = "walkingarea"


@dataclass(frozen=True, slots=True)
class Lane:
    """A lane with its centre line (M, 2) in driving direction.

    `junction` is the id of the junction a lane lies inside (a turn through it), else None.
    `left`/`right` are the neighbouring lanes of the same road in the same direction.
    `must_yield` marks a junction lane whose movement gives way to others (a minor road, a stop, a
    permissive turn); at a traffic light the signal decides instead.
    """

    id: str
    road: str
    index: int
    kind: LaneKind
    centre: np.ndarray
    width: float
    speed_limit: float
    length: float
    successors: tuple[str, ...]
    predecessors: tuple[str, ...]
    left: str | None
    right: str | None
    junction: str | None
    must_yield: bool = False


@dataclass(frozen=True, slots=True)
class Junction:
    """A junction area. `control` is how right of way is given there."""

    id: str
    control: str  # traffic_light | allway_stop | priority_stop | priority | other
    polygon: np.ndarray  # (K, 2)
    centre: tuple[float, float]


@dataclass(frozen=True, slots=True)
class StopLine:
    """The line across the end of an incoming lane where vehicles stop, from its right to its left end."""

    lane: str
    a: tuple[float, float]
    b: tuple[float, float]


@dataclass(frozen=True, slots=True)
class SignalLink:
    """One controlled movement: from an incoming lane, through a junction lane, to an outgoing lane.

    `index` is its position in the controller's state string.
    """

    index: int
    from_lane: str
    via_lane: str
    to_lane: str


@dataclass(frozen=True, slots=True)
class TrafficLight:
    id: str
    junction: str
    links: tuple[SignalLink, ...]
    stop_lines: tuple[StopLine, ...]


@dataclass(frozen=True, slots=True)
class StopSign:
    """A stop sign on one incoming lane. `all_way` at all-way-stop junctions."""

    id: str
    junction: str
    lane: str
    stop_line: StopLine
    all_way: bool


class Signal(str, Enum):
    """Per-link signal state. Backends map their own alphabets onto these five letters."""

    RED = "r"
    YELLOW = "y"
    GREEN = "g"  # green, must yield to priority traffic (permissive)
    GREEN_PRIORITY = "G"
    OFF = "o"

    @property
    def stops(self) -> bool:
        return self in (Signal.RED, Signal.YELLOW)


@dataclass(frozen=True, eq=False)
class RoadMap:
    """The static part of a world: lanes, junctions, lights and signs. Built once per map.

    Compared and hashed by identity: one map object is shared by every snapshot of a world, and
    caches of what is derived from it (a drivable-area raster) key on it.
    """

    name: str
    lanes: dict[str, Lane]
    junctions: dict[str, Junction]
    traffic_lights: dict[str, TrafficLight]
    stop_signs: dict[str, StopSign]
    bounds: tuple[float, float, float, float]  # xmin, ymin, xmax, ymax
    # The shift the backend applied to its source coordinates (SUMO's netOffset), for the record.
    source_offset: tuple[float, float] = (0.0, 0.0)
    # Incoming lane -> (light id, links leaving that lane), the lookup a red-light check needs.
    lane_signals: dict[str, tuple[str, tuple[SignalLink, ...]]] = field(default_factory=dict)
    lane_stop_signs: dict[str, StopSign] = field(default_factory=dict)

    def __post_init__(self) -> None:
        for light in self.traffic_lights.values():
            by_lane: dict[str, list[SignalLink]] = {}
            for link in light.links:
                by_lane.setdefault(link.from_lane, []).append(link)
            for lane, links in by_lane.items():
                self.lane_signals[lane] = (light.id, tuple(links))
        for sign in self.stop_signs.values():
            self.lane_stop_signs[sign.lane] = sign

    def driving_lanes(self) -> list[Lane]:
        return [lane for lane in self.lanes.values() if lane.kind is LaneKind.DRIVING]

    def stop_line(self, lane_id: str) -> StopLine:
        """The stop line at the end of an incoming lane (where a light or sign controls it)."""
        if lane_id in self.lane_stop_signs:
            return self.lane_stop_signs[lane_id].stop_line
        light_id, _ = self.lane_signals[lane_id]
        return next(s for s in self.traffic_lights[light_id].stop_lines if s.lane == lane_id)


@dataclass(frozen=True)
class WorldView:
    """One snapshot of the world at `time` seconds, everything in the world frame."""

    time: float
    step: int
    dt: float
    ego: EgoState | None
    vehicles: Actors
    walkers: Actors
    obstacles: tuple[StaticObstacle, ...]
    signals: dict[str, str]  # traffic light id -> state string, one Signal letter per link index
    map: RoadMap

    def signal(self, link: SignalLink, light_id: str) -> Signal:
        return Signal(self.signals[light_id][link.index])

    def lane_signal(self, lane_id: str, to_lane: str | None = None) -> Signal | None:
        """The signal facing a vehicle at the end of `lane_id`, or None where no light controls it.

        With `to_lane` (or a lane of the road it belongs to) the state of that movement; without,
        the most permissive movement from the lane, which is what a driver sees for "straight on"
        when the route is unknown.
        """
        entry = self.map.lane_signals.get(lane_id)
        if entry is None:
            return None
        light_id, links = entry
        state = self.signals[light_id]
        if to_lane is not None:
            lanes = self.map.lanes
            chosen = [lk for lk in links if to_lane in (lk.to_lane, lanes[lk.to_lane].road)]
            links = tuple(chosen) or links
        return Signal(max((state[lk.index] for lk in links), key=_PERMISSIVENESS.index))


_PERMISSIVENESS = "ryogG"  # Signal letters from most to least restrictive
