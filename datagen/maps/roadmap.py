"""Read a SUMO network into the simulator-neutral `RoadMap` the expert and the renderer use.

Lanes keep SUMO's ids (so a backend can address them) but carry everything in the world frame;
a vehicle on a lane goes on through the junction lanes (SUMO's internal lanes) to the next road.
"""

from __future__ import annotations

import functools
from dataclasses import replace
from pathlib import Path

import numpy as np
import sumolib

from expert.world import (
    Junction,
    Lane,
    LaneKind,
    RoadMap,
    SignalLink,
    StopLine,
    StopSign,
    TrafficLight,
)

_CONTROL = {
    "traffic_light": "traffic_light",
    "traffic_light_right_on_red": "traffic_light",
    "traffic_light_unregulated": "traffic_light",
    "allway_stop": "allway_stop",
    "priority_stop": "priority_stop",
    "priority": "priority",
    "right_before_left": "right_before_left",
}
_STOP_STATES = {"s": False, "w": True}  # SUMO link state -> all-way stop?
_YIELD_STATES = {"m", "s", "w", "=", "%"}  # SUMO link states that give way (minor, stop, equal)


@functools.lru_cache(maxsize=8)
def load_roadmap(net_file: str | Path) -> RoadMap:
    """The RoadMap of a network file; cached per process, since worlds reset onto the same map."""
    net = sumolib.net.readNet(str(net_file), withInternal=True, withPedestrianConnections=True)
    lanes: dict[str, Lane] = {}
    successors: dict[str, list[str]] = {}
    light_links: dict[str, list[SignalLink]] = {}
    light_junction: dict[str, str] = {}
    stop_lanes: dict[str, tuple[str, bool]] = {}
    yielding: set[str] = set()  # first junction lane of each movement that gives way

    for edge in net.getEdges(withInternal=True):
        function = edge.getFunction()
        junction = edge.getFromNode().getID() if function else None
        driving = sorted(
            (ln for ln in edge.getLanes() if function not in ("crossing", "walkingarea") and _drives(ln)),
            key=lambda ln: ln.getIndex(),
        )
        order = [ln.getID() for ln in driving]
        for ln in edge.getLanes():
            kind = _lane_kind(function, ln)
            lane_id = ln.getID()
            side = order.index(lane_id) if lane_id in order else None
            succ = []
            for conn in ln.getOutgoing():
                succ.append(conn.getViaLaneID() or conn.getToLane().getID())
                state = conn.getState()
                if not function and conn.getViaLaneID() and not conn.getTLSID() and state in _YIELD_STATES:
                    yielding.add(conn.getViaLaneID())
                if kind is LaneKind.DRIVING and not function and conn.getTLSID():
                    tls = conn.getTLSID()
                    light_links.setdefault(tls, []).append(
                        SignalLink(
                            conn.getTLLinkIndex(), lane_id, conn.getViaLaneID(), conn.getToLane().getID()
                        )
                    )
                    light_junction[tls] = edge.getToNode().getID()
                elif kind is LaneKind.DRIVING and not function and state in _STOP_STATES:
                    stop_lanes[lane_id] = (edge.getToNode().getID(), _STOP_STATES[state])
            successors[lane_id] = succ
            lanes[lane_id] = Lane(
                id=lane_id,
                road=edge.getID(),
                index=ln.getIndex(),
                kind=kind,
                centre=np.asarray(ln.getShape(), dtype=float),
                width=float(ln.getWidth()),
                speed_limit=float(ln.getSpeed()),
                length=float(ln.getLength()),
                successors=(),
                predecessors=(),
                left=order[side + 1] if side is not None and side + 1 < len(order) else None,
                right=order[side - 1] if side is not None and side > 0 else None,
                junction=junction,
            )

    lanes = _linked(lanes, successors, yielding)
    lights, signs = _controls(lanes, light_links, light_junction, stop_lanes)
    (xmin, ymin), (xmax, ymax) = _boundary(net)
    return RoadMap(
        name=Path(net_file).parent.name,
        lanes=lanes,
        junctions=_junctions(net),
        traffic_lights=lights,
        stop_signs=signs,
        bounds=(xmin, ymin, xmax, ymax),
        source_offset=tuple(float(v) for v in net.getLocationOffset()[:2]),
    )


def _linked(lanes: dict[str, Lane], successors: dict[str, list[str]], yielding: set[str]) -> dict[str, Lane]:
    """The lanes with their successors, predecessors and whether they give way filled in."""
    predecessors: dict[str, list[str]] = {}
    for lane_id, succ in successors.items():
        for s in succ:
            predecessors.setdefault(s, []).append(lane_id)
    return {
        lid: replace(
            lane,
            successors=tuple(successors[lid]),
            predecessors=tuple(predecessors.get(lid, ())),
            must_yield=lid in yielding,
        )
        for lid, lane in lanes.items()
    }


def _junctions(net) -> dict[str, Junction]:
    """The network's junctions with an outline (internal nodes left out)."""
    junctions = {}
    for node in net.getNodes():
        if node.getType() == "internal" or len(node.getShape()) < 3:
            continue
        polygon = np.asarray(node.getShape(), dtype=float)
        junctions[node.getID()] = Junction(
            id=node.getID(),
            control=_CONTROL.get(node.getType(), "other"),
            polygon=polygon,
            centre=tuple(float(c) for c in node.getCoord()[:2]),
        )
    return junctions


def _controls(
    lanes: dict[str, Lane],
    light_links: dict[str, list[SignalLink]],
    light_junction: dict[str, str],
    stop_lanes: dict[str, tuple[str, bool]],
) -> tuple[dict[str, TrafficLight], dict[str, StopSign]]:
    """The traffic lights (their links in order, a stop line per incoming lane) and the stop signs."""
    lights = {}
    for tls, links in light_links.items():
        from_lanes = sorted({lk.from_lane for lk in links})
        lights[tls] = TrafficLight(
            id=tls,
            junction=light_junction[tls],
            links=tuple(sorted(links, key=lambda lk: (lk.index, lk.from_lane))),
            stop_lines=tuple(stop_line(lanes[lane]) for lane in from_lanes),
        )
    signs = {
        f"stop:{lane}": StopSign(f"stop:{lane}", junction, lane, stop_line(lanes[lane]), all_way)
        for lane, (junction, all_way) in sorted(stop_lanes.items())
    }
    return lights, signs


def stop_line(lane: Lane) -> StopLine:
    """The segment across the end of a lane, from its right edge to its left edge."""
    end, before = lane.centre[-1], lane.centre[-2]
    d = (end - before) / max(np.linalg.norm(end - before), 1e-9)
    left = np.array([-d[1], d[0]]) * lane.width / 2
    a, b = end - left, end + left
    return StopLine(lane.id, (float(a[0]), float(a[1])), (float(b[0]), float(b[1])))


def _drives(ln) -> bool:
    return ln.allows("passenger")


def _lane_kind(function: str, ln) -> LaneKind:
    if function == "crossing":
        return LaneKind.CROSSING
    if function == "walkingarea":
        return LaneKind.WALKINGAREA
    return LaneKind.DRIVING if _drives(ln) else LaneKind.SIDEWALK


def _boundary(net) -> tuple[tuple[float, float], tuple[float, float]]:
    xmin, ymin, xmax, ymax = net.getBoundary()
    return (float(xmin), float(ymin)), (float(xmax), float(ymax))
