"""The SUMO backend: libsumo in this process, one simulation, reset per route, stepped at 20 Hz.

libsumo holds one simulation per process (a second `start` silently replaces the first), so the
module keeps that one and every `SumoWorld.reset` reloads it with `libsumo.load`; parallelism is
processes. The ego is not a SUMO vehicle that SUMO drives: its state lives in `EgoVehicle`, and
each tick its pose is pushed in with `moveToXY(keepRoute=2)`, which keeps the exact lateral offset
and lets background traffic see and react to it.
"""

from __future__ import annotations

import dataclasses
import itertools
from collections.abc import Callable
from pathlib import Path

import libsumo
import numpy as np

from datagen.maps.build import BuiltMap
from datagen.maps.roadmap import load_roadmap
from datagen.worlds.base import EgoStart
from datagen.worlds.ego import EgoVehicle, VehicleParams
from datagen.worlds.events import Event, EventMonitor
from datagen.worlds.sumo_frames import (
    SIGNAL_LETTERS,
    centres_from_fronts,
    front_from_centre,
    sumo_angle,
    yaw_from_sumo,
)
from datagen.worlds.traffic import Traffic, TrafficSpec
from expert.geometry import point_along
from expert.timebase import SIM_DT
from expert.world import ActorKind, Actors, Control, StaticObstacle, WorldView

EGO_ID = "ego"
EGO_TYPE = "ego_type"
# How far from an actor we move ourselves (the ego, a scenario's walker) SUMO looks for the lane to
# put it on (moveToXY's matchThreshold, 100 m by default): it is always within a lane width or two
# of one, and the search over every lane within 100 m of a town street was half the cost of the
# move. Farther from any lane than this (a learned agent gone far off the road), SUMO keeps it on
# its last road at the position given.
MATCH_RADIUS = 10.0
# SUMO vehicles that only make SUMO's traffic respect something the WorldView shows otherwise (a lane
# blocker under a static obstacle): never part of a view.
HIDDEN_PREFIX = "hidden."
VEH_SIGNAL_BRAKELIGHT = 1 << 3
_VCLASS_KIND = {
    "passenger": ActorKind.CAR,
    "private": ActorKind.CAR,
    "taxi": ActorKind.CAR,
    "evehicle": ActorKind.CAR,
    "delivery": ActorKind.TRUCK,
    "truck": ActorKind.TRUCK,
    "trailer": ActorKind.TRUCK,
    "bus": ActorKind.BUS,
    "coach": ActorKind.BUS,
    "motorcycle": ActorKind.MOTORCYCLE,
    "moped": ActorKind.MOTORCYCLE,
    "bicycle": ActorKind.BICYCLE,
    "emergency": ActorKind.EMERGENCY,
    "authority": ActorKind.EMERGENCY,
}
_started = False
# The state of every actor is read every tick, hundreds of calls: they go to libsumo's SWIG functions
# directly, not through libsumo.py's Python function around each (a third of a getter's time).
_swig = libsumo.libsumo._libsumo


def _floats(get: Callable[[str], float], ids: tuple[str, ...]) -> np.ndarray:
    return np.fromiter(map(get, ids), float, len(ids))


def _points(get: Callable[[str], tuple[float, float]], ids: tuple[str, ...]) -> np.ndarray:
    """(N, 2) from a getter of (x, y) per id."""
    return np.fromiter(itertools.chain.from_iterable(map(get, ids)), float, 2 * len(ids)).reshape(-1, 2)


