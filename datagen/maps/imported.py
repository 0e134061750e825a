"""Real road networks: an OpenStreetMap or OpenDRIVE file imported by netconvert into a SUMO network.

netconvert reads the roads, lanes, speed limits and traffic lights the file has (OSM
`highway=traffic_signals` nodes, OpenDRIVE dynamic signals), the sidewalks and crossings it has
(OSM tags and footways; OpenDRIVE sidewalk lanes, through SUMO's pedestrian typemaps), and guesses
sidewalks and crossings on the town streets that lack them; `sidewalks = false` imports the roads
alone. With `guess_lights` it also guesses lights at busy junctions the file leaves unsignalised.
It keeps only what cars (and walkers) use, and only the largest connected part, so background
traffic can route between any two roads.

netconvert does not read stop signs from either format (SUMO issue #15675 for OSM), so they are
read here and set as junction types in a second netconvert pass over the imported network: an OSM
`highway=stop` node makes the junction it lies at or leads to `priority_stop` (`allway_stop` with
`stop=all`); an OpenDRIVE stop signal (type 206, as in CARLA's towns) does the same for the
junction at its end of the road, and a junction every road into which has one is `allway_stop`.

Anything wrong with the file is one InputError naming it: not XML, not of the spec's format,
rejected by netconvert, or holding no road a car may drive on.
"""

from __future__ import annotations

import math
import xml.etree.ElementTree as ET
from pathlib import Path

import sumolib

from datagen.errors import InputError
from datagen.maps.spec import MapSpec, file_sha256
from datagen.sumo_env import run_tool, sumo_home

ROOT_TAG = {"osm": "osm", "opendrive": "OpenDRIVE"}
TYPEMAP = {"osm": "osmNetconvert.typ.xml", "opendrive": "opendriveNetconvert.typ.xml"}
# Footways and sidewalk lanes: read only where the spec asks for sidewalks.
PEDESTRIAN_TYPEMAP = {
    "osm": "osmNetconvertPedestrians.typ.xml",
    "opendrive": "opendriveNetconvertPedestrians.typ.xml",
}
# SUMO's recommended OSM import (docs: Networks/Import/OpenStreetMap): join the clusters of nodes
# OSM draws at one crossroads, turn signal nodes around a junction into its light.
OSM_ARGS = ["--geometry.remove", "--ramps.guess", "--junctions.join", "--tls.guess-signals", "--tls.join"]
OSM_PEDESTRIAN_ARGS = ["--osm.sidewalks", "--osm.crossings"]
# Turns through OpenDRIVE junctions follow the file's connecting roads, not a spline of SUMO's.
OPENDRIVE_ARGS = ["--opendrive.internal-shapes"]
STOP_SIGNAL_TYPES = {"206"}  # OpenDRIVE signal types that are a stop sign (German StVO code)
STOP_RADIUS = 30.0  # metres from an OSM stop node to the junction it belongs to


def import_network(spec: MapSpec, net: Path, shared_args: list[str], work: Path) -> None:
    """Write the network of `spec`'s file to `net`; `shared_args` are the options every map gets."""
    root = _read_source(spec)
    first = work / "imported.net.xml"
    typemaps = [TYPEMAP[spec.kind], *([PEDESTRIAN_TYPEMAP[spec.kind]] if spec.sidewalks else [])]
    args = [
        f"--{'osm' if spec.kind == 'osm' else 'opendrive'}-files",
        spec.file,
        "--type-files",
        ",".join(str(sumo_home() / "data" / "typemap" / name) for name in typemaps),
        "--output-file",
        str(first),
        "--keep-edges.by-vclass",
        "passenger,pedestrian" if spec.sidewalks else "passenger",
        "--remove-edges.isolated",
        "--keep-edges.components",
        "1",
        *(OSM_ARGS if spec.kind == "osm" else OPENDRIVE_ARGS),
        *(OSM_PEDESTRIAN_ARGS if spec.kind == "osm" and spec.sidewalks else []),
        *(["--tls.guess"] if spec.guess_lights else []),
        *shared_args,
    ]
    _netconvert(spec, args, work)
    if file_sha256(spec.file) != spec.sha256:  # else the cache would hold new content under the old key
        raise InputError(f"{spec.file}: changed while it was being imported (its sha256 is not the spec's)")
    stops = _stop_junctions(spec, root, sumolib.net.readNet(str(first)))
    if not stops:
        first.rename(net)
        return
    patch = work / "stops.nod.xml"
    nodes = ET.Element("nodes")
    for node, kind in sorted(stops.items()):
        ET.SubElement(nodes, "node", id=node, type=kind)
    ET.ElementTree(nodes).write(patch)
    patched = ["--sumo-net-file", str(first), "--node-files", str(patch), "--output-file", str(net)]
    _netconvert(spec, [*patched, "--no-warnings"], work)
    first.unlink()
    patch.unlink()


