"""Real road networks: OpenStreetMap and OpenDRIVE files, written here from strings, imported by
netconvert into the same RoadMap a generated town gives (lights, stop signs, sidewalks, crossings),
cached by content, refused with one line when malformed, and driven: a route made on an imported
map collects a valid shard."""

from __future__ import annotations

import math
import os
import re
import shutil
from pathlib import Path

import cv2
import numpy as np
import pytest
from mcap.reader import make_reader
from mcap_protobuf.decoder import DecoderFactory

from cli.main import main
from datagen.collect import CollectConfig, collect_route
from datagen.maps import MapSpec, build_map
from datagen.maps.roadmap import load_roadmap
from datagen.routes.file import RouteFile
from datagen.shards.reader import ShardReader, is_complete
from expert.world import LaneKind

SPACING = 200.0  # metres between the OSM town's junctions
M_PER_DEG = 111_320.0


def osm_town() -> str:
    """A 3x3 grid of OSM nodes: secondary roads east-west, residential ones north-south; the centre
    signalised, a stop line on a residential approach to the south edge's middle junction (node 2),
    an all-way stop on the north edge's (node 8)."""
    lat0, lon0 = 52.52, 13.40
    dlat, dlon = SPACING / M_PER_DEG, SPACING / (M_PER_DEG * math.cos(math.radians(lat0)))

    def nid(row: int, col: int) -> int:
        return 1 + row * 3 + col

    tags = {
        5: '<tag k="highway" v="traffic_signals"/>',
        8: '<tag k="highway" v="stop"/><tag k="stop" v="all"/>',
    }
    nodes = [
        f'<node id="{nid(r, c)}" lat="{lat0 + r * dlat:.7f}" lon="{lon0 + c * dlon:.7f}">'
        f"{tags.get(nid(r, c), '')}</node>"
        for r in range(3)
        for c in range(3)
    ]
    # The stop line 15 m north of node 2, on the residential street leading into it.
    nodes.append(
        f'<node id="50" lat="{lat0 + 15.0 / M_PER_DEG:.7f}" lon="{lon0 + dlon:.7f}">'
        '<tag k="highway" v="stop"/></node>'
    )
    ways = []
    for r in range(3):
        refs = "".join(f'<nd ref="{nid(r, c)}"/>' for c in range(3))
        ways.append(
            f'<way id="{101 + r}">{refs}<tag k="highway" v="secondary"/><tag k="maxspeed" v="50"/></way>'
        )
    for c in range(3):
        column = [nid(r, c) for r in range(3)]
        if c == 1:
            column.insert(1, 50)
        refs = "".join(f'<nd ref="{n}"/>' for n in column)
        ways.append(
            f'<way id="{111 + c}">{refs}<tag k="highway" v="residential"/><tag k="maxspeed" v="30"/></way>'
        )
    return (
        '<?xml version="1.0" encoding="UTF-8"?>\n<osm version="0.6">\n'
        + "\n".join(nodes + ways)
        + "\n</osm>\n"
    )


