"""The highway-env backend: one highway-env 1.12 environment, reset per route, stepped at 20 Hz,
handing the expert the same `WorldView` as the SUMO backend.

highway-env drives the background traffic (its IDM and MOBIL vehicles, and the intersection's
right-of-way rules); the ego is a highway-env kinematic `Vehicle` moved through highway-env's own
`ContinuousAction` (acceleration, steering). The expert's `Control` becomes that action through the
same steering-rate limit and pedal model as the SUMO ego (datagen.worlds.ego.actuate), and the
steering angle is scaled so the ego turns at the yaw rate our bicycle model would: the controllers
were tuned on that. Collisions and leaving the road are judged by our own EventMonitor, exactly as
in SUMO, so routes score the same way.

highway-env's `env.step` also builds an observation and a reward we never read (a pandas table per
tick, most of its cost) and its reward code rejects array actions in two scenarios, so each tick runs
its simulation loop (`_simulate`) and the environment's own per-step housekeeping instead.
"""

from __future__ import annotations

import functools
import json
import math
import warnings
from collections.abc import Callable

import gymnasium as gym
import highway_env  # noqa: F401  (registers the environments)
import numpy as np
from highway_env.envs.common.action import ContinuousAction
from highway_env.envs.intersection_env import IntersectionEnv
from highway_env.vehicle.behavior import IDMVehicle
from highway_env.vehicle.kinematics import Vehicle
from highway_env.vehicle.objects import Landmark

from datagen.worlds.base import EgoStart
from datagen.worlds.ego import VehicleParams, actuate
from datagen.worlds.events import Event, EventMonitor
from datagen.worlds.highway_frames import mirror_xy, mirror_yaw
from datagen.worlds.highway_map import lane_index, roadmap_from_network
from datagen.worlds.highway_scenes import HighwayScene
from datagen.worlds.traffic import BACKGROUND_PREFIX
from expert.world import ActorKind, Actors, Control, EgoState, RoadMap, StaticObstacle, WorldView

ACCEL_RANGE = 10.0  # m/s², the ContinuousAction's acceleration for an action of +-1
STEER_RANGE = math.pi / 3  # rad, its steering angle for +-1
CLEAR_M = 12.0  # background cars this close to where the ego is placed are removed (no start inside one)
HEIGHT = 1.5  # highway-env vehicles have no height; a car's
# Class attributes highway-env's environments overwrite on reset (the intersection lowers IDM's jam
# distance for every later environment in the process): put back before each reset, so a route
# drives the same whatever ran before it in the worker.
_IDM_DEFAULTS = {k: getattr(IDMVehicle, k) for k in ("DISTANCE_WANTED", "COMFORT_ACC_MAX", "COMFORT_ACC_MIN")}


def make_env(scene: HighwayScene, render_mode: str | None = None):
    """The unwrapped highway-env environment of a scene."""
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")  # gymnasium's deprecation notes on the v0 ids
        env = gym.make(
            scene.env, config=dict(scene.config), render_mode=render_mode, disable_env_checker=True
        )
    return env.unwrapped


@functools.lru_cache(maxsize=8)
def _roadmap(env_id: str, config_json: str) -> RoadMap:
    """One RoadMap per scene layout, shared by every episode on it (the renderer's static scene and
    the drivable-area raster are cached on the map object). highway-env's roads do not depend on the
    seed."""
    scene = HighwayScene(env_id, json.loads(config_json))
    env = make_env(scene)
    return roadmap_from_network(env.road.network, scene.kind.name, scene.kind.junction)


def scene_roadmap(scene: HighwayScene) -> RoadMap:
    return _roadmap(scene.env, json.dumps(scene.config, sort_keys=True))


