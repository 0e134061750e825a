"""highway-env as the second world: route files carry the environment, a route collects to the same
kind of shard as a SUMO route (the shard tests of test_collect run on it unchanged), `eval` scores it,
the conventions hold, and the expert drives highway-env's merge and intersection."""

from __future__ import annotations

import dataclasses
import json
import subprocess
import sys

import numpy as np
import pytest
from test_collect import (  # the SUMO shard tests, run here on a highway-env shard
    test_images_labels_and_the_scene_sit_in_chunks_of_their_own,  # noqa: F401
    test_shard_decodes_in_a_plain_mcap_reader_with_every_topic,  # noqa: F401
    test_waypoints_are_the_egos_own_future_in_the_frames_ego_frame,  # noqa: F401
)

from cli.main import main
from datagen.collect import CollectConfig, collect_route
from datagen.drive import drive_route
from datagen.routes.file import RouteFile
from datagen.routes.generate import route_seed
from datagen.routes.highway import highway_route
from datagen.rules import RULES
from datagen.scoring import COLLISIONS
from datagen.worlds.highway_frames import mirror_xy, mirror_yaw
from datagen.worlds.highway_scenes import KINDS
from expert.agents import ExpertAgent


@pytest.fixture(scope="module")
def routes(tmp_path_factory):
    out = tmp_path_factory.mktemp("highway-routes")
    args = ["datagen", "routes", "--world", "highway", "--out", str(out), "--scenarios", "merge,intersection"]
    assert main(args) == 0
    return out


@pytest.fixture(scope="module")
def shard(routes, tmp_path_factory):
    data = tmp_path_factory.mktemp("highway-data")
    return collect_route(routes / "HighwayEnvMerge-train-0000.toml", data, data / "maps", CollectConfig())


@pytest.mark.e2e
def test_route_files_carry_the_environment_and_its_configuration(routes):
    route = RouteFile.load(routes / "HighwayEnvIntersection-train-0000.toml")
    assert route.world == "highway" and route.map is None
    assert route.highway.env == "intersection-v2"
    assert route.highway.config["simulation_frequency"] == route.highway.config["policy_frequency"] == 20
    assert route.highway.config["destination"] in ("o1", "o2", "o3")
    assert route.scenario_types == ["HighwayEnvIntersection"] and route.roads[0] == "o0>ir0"


@pytest.mark.e2e
def test_a_route_file_round_trips(routes, tmp_path):
    route = RouteFile.load(routes / "HighwayEnvMerge-train-0000.toml")
    route.save(tmp_path / "again.toml")
    assert RouteFile.load(tmp_path / "again.toml") == route


