"""Build SUMO networks from a `MapSpec` with netgenerate/netconvert, cached by the spec's content.

Towns: netgenerate draws the topology (grid, spider or random) as plain XML; we then give every
street (a chain of edges that continue straight through junctions, both directions) its number of
lanes and speed limit, give every junction where three or more roads meet a control type, and let
netconvert build the network with sidewalks, crossings and walking areas. Everything random is drawn
from the spec's seed, and the timestamp SUMO writes into its header is dropped, so the same spec
gives a byte-identical file.

Imported maps (OSM, OpenDRIVE): netconvert reads the file (datagen.maps.imported) with the options
every map gets, so an imported town has the same kinds of lane, junction and control a generated one
has; it is cached by the file's content.

A map is built in a temporary folder inside the cache and renamed into place when complete, so
parallel collectors that need the same map never see half of one.
"""

from __future__ import annotations

import json
import math
import os
import random
import re
import shutil
import tempfile
import xml.etree.ElementTree as ET
from dataclasses import dataclass
from pathlib import Path

from datagen.maps.highway import write_highway_plain
from datagen.maps.imported import import_network
from datagen.maps.spec import MapSpec
from datagen.sumo_env import run_tool, sumo_version
from expert.geometry import wrap_angle

NET_FILE = "map.net.xml"
SPEC_FILE = "spec.json"
LANE_WIDTH = 3.5
SIDEWALK_WIDTH = 2.5
# Sidewalks go on every generated town street; on an imported map only where the file has none and
# the street is a town street (up to 50 km/h), as a real town has them.
GENERATED_SIDEWALK_MAX_SPEED = 30.0
IMPORTED_SIDEWALK_MAX_SPEED = 13.9
# Two edges continue each other as one street when they meet at most this far from straight.
STRAIGHT_DEG = 40.0


def builder_version() -> str:
    """Bump the first part whenever this module changes what it writes."""
    return f"1/sumo-{sumo_version()}"


@dataclass(frozen=True)
class BuiltMap:
    spec: MapSpec
    key: str
    net_file: Path


def build_map(spec: MapSpec, cache_dir: str | Path) -> BuiltMap:
    """The network for `spec`, from the cache when it was built before."""
    cache_dir = Path(cache_dir).resolve()  # SUMO tools run inside the work folder
    key = spec.key(builder_version())
    final = cache_dir / key
    if (final / NET_FILE).exists():
        return BuiltMap(spec, key, final / NET_FILE)
    cache_dir.mkdir(parents=True, exist_ok=True)
    work = Path(tempfile.mkdtemp(prefix=f".{key}.", dir=cache_dir))
    try:
        net = work / NET_FILE
        if spec.is_imported:
            import_network(spec, net, _shared_args(spec), work)
        else:
            _generate(spec, work, net)
        _drop_generated_header(net)
        (work / SPEC_FILE).write_text(json.dumps(spec.to_dict(), indent=2, sort_keys=True) + "\n")
        for leftover in work.glob("plain*"):
            leftover.unlink()
        try:
            os.rename(work, final)
        except OSError:
            if not (final / NET_FILE).exists():  # not a lost race with another builder: a real failure
                raise
    finally:
        shutil.rmtree(work, ignore_errors=True)
    return BuiltMap(spec, key, final / NET_FILE)


def _generate(spec: MapSpec, work: Path, net: Path) -> None:
    plain = work / "plain"
    if spec.is_town:
        _write_town_plain(spec, work, plain)
    else:
        write_highway_plain(spec, plain)
    args = ["--node-files", f"{plain}.nod.xml", "--edge-files", f"{plain}.edg.xml", "--output-file", str(net)]
    args += ["--default.lanewidth", str(LANE_WIDTH), "--seed", str(spec.seed), *_shared_args(spec)]
    if not spec.is_town:
        args += ["--ramps.guess"]
    run_tool("netconvert", args, cwd=work)


def _shared_args(spec: MapSpec) -> list[str]:
    """The netconvert options of every map, generated or imported."""
    args = ["--junctions.corner-detail", "5", "--no-turnarounds.except-deadend",
            "--tls.default-type", "static", "--no-warnings"]  # fmt: skip
    if spec.sidewalks and spec.kind != "highway":
        max_speed = IMPORTED_SIDEWALK_MAX_SPEED if spec.is_imported else GENERATED_SIDEWALK_MAX_SPEED
        args += ["--sidewalks.guess", "--sidewalks.guess.max-speed", f"{max_speed:g}",
                 "--sidewalks.guess.min-speed", "0", "--default.sidewalk-width", str(SIDEWALK_WIDTH),
                 "--crossings.guess", "--walkingareas"]  # fmt: skip
    return args


