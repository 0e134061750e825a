"""Maps built by netgenerate/netconvert from a spec: deterministic, cached, with the features a
town or a highway needs, and bad specs refused with one clear line."""

from __future__ import annotations

import pytest

from cli.main import main
from datagen.errors import InputError
from datagen.maps import MapSpec, build_map
from datagen.maps.roadmap import load_roadmap
from expert.world import LaneKind


def test_same_spec_gives_identical_map(tmp_path):
    spec = MapSpec(kind="random", seed=11, size=4)
    a = build_map(spec, tmp_path / "a").net_file.read_bytes()
    b = build_map(spec, tmp_path / "b").net_file.read_bytes()
    assert a == b
    other = build_map(MapSpec(kind="random", seed=12, size=4), tmp_path / "a").net_file.read_bytes()
    assert other != a


def test_built_map_is_cached(tmp_path):
    spec = MapSpec(kind="grid", seed=1, size=3)
    first = build_map(spec, tmp_path)
    stamp = first.net_file.stat().st_mtime_ns
    again = build_map(spec, tmp_path)
    assert again.net_file == first.net_file and again.net_file.stat().st_mtime_ns == stamp
    assert [p.name for p in tmp_path.iterdir()] == [first.key]  # no temporary folders left behind


@pytest.mark.parametrize("kind", ["grid", "spider", "random"])
def test_town_has_lights_stops_sidewalks_and_crossings(tmp_path, kind):
    spec = MapSpec(
        kind=kind,
        seed=3,
        size=4,
        lanes=(1, 3),
        speeds_kmh=(30.0, 80.0),
        junctions={"traffic_light": 0.5, "allway_stop": 0.25, "priority_stop": 0.25},
    )
    roadmap = load_roadmap(build_map(spec, tmp_path).net_file)
    kinds = {lane.kind for lane in roadmap.lanes.values()}
    assert {LaneKind.DRIVING, LaneKind.SIDEWALK, LaneKind.CROSSING} <= kinds
    assert roadmap.traffic_lights and roadmap.stop_signs
    controls = {j.control for j in roadmap.junctions.values()}
    assert {"traffic_light", "allway_stop"} <= controls
    limits = {round(lane.speed_limit * 3.6) for lane in roadmap.driving_lanes() if not lane.junction}
    assert min(limits) >= 30 and max(limits) <= 80 and len(limits) > 1
    for light in roadmap.traffic_lights.values():  # every stop line sits at the end of its lane
        for line in light.stop_lines:
            end = roadmap.lanes[line.lane].centre[-1]
            mid = ((line.a[0] + line.b[0]) / 2, (line.a[1] + line.b[1]) / 2)
            assert abs(mid[0] - end[0]) < 1e-6 and abs(mid[1] - end[1]) < 1e-6


def test_highway_has_ramps_and_no_sidewalks(tmp_path):
    roadmap = load_roadmap(
        build_map(
            MapSpec(kind="highway", seed=2, size=2, block=1000.0, lanes=(3, 3), speeds_kmh=(100.0, 120.0)),
            tmp_path,
        ).net_file
    )
    roads = {lane.road for lane in roadmap.lanes.values()}
    assert {"onramp0", "offramp0", "onramp1", "offramp1"} <= roads
    assert all(lane.kind is LaneKind.DRIVING for lane in roadmap.lanes.values())
    # The on-ramp leads into the mainline: follow it through the junction.
    ramp = roadmap.lanes["onramp0_0"]
    reached = {roadmap.lanes[s].road for via in ramp.successors for s in roadmap.lanes[via].successors}
    assert any(r.startswith("main") for r in reached)


@pytest.mark.parametrize(
    "text, problem",
    [
        ('kind = "maze"', "kind must be one of"),
        ('kind = "grid"\nlanes = [1, 5]', "lanes must be"),
        ('kind = "grid"\nsize = 40', "size must be"),
        ('kind = "grid"\nspeeds_kmh = [10, 50]', "speeds_kmh must be"),
        ('kind = "grid"\nroundabouts = true', "unknown key 'roundabouts'"),
        ('kind = "grid"\n[junctions]\ntraffic_circle = 1.0', "unknown type 'traffic_circle'"),
        ("kind = grid", "not valid TOML"),
        ('kind = "grid"\n[junctions]\ntraffic_light = inf', "junctions shares must be finite"),
        ('kind = "grid"\nblock = nan', "block must be"),
        ('kind = "highway"\nsize = true', "size must be an integer"),
        ('kind = "grid"\nlanes = [true, 2]', "lanes must be"),
    ],
)
def test_malformed_spec_exits_2_naming_file_and_problem(tmp_path, capsys, text, problem):
    spec = tmp_path / "bad.toml"
    spec.write_text(text)
    assert main(["datagen", "map", str(spec), "--out", str(tmp_path / "maps")]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and str(spec) in err[0] and problem in err[0]
    assert not (tmp_path / "maps").exists()


def test_missing_spec_file(tmp_path):
    with pytest.raises(InputError, match="no such file"):
        MapSpec.load(tmp_path / "nope.toml")


def test_spec_file_builds_and_summarises(tmp_path, capsys):
    spec = tmp_path / "town.toml"
    spec.write_text('[map]\nkind = "grid"\nseed = 4\nsize = 3\nlanes = [1, 2]\n')
    assert main(["datagen", "map", str(spec), "--out", str(tmp_path / "maps")]) == 0
    out = capsys.readouterr().out
    assert "grid, seed 4, size 3" in out and "traffic lights" in out