def opendrive_cross(signal_type: str | None, speed_kmh: float = 40.0) -> str:
    """Four 150 m roads into one junction 20 m across, one lane each way, joined by a connecting road
    per movement (straight on, left, right); with `signal_type`, that signal on every arm where it
    meets the junction (1000001 a traffic light, 206 a stop sign)."""
    radius, length, width = 10.0, 150.0, 3.5
    arms = {"1": math.pi, "2": 0.0, "3": -math.pi / 2, "4": math.pi / 2}

    def lanes(*ids: int) -> str:
        return "".join(
            f'<lane id="{i}" type="driving" level="false"><link/>'
            f'<width sOffset="0" a="{width}" b="0" c="0" d="0"/>{speed}</lane>'
            for i in ids
        )

    speed = f'<speed sOffset="0" max="{speed_kmh:g}" unit="km/h"/>'
    roads, connections, next_id = [], [], 100
    for arm, heading in arms.items():
        x, y = radius * math.cos(heading), radius * math.sin(heading)
        signal = (
            f'<signals><signal s="1.0" t="3.0" id="sig{arm}" dynamic="yes" orientation="-" zOffset="0" '
            f'country="OpenDRIVE" type="{signal_type}" subtype="-1" value="-1"/></signals>'
            if signal_type
            else ""
        )
        roads.append(
            f'<road name="arm{arm}" length="{length}" id="{arm}" junction="-1">'
            '<link><predecessor elementType="junction" elementId="J"/></link>'
            f'<planView><geometry s="0" x="{x:.6f}" y="{y:.6f}" hdg="{heading:.9f}" length="{length}">'
            "<line/></geometry></planView>"
            f'<lanes><laneSection s="0"><left>{lanes(1)}</left>'
            f'<center><lane id="0" type="none" level="false"/></center><right>{lanes(-1)}</right>'
            f"</laneSection></lanes>{signal}</road>"
        )
    for a, ta in arms.items():
        for b, tb in arms.items():
            if a == b:
                continue
            heading = ta + math.pi
            turn = math.atan2(math.sin(tb - heading), math.cos(tb - heading))
            x, y = radius * math.cos(ta), radius * math.sin(ta)
            if abs(turn) < 1e-6:
                shape, size = "<line/>", 2 * radius
            else:
                shape, size = (
                    f'<arc curvature="{math.copysign(1 / radius, turn):.6f}"/>',
                    radius * math.pi / 2,
                )
            next_id += 1
            roads.append(
                f'<road length="{size:.6f}" id="{next_id}" junction="J"><link>'
                f'<predecessor elementType="road" elementId="{a}" contactPoint="start"/>'
                f'<successor elementType="road" elementId="{b}" contactPoint="start"/></link>'
                f'<planView><geometry s="0" x="{x:.6f}" y="{y:.6f}" hdg="{heading:.9f}" length="{size:.6f}">'
                f"{shape}</geometry></planView>"
                '<lanes><laneSection s="0"><center><lane id="0" type="none" level="false"/></center>'
                '<right><lane id="-1" type="driving" level="false"><link><predecessor id="1"/>'
                f'<successor id="-1"/></link><width sOffset="0" a="{width}" b="0" c="0" d="0"/>{speed}</lane>'
                "</right></laneSection></lanes></road>"
            )
            connections.append(
                f'<connection id="{next_id}" incomingRoad="{a}" connectingRoad="{next_id}" '
                'contactPoint="start"><laneLink from="1" to="-1"/></connection>'
            )
    return (
        '<?xml version="1.0" standalone="yes"?>\n<OpenDRIVE>'
        '<header revMajor="1" revMinor="4" name="cross" version="1"/>\n'
        + "\n".join(roads)
        + f'\n<junction id="J" name="cross">{"".join(connections)}</junction>\n</OpenDRIVE>\n'
    )


def roads_after(roadmap, lane_id: str) -> set[str]:
    """The roads a lane leads to through its junction (a turn may pass several junction lanes)."""
    found, todo = set(), list(roadmap.lanes[lane_id].successors)
    while todo:
        lane = roadmap.lanes[todo.pop()]
        if lane.junction:
            todo += lane.successors
        else:
            found.add(lane.road)
    return found


def write(folder: Path, name: str, text: str) -> Path:
    folder.mkdir(parents=True, exist_ok=True)
    path = folder / name
    path.write_text(text)
    return path


def spec_file(folder: Path, kind: str, source: str, extra: str = "") -> Path:
    """A map spec naming `source` relative to the spec's own folder, as a user writes one."""
    return write(folder, f"{kind}.toml", f'[map]\nkind = "{kind}"\nfile = "{source}"\n{extra}')


def test_osm_town_has_its_lights_stop_signs_and_guessed_sidewalks_and_crossings(tmp_path):
    write(tmp_path / "osm", "town.osm", osm_town())
    spec = MapSpec.load(spec_file(tmp_path / "osm", "osm", "town.osm"))
    assert spec.file == str(tmp_path / "osm" / "town.osm") and len(spec.sha256) == 64
    roadmap = load_roadmap(build_map(spec, tmp_path / "maps").net_file)
    kinds = {lane.kind for lane in roadmap.lanes.values()}
    assert {LaneKind.DRIVING, LaneKind.SIDEWALK, LaneKind.CROSSING, LaneKind.WALKINGAREA} <= kinds
    assert [light.junction for light in roadmap.traffic_lights.values()] == ["5"]
    controls = {jid: j.control for jid, j in roadmap.junctions.items()}
    assert controls["5"] == "traffic_light" and controls["2"] == "priority_stop"
    assert controls["8"] == "allway_stop" and controls["4"] == "priority"
    # At node 2 the residential street stops and the secondary road has right of way.
    stops = [s for s in roadmap.stop_signs.values() if s.junction == "2"]
    assert stops and not any(s.all_way for s in stops)
    assert all(round(roadmap.lanes[s.lane].speed_limit * 3.6) == 30 for s in stops)
    limits = {round(lane.speed_limit * 3.6) for lane in roadmap.driving_lanes() if not lane.junction}
    assert limits == {30, 50}
    xmin, ymin, xmax, ymax = roadmap.bounds
    assert 2 * SPACING - 5 < xmax - xmin < 2 * SPACING + 30  # projected to metres (UTM)