class SumoWorld:
    """A SUMO world on one map. `reset` per route, then `step(control)` per 0.05 s tick."""

    def __init__(self, built: BuiltMap, *, dt: float = SIM_DT, vehicle: VehicleParams | None = None) -> None:
        self.built = built
        self.dt = dt
        self.vehicle_params = vehicle or VehicleParams()
        self.map = load_roadmap(built.net_file)
        self.monitor = EventMonitor(self.map)
        self.sim = libsumo
        self.ego: EgoVehicle | None = None
        self.route: tuple[str, ...] = ()
        self.events: list[Event] = []
        self.obstacles: list[StaticObstacle] = []
        self.closed_roads: set[str] = set()
        self._static: dict[str, tuple[ActorKind, float, float, float]] = {}
        self._columns: dict[str, tuple[tuple[str, ...], tuple]] = {}  # see _static_columns
        self._last_speeds: tuple[int, tuple[str, ...], np.ndarray] = (-2, (), np.zeros(0))
        self._ids: tuple[tuple[str, ...], tuple[str, ...]] = ((), ())  # see _background_ids
        self._step = 0
        self._traffic: Traffic | None = None
        self._refill_every = 1

    def _sumo_args(self, seed: int) -> list[str]:
        return [
            "--net-file",
            str(Path(self.built.net_file).resolve()),
            "--step-length",
            f"{self.dt}",
            "--seed",
            str(seed),
            "--carfollow.model",
            "IDM",
            "--collision.action",
            "none",  # our EventMonitor decides what a collision is
            "--time-to-teleport",
            "-1",  # a teleporting car would vanish from the camera
            "--max-depart-delay",
            "5",
            "--eager-insert",
            "true",  # a background car waiting to enter must not hold up a scenario's
            "--default.speeddev",
            "0.1",
            "--no-step-log",
            "true",
            "--no-warnings",
            "true",
        ]

    def reset(
        self,
        *,
        seed: int = 0,
        traffic: TrafficSpec | None = None,
        ego: EgoStart | None = None,
        prepare: Callable[[], None] | None = None,
    ) -> WorldView:
        """Reload SUMO on this map, place the ego and the background traffic, and return the first view.

        `prepare` runs after the ego is placed and before background traffic is added: the moment a
        scenario places its actors and closes roads to background routing.
        """
        global _started
        args = self._sumo_args(seed)
        if _started:
            libsumo.load(args)
        else:
            libsumo.start(["sumo", *args])
            _started = True
        self._step = 0
        self._static.clear()
        self._columns.clear()
        self._last_speeds = (-2, (), np.zeros(0))
        self.events = []
        self.obstacles = []
        self.closed_roads = set()
        self.monitor.reset()
        self.ego = None
        self.route = ()
        if ego is not None:
            self._add_ego(ego)
        if prepare is not None:
            prepare()
        traffic = traffic or TrafficSpec()
        self._traffic = Traffic(libsumo, self.map, traffic, seed, avoid=self.closed_roads)
        self._refill_every = max(1, round(traffic.refill_period / self.dt))
        self._traffic.populate(self._ego_xy())
        libsumo.simulationStep()
        view = self._view()
        self.monitor.check(view, self.route)
        return view

    def _add_ego(self, start: EgoStart) -> None:
        lane = self.map.lanes.get(start.lane)
        if lane is None:
            raise ValueError(f"ego start lane {start.lane!r} is not on map {self.map.name}")
        missing = [road for road in start.route if road not in libsumo.edge.getIDList()]
        if missing or lane.road not in start.route:
            raise ValueError(
                f"ego route {start.route} must contain lane {start.lane}'s road; unknown: {missing}"
            )
        p = self.vehicle_params
        (x, y), yaw = point_along(lane.centre, start.s)
        self.ego = EgoVehicle(p, float(x), float(y), yaw, start.speed)
        self.route = tuple(start.route)
        vt = libsumo.vehicletype
        vt.copy("DEFAULT_VEHTYPE", EGO_TYPE)
        vt.setLength(EGO_TYPE, p.length)
        vt.setWidth(EGO_TYPE, p.width)
        vt.setHeight(EGO_TYPE, p.height)
        libsumo.route.add("route.ego", list(start.route[start.route.index(lane.road) :]))
        libsumo.vehicle.add(EGO_ID, "route.ego", typeID=EGO_TYPE, departLane=str(lane.index), departSpeed="0")
        libsumo.vehicle.setSpeedMode(EGO_ID, 0)
        libsumo.vehicle.setLaneChangeMode(EGO_ID, 0)
        self._push_ego()

    def _push_ego(self) -> None:
        e = self.ego
        fx, fy = front_from_centre(e.x, e.y, e.yaw, e.params.length)
        libsumo.vehicle.moveToXY(
            EGO_ID, "", -1, fx, fy, sumo_angle(e.yaw), keepRoute=2, matchThreshold=MATCH_RADIUS
        )

    def _ego_xy(self) -> tuple[float, float] | None:
        return (self.ego.x, self.ego.y) if self.ego else None

    def step(self, control: Control | None = None) -> WorldView:
        """Advance one tick: the ego by its controls, then SUMO; return the new view."""
        before = None
        if self.ego is not None:
            before = (self.ego.pose(), self.ego.speed)
            self.ego.step(control or Control(), self.dt)
            self._push_ego()
        libsumo.simulationStep()
        self._step += 1
        if self._step % self._refill_every == 0:
            self._traffic.refill(self._ego_xy())
        view = self._view()
        self.events.extend(self.monitor.check(view, self.route))
        if self.monitor.impact and before is not None:
            view = self._stop_ego(view, *before)
        return view

    def _stop_ego(self, view: WorldView, pose: tuple[float, float, float], speed: float) -> WorldView:
        """The ego drove into something solid this tick: it stands where it was before the tick (the
        collision is counted all the same), so no agent gets through walls or cars."""
        self.ego.halt(pose, speed, self.dt)
        self._push_ego()
        self.monitor.forget_contacts(set(self.monitor.solid_contacts))
        return dataclasses.replace(view, ego=self.ego.state())

    def remove_scenario(self, prefix: str) -> None:
        """Take a scenario's actors out of the world (its obstacles, its vehicles, its hidden lane
        blockers): what the official scenarios do when they end or time out, so the route can go on."""
        self.obstacles = [o for o in self.obstacles if not o.id.startswith(prefix)]
        for vid in libsumo.vehicle.getIDList():
            if vid.startswith(prefix) or vid.startswith(f"{HIDDEN_PREFIX}{prefix}"):
                libsumo.vehicle.remove(vid)

    def add_obstacle(self, obstacle: StaticObstacle) -> None:
        self.obstacles.append(obstacle)

    def close_road(self, road: str) -> None:
        """Keep background traffic off a road from now on (a blocked single-lane road would queue it)."""
        self.closed_roads.add(road)
        libsumo.edge.adaptTraveltime(road, 1e6)

    def _view(self) -> WorldView:
        vids = self._background_ids(_swig.vehicle_getIDList())
        speed = _floats(_swig.vehicle_getSpeed, vids)
        vehicles = self._actors(
            vids,
            _points(_swig.vehicle_getPosition, vids),
            _floats(_swig.vehicle_getAngle, vids),
            speed,
            self._accelerations(vids, speed),
            np.fromiter(map(_swig.vehicle_getSignals, vids), int, len(vids)),
            self._vehicle_static,
        )
        pids = _swig.person_getIDList()
        n = len(pids)
        walkers = self._actors(
            pids,
            _points(_swig.person_getPosition, pids),
            _floats(_swig.person_getAngle, pids),
            _floats(_swig.person_getSpeed, pids),
            np.zeros(n),
            np.zeros(n, dtype=int),
            self._walker_static,
        )
        tl_state = _swig.trafficlight_getRedYellowGreenState
        signals = {tid: tl_state(tid).translate(SIGNAL_LETTERS) for tid in self.map.traffic_lights}
        return WorldView(
            time=self._step * self.dt,
            step=self._step,
            dt=self.dt,
            ego=self.ego.state() if self.ego else None,
            vehicles=vehicles,
            walkers=walkers,
            obstacles=tuple(self.obstacles),
            signals=signals,
            map=self.map,
        )

    def _background_ids(self, ids: tuple[str, ...]) -> tuple[str, ...]:
        """SUMO's vehicle ids less the ego and hidden ones; the last tick's answer while SUMO's list
        is unchanged (most ticks)."""
        if ids != self._ids[0]:
            self._ids = (ids, tuple(i for i in ids if i != EGO_ID and not i.startswith(HIDDEN_PREFIX)))
        return self._ids[1]

    def _accelerations(self, vids: tuple[str, ...], speed: np.ndarray) -> np.ndarray:
        """The vehicles' accelerations over the last step. SUMO's own is exactly (v - v_prev) / dt
        (Euler update), so while the same vehicles were there a step ago it is worked out from
        their speeds instead of read one by one."""
        last_step, last_ids, last_speed = self._last_speeds
        if last_step == self._step - 1 and last_ids == vids:
            accel = (speed - last_speed) / self.dt
        else:
            accel = np.array([libsumo.vehicle.getAcceleration(i) for i in vids], dtype=float)
        self._last_speeds = (self._step, vids, speed)
        return accel

    def _actors(self, ids, front, angle, speed, accel, signals, static_of) -> Actors:
        """Actors from fresh per-actor columns as SUMO gives them (front-bumper positions (N, 2),
        compass degrees), converted to the world frame."""
        if not ids:
            return Actors.empty()
        kinds, length, width, height = self._static_columns(ids, static_of)
        yaw = yaw_from_sumo(angle)
        return Actors(
            ids=ids,
            kinds=kinds,
            xy=centres_from_fronts(front, yaw, length),
            yaw=yaw,
            speed=speed,
            accel=accel,
            length=length,
            width=width,
            height=height,
            braking=(signals & VEH_SIGNAL_BRAKELIGHT) > 0,
            signals=signals,
        )

    def _static_columns(self, ids: tuple[str, ...], static_of) -> tuple:
        """Kinds, lengths, widths, heights of `ids`: the last tick's arrays while the same actors are
        in the world (most ticks), read-only since the next ticks share them."""
        cached = self._columns.get(static_of.__name__)
        if cached is not None and cached[0] == ids:
            return cached[1]
        static = [self._static.get(i) or static_of(i) for i in ids]
        kinds, length, width, height = zip(*static, strict=True)
        arrays = [np.array(a, dtype=float) for a in (length, width, height)]
        for a in arrays:
            a.flags.writeable = False
        columns = (kinds, *arrays)
        self._columns[static_of.__name__] = (ids, columns)
        return columns

    def _vehicle_static(self, vid: str) -> tuple[ActorKind, float, float, float]:
        v = libsumo.vehicle
        kind = _VCLASS_KIND.get(v.getVehicleClass(vid), ActorKind.CAR)
        self._static[vid] = (kind, v.getLength(vid), v.getWidth(vid), v.getHeight(vid))
        return self._static[vid]

    def _walker_static(self, pid: str) -> tuple[ActorKind, float, float, float]:
        p = libsumo.person
        self._static[pid] = (ActorKind.WALKER, p.getLength(pid), p.getWidth(pid), p.getHeight(pid))
        return self._static[pid]

    def close(self) -> None:
        global _started
        if _started:
            libsumo.close()
            _started = False
