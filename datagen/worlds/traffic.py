"""Background traffic and pedestrians, kept at a steady population for the whole route.

SUMO drives them: vehicles with its IDM car-following model (`--carfollow.model IDM`) and its
default lane-change model, pedestrians with the striping model on sidewalks, walking areas and
crossings. This module only decides who enters where: every vehicle gets a random trip, every
walker a random walk, and whoever arrives is replaced at a spot out of the ego's sight, so the
scene neither empties out nor has cars pop up in front of the camera. All draws come from the
route's seed.
"""

from __future__ import annotations

import random
from dataclasses import dataclass, field

import numpy as np

from expert.world import LaneKind, RoadMap

# vType id -> (SUMO vClass, length, width, height, max speed m/s)
VEHICLE_TYPES: dict[str, tuple[str, float, float, float, float]] = {
    "bg_car": ("passenger", 4.6, 1.9, 1.5, 50.0),
    "bg_truck": ("truck", 8.0, 2.5, 3.2, 30.0),
    "bg_bus": ("bus", 12.0, 2.55, 3.2, 25.0),
    "bg_motorcycle": ("motorcycle", 2.2, 0.8, 1.5, 40.0),
    "bg_bicycle": ("bicycle", 1.8, 0.65, 1.7, 6.0),
}
WALKER_SIZE = (0.5, 0.6, 1.75)  # length, width, height
BACKGROUND_PREFIX = "bg."  # ids of background vehicles (scenario actors have their own)
TRAFFIC_SPEED_FACTOR = 0.75  # background vehicles' mean speed as a share of the limit


def define_vtype(sim, tid: str, vclass: str, length: float, width: float, height: float, max_speed: float,
                 speed_factor: float = 1.0, deviation: float = 0.0) -> None:  # fmt: skip
    """A SUMO vehicle type copied from the default (so it drives with IDM) with this class and shape."""
    vt = sim.vehicletype
    vt.copy("DEFAULT_VEHTYPE", tid)
    vt.setVehicleClass(tid, vclass)
    vt.setLength(tid, length)
    vt.setWidth(tid, width)
    vt.setHeight(tid, height)
    vt.setMaxSpeed(tid, max_speed)
    vt.setSpeedFactor(tid, speed_factor)
    vt.setSpeedDeviation(tid, deviation)


@dataclass(frozen=True)
class TrafficSpec:
    """How busy a world is. `mix` gives the share of each background vehicle type."""

    vehicles: int = 60
    walkers: int = 40
    mix: dict[str, float] = field(
        default_factory=lambda: {
            "bg_car": 0.82,
            "bg_truck": 0.06,
            "bg_bus": 0.03,
            "bg_motorcycle": 0.05,
            "bg_bicycle": 0.04,
        }
    )
    min_spawn_distance: float = 60.0  # metres from the ego for vehicles and walkers added later
    refill_period: float = 1.0  # seconds between top-ups