@pytest.mark.parametrize(
    "signal, control",
    [("1000001", "traffic_light"), ("206", "allway_stop"), (None, "priority")],
    ids=["lights", "stop-signs", "none"],
)
def test_opendrive_junction_keeps_the_files_signals(tmp_path, signal, control):
    write(tmp_path, "cross.xodr", opendrive_cross(signal))
    spec = MapSpec.load(spec_file(tmp_path, "opendrive", "cross.xodr"))
    roadmap = load_roadmap(build_map(spec, tmp_path / "maps").net_file)
    assert roadmap.junctions["J"].control == control
    assert bool(roadmap.traffic_lights) == (control == "traffic_light")
    assert bool(roadmap.stop_signs) == (control == "allway_stop")
    driving = [lane for lane in roadmap.driving_lanes() if not lane.junction]
    assert {lane.road for lane in driving} == {"1", "-1", "2", "-2", "3", "-3", "4", "-4"}
    assert {round(lane.speed_limit * 3.6) for lane in driving} == {40}  # the file's, not a default
    # The file has no sidewalks: netconvert guesses them, and the crossings over each arm.
    kinds = [lane.kind for lane in roadmap.lanes.values()]
    assert kinds.count(LaneKind.SIDEWALK) == 8 and kinds.count(LaneKind.CROSSING) == 4
    # The file's connecting roads are the movements: from arm 1 straight, left and right onto the
    # other three arms (SUMO names the lanes against a road's OpenDRIVE direction "-<id>").
    assert roads_after(roadmap, "1_1") == {"-2", "-3", "-4"}


def test_without_sidewalks_an_import_has_roads_alone(tmp_path):
    write(tmp_path, "town.osm", osm_town())
    spec = MapSpec.load(spec_file(tmp_path, "osm", "town.osm", "sidewalks = false\n"))
    roadmap = load_roadmap(build_map(spec, tmp_path / "maps").net_file)
    assert {lane.kind for lane in roadmap.lanes.values()} == {LaneKind.DRIVING}
    controls = {jid: j.control for jid, j in roadmap.junctions.items()}
    assert controls["5"] == "traffic_light" and controls["2"] == "priority_stop"


def test_guess_lights_adds_lights_where_the_file_has_none(tmp_path):
    write(tmp_path, "fast.xodr", opendrive_cross(None, speed_kmh=70.0))
    plain = MapSpec.load(spec_file(tmp_path, "opendrive", "fast.xodr"))
    guessed = MapSpec.load(spec_file(tmp_path, "opendrive", "fast.xodr", "guess_lights = true\n"))
    for spec, control in ((plain, "priority"), (guessed, "traffic_light")):
        assert load_roadmap(build_map(spec, tmp_path / "maps").net_file).junctions["J"].control == control


def test_cache_keys_on_the_files_content_not_its_path_or_time(tmp_path):
    source = write(tmp_path / "a", "cross.xodr", opendrive_cross("1000001"))
    first = build_map(MapSpec(kind="opendrive", file=str(source)), tmp_path / "maps")
    stamp = first.net_file.stat().st_mtime_ns
    moved = write(tmp_path / "b", "renamed.xodr", source.read_text())
    os.utime(moved, (1, 1))
    again = build_map(MapSpec(kind="opendrive", file=str(moved)), tmp_path / "maps")
    assert again.key == first.key and again.net_file.stat().st_mtime_ns == stamp
    elsewhere = build_map(MapSpec(kind="opendrive", file=str(moved)), tmp_path / "other")
    assert elsewhere.net_file.read_bytes() == first.net_file.read_bytes()
    source.write_text(opendrive_cross("206"))
    changed = build_map(MapSpec(kind="opendrive", file=str(source)), tmp_path / "maps")
    assert changed.key != first.key
    assert sorted(p.name for p in (tmp_path / "maps").iterdir()) == sorted([first.key, changed.key])