class HighwayWorld:
    """A highway-env world for one scene. `reset` per route, then `step(control)` per tick."""

    def __init__(self, scene: HighwayScene, *, vehicle: VehicleParams | None = None) -> None:
        self.scene = scene
        self.dt = 1.0 / float(scene.config["simulation_frequency"])
        self.vehicle_params = vehicle or VehicleParams()
        self.map = scene_roadmap(scene)
        self.monitor = EventMonitor(self.map)
        self.env = make_env(scene)
        self.events: list[Event] = []
        self.ego: Vehicle | None = None
        self.action = ContinuousAction(
            self.env,
            acceleration_range=(-ACCEL_RANGE, ACCEL_RANGE),
            steering_range=(-STEER_RANGE, STEER_RANGE),
        )
        self._next_id = 0
        self._step = 0
        self._steer = 0.0
        self._accel = 0.0
        self._yaw_rate = 0.0

    def reset(
        self,
        *,
        seed: int = 0,
        ego: EgoStart | None = None,
        traffic: object = None,
        prepare: Callable[[], None] | None = None,
    ) -> WorldView:
        """Reset the environment with the route's seed and put the ego at `ego` (highway-env's own
        ego is replaced by a kinematic Vehicle there, which the ContinuousAction drives); `prepare`
        runs once it is placed. The traffic is the environment's own (its configuration sets it), so
        a SUMO `traffic` spec has no meaning here."""
        for key, value in _IDM_DEFAULTS.items():
            setattr(IDMVehicle, key, value)
        env = self.env
        env.reset(seed=seed)
        road = env.road
        road.vehicles.remove(env.vehicle)
        self.ego = None
        if ego is not None:
            lane = road.network.get_lane(lane_index(ego.lane))
            self.ego = Vehicle(road, lane.position(ego.s, 0.0), lane.heading_at(ego.s), ego.speed)
            road.vehicles = [
                v for v in road.vehicles if np.hypot(*(v.position - self.ego.position)) > CLEAR_M
            ]
            road.vehicles.insert(0, self.ego)
            env.vehicle = self.ego
            self.action.controlled_vehicle = self.ego
        self._next_id = 0
        self._step = 0
        self._steer = self._accel = self._yaw_rate = 0.0
        if prepare is not None:
            prepare()
        self.events = []
        self.monitor.reset()
        view = self._view()
        self.monitor.check(view)
        return view

    def step(self, control: Control | None = None) -> WorldView:
        """Advance one tick: the ego's action, then highway-env's simulation and housekeeping."""
        env, ego = self.env, self.ego
        if ego is not None:
            p = self.vehicle_params
            self._steer, accel = actuate(p, control or Control(), self._steer, ego.speed, self.dt)
            accel = max(accel, -ego.speed / self.dt)  # brakes stop the car; there is no reverse gear
            # highway-env's bicycle has its wheelbase at the car's length: the same yaw rate as ours
            # takes a proportionally larger wheel angle.
            he_steer = mirror_yaw(math.atan(math.tan(self._steer) * ego.LENGTH / p.wheelbase))
            self.action.act([accel / ACCEL_RANGE, float(he_steer) / STEER_RANGE])
            speed, heading = ego.speed, ego.heading
        env._simulate(None)
        env.time += self.dt
        if isinstance(env, IntersectionEnv):  # what IntersectionEnv.step adds: cars leave and arrive
            env._clear_vehicles()
            env._spawn_vehicle(spawn_probability=env.config["spawn_probability"])
        if ego is not None:
            ego.speed = max(ego.speed, 0.0)
            self._accel = (ego.speed - speed) / self.dt
            self._yaw_rate = float(mirror_yaw(ego.heading - heading)) / self.dt
        self._step += 1
        view = self._view()
        self.events.extend(self.monitor.check(view))
        return view

    def _id(self, vehicle) -> str:
        """Ids in order of first appearance, kept on the vehicle (highway-env's have none), so a rerun
        of a route names its cars the same."""
        vid = getattr(vehicle, "drivebuckets_id", None)
        if vid is None:
            vid = vehicle.drivebuckets_id = f"{BACKGROUND_PREFIX}{self._next_id}"
            self._next_id += 1
        return vid

    def _view(self) -> WorldView:
        road = self.env.road
        others = [v for v in road.vehicles if v is not self.ego]
        obstacles = tuple(
            StaticObstacle(
                f"obstacle.{k}",
                "barrier",
                *mirror_xy(o.position),
                float(mirror_yaw(o.heading)),
                o.LENGTH,
                o.WIDTH,
                1.0,
            )  # fmt: skip
            for k, o in enumerate(road.objects)
            if not isinstance(o, Landmark)
        )
        return WorldView(
            time=self._step * self.dt,
            step=self._step,
            dt=self.dt,
            ego=self._ego_state(),
            vehicles=self._actors(others),
            walkers=Actors.empty(),
            obstacles=obstacles,
            signals={},
            map=self.map,
        )

    def _ego_state(self) -> EgoState | None:
        e = self.ego
        if e is None:
            return None
        x, y = mirror_xy(e.position)
        return EgoState(
            x=float(x),
            y=float(y),
            yaw=float(mirror_yaw(e.heading)),
            speed=float(e.speed),
            accel=self._accel,
            yaw_rate=self._yaw_rate,
            steer_angle=self._steer,
            length=float(e.LENGTH),
            width=float(e.WIDTH),
            height=HEIGHT,
        )

    def _actors(self, vehicles: list) -> Actors:
        if not vehicles:
            return Actors.empty()
        n = len(vehicles)
        accel = np.array([float(v.action.get("acceleration", 0.0)) for v in vehicles])
        return Actors(
            ids=tuple(self._id(v) for v in vehicles),
            kinds=(ActorKind.CAR,) * n,
            xy=mirror_xy(np.array([v.position for v in vehicles])),
            yaw=mirror_yaw(np.array([v.heading for v in vehicles])),
            speed=np.array([float(v.speed) for v in vehicles]),
            accel=accel,
            length=np.array([float(v.LENGTH) for v in vehicles]),
            width=np.array([float(v.WIDTH) for v in vehicles]),
            height=np.full(n, HEIGHT),
            braking=accel < -0.5,
            signals=np.zeros(n, dtype=int),
        )

    def close(self) -> None:
        self.env.close()
