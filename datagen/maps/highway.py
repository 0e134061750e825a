"""A hand-made motorway as plain nodes/edges XML: one carriageway eastbound with `size`
interchanges (an on-ramp joining from the south, then an off-ramp leaving to the south), and the
westbound carriageway across a median. netconvert's ramp guessing adds the acceleration and
deceleration lanes."""

from __future__ import annotations

import random
import xml.etree.ElementTree as ET
from pathlib import Path

from datagen.maps.spec import MapSpec

LEAD_IN = 400.0  # mainline before the first on-ramp, so traffic is flowing when it gets there
MEDIAN = 14.0  # distance between the carriageways' centre lines
RAMP_LENGTH = 250.0
RAMP_OFFSET = 60.0  # how far south the ramp ends lie
RAMP_SPEED_KMH = 60.0


def write_highway_plain(spec: MapSpec, plain: Path) -> None:
    rng = random.Random(f"drivebuckets-highway-{spec.seed}")
    lanes = rng.randint(max(2, spec.lanes[0]), max(2, spec.lanes[1]))
    speed_kmh = rng.choice(range(int(spec.speeds_kmh[0]), int(spec.speeds_kmh[1]) + 1, 10))
    ramp_kmh = min(RAMP_SPEED_KMH, speed_kmh)

    nodes = ET.Element("nodes")
    edges = ET.Element("edges")

    def node(nid: str, x: float, y: float) -> str:
        ET.SubElement(nodes, "node", id=nid, x=f"{x:.2f}", y=f"{y:.2f}", type="priority")
        return nid

    def edge(eid: str, a: str, b: str, n: int, kmh: float, priority: int) -> None:
        ET.SubElement(
            edges,
            "edge",
            id=eid,
            attrib={"from": a, "to": b},
            numLanes=str(n),
            speed=f"{kmh / 3.6:.2f}",
            priority=str(priority),
        )

    # Mainline node positions: start, then per interchange a merge and a diverge point.
    xs = [0.0]
    for k in range(spec.size):
        merge = LEAD_IN + k * spec.block
        xs += [merge, merge + spec.block / 2]
    xs.append(xs[-1] + LEAD_IN)
    main = [node(f"m{i}", x, 0.0) for i, x in enumerate(xs)]
    for i in range(len(main) - 1):
        edge(f"main{i}", main[i], main[i + 1], lanes, speed_kmh, 10)
    for k in range(spec.size):
        merge, diverge = main[1 + 2 * k], main[2 + 2 * k]
        on_start = node(f"on{k}", xs[1 + 2 * k] - RAMP_LENGTH, -RAMP_OFFSET)
        off_end = node(f"off{k}", xs[2 + 2 * k] + RAMP_LENGTH, -RAMP_OFFSET)
        edge(f"onramp{k}", on_start, merge, 1, ramp_kmh, 5)
        edge(f"offramp{k}", diverge, off_end, 1, ramp_kmh, 5)

    # The opposite carriageway, one edge per mainline edge, no ramps.
    back = [node(f"b{i}", x, MEDIAN) for i, x in enumerate(xs)]
    for i in range(len(back) - 1, 0, -1):
        edge(f"back{i - 1}", back[i], back[i - 1], lanes, speed_kmh, 10)

    ET.ElementTree(nodes).write(f"{plain}.nod.xml")
    ET.ElementTree(edges).write(f"{plain}.edg.xml")