@pytest.mark.parametrize(
    "name, text, spec_extra, problem",
    [
        ("broken.osm", '<osm version="0.6"><node id="1" lat="52" lon="13">\n</osm>', "", "not valid XML"),
        ("nolat.osm", '<osm version="0.6"><node id="1" lat="north" lon="13"/></osm>', "", "netconvert"),
        ("empty.osm", '<osm version="0.6"><node id="1" lat="52" lon="13"/></osm>', "", "netconvert"),
        ("cross.xodr", opendrive_cross(None), "", "not an osm file (its root element is <OpenDRIVE>"),
        ("town.osm", osm_town(), 'sha256 = "0123abcd"\n', "has changed since this spec was written"),
        (None, None, "", "No such file"),
    ],
    ids=["bad-xml", "rejected", "no-roads", "wrong-format", "changed", "missing"],
)
def test_malformed_import_exits_2_naming_the_file(tmp_path, capsys, name, text, spec_extra, problem):
    source = write(tmp_path, name, text) if name else tmp_path / "absent.osm"
    spec = spec_file(tmp_path, "osm", source.name, spec_extra)
    maps = tmp_path / "maps"
    assert main(["datagen", "map", str(spec), "--out", str(maps)]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and str(source) in err[0] and problem in err[0], err
    assert not maps.exists() or not any(maps.iterdir())  # nothing half-built left in the cache


@pytest.mark.parametrize(
    "text, problem",
    [
        ('kind = "grid"\nfile = "town.osm"\n', "file does not apply to kind 'grid'"),
        ('kind = "osm"\nfile = "town.osm"\nsize = 3\n', "size does not apply to kind 'osm'"),
        ('kind = "opendrive"\n', "file must name the opendrive file to import"),
    ],
    ids=["import-key-on-grid", "generated-key-on-osm", "no-file"],
)
def test_each_family_of_kinds_refuses_the_others_keys(tmp_path, capsys, text, problem):
    write(tmp_path, "town.osm", osm_town())
    spec = write(tmp_path, "spec.toml", text)
    assert main(["datagen", "map", str(spec), "--out", str(tmp_path / "maps")]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and str(spec) in err[0] and problem in err[0], err


@pytest.fixture(scope="module")
def osm_routes(tmp_path_factory):
    """Routes of two types on the OSM town: StopSign fits, HighwayMerge (a motorway's) does not."""
    root = tmp_path_factory.mktemp("osm-routes")
    write(root / "src", "town.osm", osm_town())
    spec = spec_file(root / "src", "osm", "town.osm")
    out = root / "routes"
    args = ["datagen", "routes", "--map", spec, "--out", out, "--scenarios", "StopSign,HighwayMerge"]
    assert main([str(a) for a in args]) == 0
    return out


@pytest.mark.e2e
def test_routes_on_an_imported_map_name_it_and_skip_what_does_not_fit(osm_routes, capsys):
    files = sorted(osm_routes.glob("*.toml"))
    assert [f.name for f in files] == ["StopSign-train-0000.toml"]
    route = RouteFile.load(files[0])
    assert route.map.kind == "osm" and route.map.file.endswith("town.osm") and len(route.map.sha256) == 64
    assert main(["datagen", "check", str(files[0])]) == 0
    assert "1 route files valid" in capsys.readouterr().out


@pytest.mark.e2e
def test_a_route_whose_map_file_has_changed_is_refused(osm_routes, tmp_path, capsys):
    original = osm_routes / "StopSign-train-0000.toml"
    moved = write(tmp_path, "town.osm", Path(RouteFile.load(original).map.file).read_text())
    text = re.sub(r'file = ".*"', f'file = "{moved.name}"', original.read_text())
    route = write(tmp_path, original.name, text)
    assert RouteFile.load(route).map.file == str(moved)  # a relative path is the route file's neighbour
    moved.write_text(moved.read_text().replace('v="30"', 'v="40"'))
    assert main(["datagen", "check", str(route), "--maps", str(osm_routes / "maps")]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and str(route) in err[0] and "has changed since" in err[0], err


@pytest.mark.e2e
def test_a_route_on_an_imported_map_collects_a_valid_shard(osm_routes, tmp_path):
    data = tmp_path / "data"
    row = collect_route(osm_routes / "StopSign-train-0000.toml", data, osm_routes / "maps", CollectConfig())
    shard = Path(row["shard"])
    assert row["status"] == "collected" and is_complete(shard)
    with open(shard, "rb") as f:
        reader = make_reader(f, decoder_factories=[DecoderFactory()])
        _, _, _, image = next(iter(reader.iter_decoded_messages(topics=["/camera/front"])))
    frame = cv2.imdecode(np.frombuffer(image.data, np.uint8), cv2.IMREAD_COLOR)
    assert frame.shape[:2] == (256, 512) and frame.std() > 10  # the camera drew a scene, not a blank
    with ShardReader(shard) as reader:
        result = reader.metadata["result"]
        labels = reader.labels()
    assert result["status"] == "Completed" and float(result["route_completion"]) == 100.0
    assert "stop_sign_infraction" not in result["infractions"]
    assert any(frame["leading"]["type"] == "stop_sign" for frame in labels)  # the file's stop sign


def test_copying_a_spec_and_its_file_elsewhere_resolves_the_file_beside_the_spec(tmp_path):
    write(tmp_path / "here", "cross.xodr", opendrive_cross(None))
    spec_file(tmp_path / "here", "opendrive", "cross.xodr")
    shutil.copytree(tmp_path / "here", tmp_path / "there")
    here = MapSpec.load(tmp_path / "here" / "opendrive.toml")
    there = MapSpec.load(tmp_path / "there" / "opendrive.toml")
    assert there.file == str(tmp_path / "there" / "cross.xodr") and there.key("v") == here.key("v")