def _write_town_plain(spec: MapSpec, work: Path, plain: Path) -> None:
    topology = {
        "grid": ["--grid", "--grid.number", str(spec.size), "--grid.length", str(spec.block)],
        "spider": [
            "--spider",
            "--spider.arm-number",
            "6",
            "--spider.circle-number",
            str(spec.size),
            "--spider.space-radius",
            str(spec.block),
        ],
        "random": [
            "--rand",
            "--rand.iterations",
            str(spec.size * spec.size),
            "--rand.min-distance",
            str(spec.block * 0.8),
            "--rand.max-distance",
            str(spec.block * 1.4),
            "--rand.min-angle",
            "60",
        ],
    }[spec.kind]
    run_tool(
        "netgenerate",
        [
            *topology,
            "--seed",
            str(spec.seed),
            "--plain-output-prefix",
            str(plain),
            "--output-file",
            str(work / "topology.net.xml"),
            "--no-warnings",
        ],
        cwd=work,
    )
    (work / "topology.net.xml").unlink()
    nodes_tree = ET.parse(f"{plain}.nod.xml")
    edges_tree = ET.parse(f"{plain}.edg.xml")
    _assign_streets(spec, nodes_tree.getroot(), edges_tree.getroot())
    nodes_tree.write(f"{plain}.nod.xml")
    edges_tree.write(f"{plain}.edg.xml")
    for extra in ("con", "tll"):  # recomputed by netconvert from the new lanes and node types
        Path(f"{plain}.{extra}.xml").unlink(missing_ok=True)


def _assign_streets(spec: MapSpec, nodes: ET.Element, edges: ET.Element) -> None:
    """Give each street its lanes and speed, each junction its control type, drawn from the seed."""
    rng = random.Random(f"drivebuckets-map-{spec.seed}")
    pos = {n.get("id"): (float(n.get("x")), float(n.get("y"))) for n in nodes.iter("node")}
    edge_list = list(edges.iter("edge"))
    streets = _streets(edge_list, pos)
    speeds = [v for v in range(int(spec.speeds_kmh[0]), int(spec.speeds_kmh[1]) + 1, 10)] or [
        spec.speeds_kmh[0]
    ]
    for street in sorted(streets, key=min):
        lanes = rng.randint(*spec.lanes)
        speed_kmh = rng.choice(speeds)
        for edge in street:
            e = edge_list[edge]
            e.set("numLanes", str(lanes))
            e.set("speed", f"{speed_kmh / 3.6:.2f}")
            # Bigger, faster streets have right of way at priority and minor-stop junctions.
            e.set("priority", str(lanes * 10 + speed_kmh // 10))
            e.attrib.pop("type", None)
    neighbours: dict[str, set[str]] = {nid: set() for nid in pos}
    for e in edge_list:
        neighbours[e.get("from")].add(e.get("to"))
        neighbours[e.get("to")].add(e.get("from"))
    types, weights = zip(*sorted(spec.junctions.items()), strict=True)
    for node in nodes.iter("node"):
        if len(neighbours[node.get("id")]) >= 3:
            node.set("type", rng.choices(types, weights=weights)[0])
        else:
            node.set("type", "priority")


def _streets(edges: list[ET.Element], pos: dict[str, tuple[float, float]]) -> list[set[int]]:
    """Group edges into streets: an edge, its reverse, and edges that continue straight on.

    At every node, incoming and outgoing edges are paired greedily by straightness (within
    STRAIGHT_DEG); pairs and reverse edges are joined with a union-find.
    """
    parent = list(range(len(edges)))

    def find(i: int) -> int:
        while parent[i] != i:
            parent[i] = parent[parent[i]]
            i = parent[i]
        return i

    def union(i: int, j: int) -> None:
        parent[find(i)] = find(j)

    by_ends = {(e.get("from"), e.get("to")): i for i, e in enumerate(edges)}
    incoming: dict[str, list[int]] = {}
    outgoing: dict[str, list[int]] = {}
    for i, e in enumerate(edges):
        rev = by_ends.get((e.get("to"), e.get("from")))
        if rev is not None:
            union(i, rev)
        incoming.setdefault(e.get("to"), []).append(i)
        outgoing.setdefault(e.get("from"), []).append(i)

    def heading(i: int) -> float:
        (x0, y0), (x1, y1) = pos[edges[i].get("from")], pos[edges[i].get("to")]
        return math.atan2(y1 - y0, x1 - x0)

    for node, ins in incoming.items():
        pairs = []
        for i in ins:
            for j in outgoing.get(node, []):
                if edges[j].get("to") == edges[i].get("from"):
                    continue  # the reverse edge: a U-turn, not a continuation
                turn = abs(wrap_angle(heading(j) - heading(i)))
                if math.degrees(turn) <= STRAIGHT_DEG:
                    pairs.append((turn, i, j))
        used_in, used_out = set(), set()
        for _, i, j in sorted(pairs):
            if i not in used_in and j not in used_out:
                used_in.add(i)
                used_out.add(j)
                union(i, j)
    groups: dict[int, set[int]] = {}
    for i in range(len(edges)):
        groups.setdefault(find(i), set()).add(i)
    return list(groups.values())


_HEADER = re.compile(r"<!-- generated on .*?-->\s*", re.DOTALL)


def _drop_generated_header(net: Path) -> None:
    """SUMO stamps the build time into a comment; without it equal specs give equal bytes."""
    text = net.read_text()
    net.write_text(_HEADER.sub("", text, count=1))