def _read_source(spec: MapSpec) -> ET.Element:
    """The file's XML root, refused with one line when it is not XML of the spec's format."""
    try:
        root = ET.parse(spec.file).getroot()
    except ET.ParseError as exc:
        raise InputError(f"{spec.file}: not valid XML ({exc})") from None
    except OSError as exc:
        raise InputError(f"{spec.file}: cannot read it ({exc.strerror or exc})") from None
    if root.tag != ROOT_TAG[spec.kind]:
        raise InputError(
            f"{spec.file}: not an {spec.kind} file (its root element is <{root.tag}>, "
            f"an {spec.kind} file's is <{ROOT_TAG[spec.kind]}>)"
        )
    return root


def _netconvert(spec: MapSpec, args: list[str], work: Path) -> None:
    try:
        run_tool("netconvert", args, cwd=work)
    except RuntimeError as exc:
        raise InputError(f"{spec.file}: not an {spec.kind} file netconvert can import ({exc})") from None


def _stop_junctions(spec: MapSpec, root: ET.Element, net) -> dict[str, str]:
    """The junction type each stop sign of the file sets: {SUMO node id: priority_stop|allway_stop}."""
    if not any(e.allows("passenger") for e in net.getEdges()):
        raise InputError(f"{spec.file}: no road a car may drive on (netconvert imported none)")
    stops = _osm_stops(root, net) if spec.kind == "osm" else _opendrive_stops(root, net)
    # A light rules its junction: a stop sign the file also has there changes nothing.
    return {node: kind for node, kind in stops.items() if "traffic_light" not in net.getNode(node).getType()}


def _osm_stops(root: ET.Element, net) -> dict[str, str]:
    """Each `highway=stop` node's junction: the node itself where ways meet there, else the nearest
    junction (three or more neighbours) along its way within STOP_RADIUS, as OSM tags a stop line
    on the approach. Distances are local flat-earth metres, exact enough at this range."""
    where = {n.get("id"): (float(n.get("lat")), float(n.get("lon"))) for n in root.iter("node")}
    ways = [
        [nd.get("ref") for nd in way.iter("nd") if nd.get("ref") in where]
        for way in root.iter("way")
        if any(t.get("k") == "highway" for t in way.iter("tag"))
    ]
    neighbours: dict[str, set[str]] = {}
    for refs in ways:
        for a, b in zip(refs[:-1], refs[1:], strict=True):
            neighbours.setdefault(a, set()).add(b)
            neighbours.setdefault(b, set()).add(a)

    def metres(a: str, b: str) -> float:
        (lat0, lon0), (lat1, lon1) = where[a], where[b]
        return 111_320.0 * math.hypot(lat1 - lat0, (lon1 - lon0) * math.cos(math.radians(lat0)))

    def is_junction(node: str) -> bool:
        return len(neighbours.get(node, ())) >= 3

    sumo_node = {}  # OSM node id -> the SUMO junction it became (joined clusters hold several)
    for node in net.getNodes():
        nid = node.getID()
        for part in nid.removeprefix("cluster_").split("_") if nid.startswith("cluster_") else [nid]:
            sumo_node[part] = nid
    stops: dict[str, str] = {}
    for node in root.iter("node"):
        tags = {t.get("k"): t.get("v") for t in node.iter("tag")}
        stop = node.get("id")
        if tags.get("highway") != "stop" or stop not in neighbours:
            continue
        found = [(0.0, stop)] if is_junction(stop) else []
        for refs in ways:
            for i in (k for k, ref in enumerate(refs) if ref == stop):
                for step in (-1, 1):
                    j, dist = i, 0.0
                    while 0 <= j + step < len(refs) and dist <= STOP_RADIUS:
                        dist += metres(refs[j], refs[j + step])
                        j += step
                        if is_junction(refs[j]):
                            found.append((dist, refs[j]))
                            break
        found = [(d, n) for d, n in found if d <= STOP_RADIUS and n in sumo_node]
        if found:
            jid = sumo_node[min(found)[1]]
            all_way = tags.get("stop") == "all" or stops.get(jid) == "allway_stop"
            stops[jid] = "allway_stop" if all_way else "priority_stop"
    return stops


def _opendrive_stops(root: ET.Element, net) -> dict[str, str]:
    """Each stop signal's junction: the one linked at the end of its road the signal is nearer."""
    approaches: dict[str, set[str]] = {}  # junction -> roads into it
    stopped: dict[str, set[str]] = {}  # junction -> roads into it with a stop sign
    for road in root.iter("road"):
        if road.get("junction", "-1") != "-1":
            continue  # a connecting road inside a junction
        link = road.find("link")
        ends = {}
        for end in ("predecessor", "successor"):
            el = link.find(end) if link is not None else None
            if el is not None and el.get("elementType") == "junction":
                ends[end] = el.get("elementId")
                approaches.setdefault(ends[end], set()).add(road.get("id"))
        length = float(road.get("length", "0"))
        for signal in road.iter("signal"):
            if signal.get("type") not in STOP_SIGNAL_TYPES:
                continue
            end = "predecessor" if float(signal.get("s", "0")) < length / 2 else "successor"
            if end in ends:
                stopped.setdefault(ends[end], set()).add(road.get("id"))
    nodes = {node.getID() for node in net.getNodes()}
    return {
        junction: "allway_stop" if roads >= approaches[junction] else "priority_stop"
        for junction, roads in stopped.items()
        if junction in nodes
    }