@pytest.mark.e2e
def test_a_bad_highway_configuration_is_one_line_and_exit_2(routes, tmp_path, capsys):
    text = (routes / "HighwayEnvMerge-train-0000.toml").read_text()
    bad = tmp_path / "bad.toml"
    bad.write_text(text.replace("simulation_frequency = 20", "simulation_frequency = 15"))
    assert main(["datagen", "collect", str(bad), "--out", str(tmp_path / "data")]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "simulation_frequency" in err[0] and str(bad) in err[0]


@pytest.mark.e2e
def test_world_mismatch_is_one_line_and_exit_2(routes, tmp_path, capsys):
    route = routes / "HighwayEnvMerge-train-0000.toml"
    for cmd in (["datagen", "collect"], ["eval"]):
        assert main([*cmd, str(route), "--world", "sumo", "--out", str(tmp_path / "x")]) == 2
        err = capsys.readouterr().err.strip().splitlines()
        assert len(err) == 1 and "--world sumo" in err[0] and str(route) in err[0]


@pytest.mark.e2e
def test_labels_record_the_highway_scene(shard):
    from datagen.shards.reader import ShardReader

    with ShardReader(shard["shard"]) as reader:
        meta, labels = reader.metadata, reader.labels()
    assert "HighwayEnvMerge" in shard["shard"] and 'env = "merge-v1"' in meta["route"]["toml"]
    assert all(lab["speed"] >= 0.0 for lab in labels) and max(lab["speed"] for lab in labels) > 15.0


@pytest.mark.e2e
def test_eval_scores_a_highway_route(routes, tmp_path):
    out = tmp_path / "eval"
    assert (
        main(
            ["eval", str(routes / "HighwayEnvMerge-train-0000.toml"), "--world", "highway", "--out", str(out)]
        )
        == 0
    )
    summary = json.loads((out / "summary.json").read_text())
    assert summary["routes"] == 1 and summary["per_scenario"]["HighwayEnvMerge"]["route_completion"] == 100.0


def test_the_mirror_keeps_left_on_the_left():
    """highway-env's lane 0 is the driver's left-most lane: in the world frame it lies to the left of a
    car driving along the road, and a lane's `left` neighbour is the next lane that way."""
    from datagen.worlds.highway import scene_roadmap

    xy = np.array([[3.0, 4.0], [-1.0, 2.5]])
    assert np.allclose(mirror_xy(mirror_xy(xy)), xy) and np.isclose(mirror_yaw(mirror_yaw(0.3)), 0.3)
    roadmap = scene_roadmap(highway_route(KINDS["exit"], "x", 1, "train").highway)
    lane = roadmap.lanes["0>1>1"]
    left = roadmap.lanes[lane.left]
    d = lane.centre[1] - lane.centre[0]
    rel = left.centre[0] - lane.centre[0]
    assert lane.left == "0>1>0" and left.index == lane.index + 1 and d[0] * rel[1] - d[1] * rel[0] > 0


def test_sumo_only_use_does_not_import_highway_env():
    code = "import sys, cli.main, datagen.collect, datagen.evaluate; cli.main.build_parser(); "
    code += "assert 'highway_env' not in sys.modules"
    subprocess.run([sys.executable, "-c", code], check=True)


@pytest.mark.e2e
@pytest.mark.slow
def test_the_expert_drives_merge_and_intersection_without_collision_on_most_seeds(tmp_path):
    """Six eval seeds each of highway-env's merge and intersection, driven by the expert: at least 5 of
    6 collision-free each. highway-env's own cars can lock the junction (each yielding to another for
    good); standing 30 s, not the leaderboard's 180, ends such a route here: what is tested is that the
    expert does not collide, and the 150 s more of a locked junction cost minutes of wall time.
    Over 16 seeds (`python bench/highway_expert.py`, at 5ca5d70): merge 16 of 16, intersection 12 of
    16 (75 %)."""
    rules = dataclasses.replace(RULES["lb2"], blocked_s=30.0)
    for name in ("merge", "intersection"):
        kind = KINDS[name]
        free = 0
        for k in range(6):
            rid = f"{kind.type}-eval-{k:04d}"
            route = highway_route(kind, rid, route_seed("eval", 0, rid), "eval")
            score = drive_route(route, ExpertAgent(), tmp_path, rules=rules)
            free += not any(i.type in COLLISIONS for i in score.infractions)
        assert free >= 5, f"{name}: {free} of 6 collision-free"


@pytest.mark.e2e
def test_index_view_and_training_take_highway_data_unchanged(shard, tmp_path):
    """The rest of the pipeline does not care which simulator made a shard."""
    from pathlib import Path

    from model.train import TrainConfig, train

    data = Path(shard["shard"]).parent.parent
    assert main(["buckets", "build", str(data), "--out", str(tmp_path / "index.parquet")]) == 0
    assert main(["view", shard["shard"], "--out", str(tmp_path / "contact.png")]) == 0
    assert (tmp_path / "contact.png").stat().st_size > 0
    metrics = train(
        TrainConfig(
            index=tmp_path / "index.parquet",
            out=tmp_path / "run",
            data=data,
            steps=2,
            batch_size=4,
            workers=0,
            val_fraction=0.0,
            progress=False,
        )
    )
    assert metrics["step"] == 2 and metrics["loss"] > 0
