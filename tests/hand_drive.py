"""A hand-made world for scoring tests: a straight two-way road with sidewalks, no simulator. The
test scripts the ego's pose and the traffic tick by tick, and the route monitor (and, where a test
asks, the event monitor) watch it exactly as they watch a real drive, so each test's expected score
can be worked out by hand."""

from __future__ import annotations

from dataclasses import dataclass, field
from types import SimpleNamespace

import numpy as np

from datagen.monitor import RouteMonitor
from datagen.rules import RULES, ScoringRules
from datagen.scenarios.base import ScenarioSpec
from datagen.worlds.events import Event, EventKind, EventMonitor
from expert.route import Command, Route
from expert.world import ActorKind, Actors, EgoState, Lane, LaneKind, RoadMap, WorldView

LANE_W = 3.5
SIDEWALK_W = 3.0  # wide: the lamps on it stand clear of an ego driving half onto it
SPEED_LIMIT = 50 / 3.6
DT = 0.05


def _lane(lane_id, road, kind, y, width, length, reverse=False):
    xs = np.linspace(length, 0.0, 2) if reverse else np.linspace(0.0, length, 2)
    centre = np.stack([xs, np.full(2, y)], axis=1)
    return Lane(lane_id, road, 0, kind, centre, width, SPEED_LIMIT, length, (), (), None, None, None)


def straight_map(length: float) -> RoadMap:
    """East-bound lane `e_0` on y = 0, west-bound `w_0` beside it (y = 3.5), a sidewalk each side."""
    lanes = [
        _lane("e_0", "e", LaneKind.DRIVING, 0.0, LANE_W, length),
        _lane("w_0", "w", LaneKind.DRIVING, LANE_W, LANE_W, length, reverse=True),
        _lane("es_0", "es", LaneKind.SIDEWALK, -(LANE_W + SIDEWALK_W) / 2, SIDEWALK_W, length),
        _lane("ws_0", "ws", LaneKind.SIDEWALK, LANE_W + (LANE_W + SIDEWALK_W) / 2, SIDEWALK_W, length, True),
    ]
    return RoadMap("hand", {ln.id: ln for ln in lanes}, {}, {}, {}, (0.0, -10.0, length, 14.0))


def straight_route(length: float) -> Route:
    s = np.linspace(0.0, length, int(round(length * 10)) + 1)  # dense: Route.project snaps ahead to a point
    points = np.stack([s, np.zeros_like(s)], axis=1)
    n = len(s)
    return Route(points, s, ("e_0",) * n, (Command.FOLLOW_LANE,) * n, points[::200].copy(), s[::200].copy())


@dataclass
class HandScenario:
    """What the monitor reads of a live scenario: its spec, its actors' prefix, its variant."""

    spec: ScenarioSpec
    two_way: bool = False

    @property
    def prefix(self) -> str:
        return f"scn.{self.spec.type}.{int(self.spec.trigger_s)}"


@dataclass
class HandWorld:
    events: list[Event] = field(default_factory=list)
    removed: list[str] = field(default_factory=list)

    def remove_scenario(self, prefix: str) -> None:
        self.removed.append(prefix)


class HandDrive:
    """One drive along a straight route of `length` metres; `tick` moves the ego to (x, y)."""

    def __init__(
        self,
        length: float = 200.0,
        scenarios: tuple[HandScenario, ...] = (),
        rules: ScoringRules = RULES["lb2"],
        events: bool = False,
    ) -> None:
        self.map = straight_map(length)
        self.route = straight_route(length)
        self.world = HandWorld()
        specs = tuple(sc.spec for sc in scenarios)
        self.ep = SimpleNamespace(
            route=self.route,
            map=self.map,
            world=self.world,
            file=SimpleNamespace(id="hand", scenarios=specs, scenario_types=[sp.type for sp in specs]),
            scenarios=list(scenarios),
            ego_s=0.0,
            lateral=0.0,
        )
        self.events = EventMonitor(self.map) if events else None
        self.monitor = RouteMonitor(self.ep, rules)
        self.step = 0
        self.view: WorldView | None = None
        self.pending: list[tuple[EventKind, str]] = []

    @property
    def finished(self) -> bool:
        return self.ep.ego_s >= self.route.length - 1.0

    def tick(self, x: float, y: float = 0.0, speed: float = 10.0, vehicles: Actors | None = None, yaw=0.0):
        """One tick with the ego at (x, y); returns the monitor's status ("" while it goes on)."""
        self.step += 1
        ego = EgoState(x, y, yaw, speed, 0.0, 0.0, 0.0, 4.7, 1.9, 1.5)
        view = WorldView(self.step * DT, self.step, DT, ego, vehicles or Actors.empty(), Actors.empty(),
                         (), {}, self.map)  # fmt: skip
        self.ep.ego_s, self.ep.lateral = self.route.project((x, y), hint=self.ep.ego_s)
        self.ep.finished = self.finished
        new = self.events.check(view) if self.events is not None else []
        new += [Event(kind, view.time, self.step, x, y, other) for kind, other in self.pending]
        self.pending.clear()
        self.world.events.extend(new)
        self.monitor.observe(view, new)
        self.view = view
        return self.monitor.status

    def drive(self, x0: float, x1: float, speed: float = 10.0, y=lambda x: 0.0, vehicles=None) -> str:
        """Drive from x0 to x1 at `speed` (y(x) sideways), until the route ends or the monitor ends it."""
        x = x0
        while x <= x1 and not self.finished:
            if self.tick(x, y(x), speed, vehicles(self.step * DT) if vehicles else None):
                return self.monitor.status
            x += speed * DT
        return self.monitor.status

    def stand(self, x: float, seconds: float, vehicles=None) -> str:
        for _ in range(int(round(seconds / DT))):
            if self.tick(x, 0.0, 0.0, vehicles(self.step * DT) if vehicles else None):
                break
        return self.monitor.status

    def add_event(self, kind: EventKind, other: str) -> None:
        """An event as the event monitor reports it, on the next tick."""
        self.pending.append((kind, other))

    def score(self):
        return self.monitor.finish(self.world.events, self.view)


def cars(*rows: tuple[str, float, float, float]) -> Actors:
    """Vehicles (id, x, y, speed), heading east."""
    n = len(rows)
    return Actors(
        ids=tuple(r[0] for r in rows), kinds=(ActorKind.CAR,) * n,
        xy=np.array([[r[1], r[2]] for r in rows], dtype=float).reshape(-1, 2), yaw=np.zeros(n),
        speed=np.array([r[3] for r in rows], dtype=float), accel=np.zeros(n), length=np.full(n, 4.6),
        width=np.full(n, 1.9), height=np.full(n, 1.5), braking=np.zeros(n, bool), signals=np.zeros(n, int),
    )  # fmt: skip