class Traffic:
    """Adds and tops up background vehicles and walkers through a libsumo module `sim`."""

    def __init__(
        self, sim, roadmap: RoadMap, spec: TrafficSpec, seed: int, avoid: set[str] | None = None
    ) -> None:
        self.sim = sim
        self.avoid = avoid if avoid is not None else set()  # roads closed to background traffic
        self.spec = spec
        self.rng = random.Random(f"drivebuckets-traffic-{seed}")
        self.roads = sorted(
            {ln.road for ln in roadmap.lanes.values() if ln.kind is LaneKind.DRIVING and not ln.junction}
        )
        self.walk_roads = sorted(
            {ln.road for ln in roadmap.lanes.values() if ln.kind is LaneKind.SIDEWALK and not ln.junction}
        )
        self.road_start = {}
        for lane in roadmap.lanes.values():
            if lane.road in self.road_start or lane.junction:
                continue
            self.road_start[lane.road] = lane.centre[0]
        self._types, self._weights = zip(*sorted(spec.mix.items()), strict=True)
        self._next_vehicle = 0
        self._next_walker = 0
        self._define_types()

    def _define_types(self) -> None:
        vt = self.sim.vehicletype
        for tid, shape in VEHICLE_TYPES.items():
            # CARLA's traffic manager drives 30 % under the limit by default; PDM-Lite's 0.72 x limit
            # is tuned to that flow, so the town's traffic keeps to it too.
            define_vtype(self.sim, tid, *shape, speed_factor=TRAFFIC_SPEED_FACTOR, deviation=0.1)
        length, width, height = WALKER_SIZE
        vt.setLength("DEFAULT_PEDTYPE", length)
        vt.setWidth("DEFAULT_PEDTYPE", width)
        vt.setHeight("DEFAULT_PEDTYPE", height)

    def populate(self, ego_xy: tuple[float, float] | None) -> None:
        """Fill the map at the start: vehicles anywhere along their first road but not on the ego."""
        self._top_up(ego_xy, spread=True)

    def refill(self, ego_xy: tuple[float, float] | None) -> None:
        self._top_up(ego_xy, spread=False)

    def _top_up(self, ego_xy, spread: bool) -> None:
        v = self.sim.vehicle
        background = sum(1 for vid in v.getIDList() if vid.startswith(BACKGROUND_PREFIX)) + sum(
            1 for vid in self.sim.simulation.getPendingVehicles() if vid.startswith(BACKGROUND_PREFIX)
        )
        for _ in range(max(0, self.spec.vehicles - background)):
            self._add_vehicle(ego_xy, spread)
        if self.walk_roads:
            walkers = self.sim.person.getIDCount()
            for _ in range(max(0, self.spec.walkers - walkers)):
                self._add_walker(ego_xy, spread)

    def _far_road(self, roads: list[str], ego_xy, spread: bool) -> str:
        for _ in range(20):
            road = self.rng.choice(roads)
            if ego_xy is None or spread:
                return road
            if np.hypot(*(self.road_start[road] - ego_xy)) >= self.spec.min_spawn_distance:
                return road
        return road

    def _add_vehicle(self, ego_xy, spread: bool) -> None:
        sim = self.sim
        for _ in range(10):
            origin = self._far_road(self.roads, ego_xy, spread)
            route = sim.simulation.findRoute(origin, self.rng.choice(self.roads)).edges
            if len(route) >= 2 and not self.avoid.intersection(route):
                break
        else:
            return
        type_id = self.rng.choices(self._types, weights=self._weights)[0]
        pos = "base"
        if spread:
            s = self.rng.uniform(0.05, 0.95) * sim.lane.getLength(f"{origin}_0")
            x, y = sim.simulation.convert2D(origin, s)
            if ego_xy is not None and np.hypot(x - ego_xy[0], y - ego_xy[1]) < 15.0:
                return  # never start a car on top of the ego; the next top-up adds it elsewhere
            pos = f"{s:.1f}"
        vid = f"{BACKGROUND_PREFIX}{self._next_vehicle}"
        self._next_vehicle += 1
        sim.route.add(f"route.{vid}", list(route))
        sim.vehicle.add(
            vid, f"route.{vid}", typeID=type_id, departLane="best", departPos=pos, departSpeed="max"
        )

    def _add_walker(self, ego_xy, spread: bool) -> None:
        sim = self.sim
        origin = self._far_road(self.walk_roads, ego_xy, spread)
        dest = self.rng.choice(self.walk_roads)
        stages = sim.simulation.findIntermodalRoute(origin, dest, modes="")
        edges = [e for stage in stages for e in stage.edges]
        if not edges:
            return
        pid = f"ped.{self._next_walker}"
        self._next_walker += 1
        start = self.rng.uniform(0.1, 0.9) * sim.lane.getLength(f"{origin}_0")
        sim.person.add(pid, origin, start)
        sim.person.appendWalkingStage(pid, edges, arrivalPos=self.rng.uniform(1.0, 20.0))
