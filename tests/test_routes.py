"""Route planning, route files and the route generator."""

from __future__ import annotations

import json
import subprocess
import sys
from dataclasses import replace

import numpy as np
import pytest

from cli.main import main
from datagen.maps import MapSpec, build_map
from datagen.maps.roadmap import load_roadmap
from datagen.routes.file import RouteFile
from datagen.routes.generate import GenerateConfig, generate_routes, map_pool, route_seed
from datagen.routes.plan import TARGET_SPACING, plan_route
from datagen.scenarios import SCENARIOS
from expert.route import ROUTE_SPACING, Command

SOME = ("SignalizedJunctionStraight", "ParkedObstacle", "HardBrake", "PedestrianCrossing", "StopSign")


@pytest.fixture(scope="module")
def generated(tmp_path_factory):
    cfg = GenerateConfig(scenarios=SOME, per_scenario=2, multi=2, seed=7, split="train")
    return cfg, generate_routes(cfg, tmp_path_factory.mktemp("gen-maps"))


def test_generator_is_balanced_and_in_range(generated):
    cfg, routes = generated
    singles = [r for r in routes if len(r.scenarios) == 1]
    multis = [r for r in routes if len(r.scenarios) == 3]
    assert len(singles) == len(SOME) * 2 and len(multis) == 2
    for name in SOME:
        assert sum(r.scenario_types == [name] for r in singles) == 2
    assert all(150.0 <= r.length_m <= 400.0 for r in singles)
    assert all(500.0 <= r.length_m <= 1000.0 for r in multis)
    for r in multis:  # three different places, in route order
        triggers = [s.trigger_s for s in r.scenarios]
        assert triggers == sorted(triggers) and min(np.diff(triggers)) >= 99.0
    assert len({r.id for r in routes}) == len(routes)


def test_generator_is_reproducible(generated, tmp_path):
    cfg, routes = generated
    again = generate_routes(cfg, tmp_path)
    assert [r.to_toml() for r in again] == [r.to_toml() for r in routes]
    other = generate_routes(replace(cfg, seed=8, multi=0, per_scenario=1), tmp_path)
    assert {r.to_toml() for r in other}.isdisjoint(r.to_toml() for r in routes)


def test_train_and_eval_never_share_maps_or_seeds():
    for family in ("town", "highway"):
        train = {(m.kind, m.seed) for m in map_pool("train", family)}
        evaluation = {(m.kind, m.seed) for m in map_pool("eval", family)}
        assert train.isdisjoint(evaluation)
    train_seeds = {route_seed("train", s, f"r{k}") for s in range(3) for k in range(50)}
    eval_seeds = {route_seed("eval", s, f"r{k}") for s in range(3) for k in range(50)}
    assert train_seeds.isdisjoint(eval_seeds) and max(train_seeds | eval_seeds) < 2**31


def test_route_file_round_trip(generated, tmp_path):
    _, routes = generated
    for route in routes[:3]:
        path = tmp_path / f"{route.id}.toml"
        route.save(path)
        assert RouteFile.load(path) == route
        assert "trigger_s" in path.read_text() and "[map]" in path.read_text()  # human-readable


def test_planned_route_is_continuous_with_sparse_targets(tmp_path):
    roadmap = load_roadmap(build_map(MapSpec(kind="grid", seed=2, size=4, lanes=(2, 2)), tmp_path).net_file)
    # North, then a left turn: the left turn is taken from the left lane, so the route changes lane.
    route = plan_route(roadmap, ("B0B1", "B1B2", "B2A2"), "B0B1_1", 5.0)
    steps = np.hypot(*np.diff(route.points, axis=0).T)
    assert steps.max() <= ROUTE_SPACING * 1.01
    assert Command.CHANGE_LANE_LEFT in route.commands and Command.LEFT in route.commands
    assert route.lanes[-1].startswith("B2A2_")
    gaps = np.diff(np.concatenate([[0.0], route.target_s]))
    assert gaps.max() <= TARGET_SPACING + 1e-6 and route.target_s[-1] == pytest.approx(route.length)
    nearest = route.next_target_points(0.0)
    assert nearest.shape == (2, 2) and np.allclose(nearest[0], route.target_points[0])


def _write(tmp_path, route: RouteFile, edit) -> str:
    text = route.to_toml()
    path = tmp_path / "bad.toml"
    path.write_text(edit(text))
    return str(path)


@pytest.mark.parametrize(
    "edit, field",
    [
        (lambda t: t.replace('type = "HardBrake"', 'type = "AlienInvasion"'), "scenarios[0].type"),
        (lambda t: t.replace("start_lane =", "startlane ="), "ego.start_lane"),
        (lambda t: t.replace("vehicles = ", "vehicles = 5000 #"), "traffic.vehicles"),
        (lambda t: t.replace('weather = "', 'weather = "hail-'), "weather"),
        (lambda t: t.replace("decel = ", "brakes = "), "scenarios[0].params.brakes"),
    ],
)
def test_bad_route_file_exits_2_naming_file_and_field(generated, tmp_path, capsys, edit, field):
    _, routes = generated
    route = next(r for r in routes if r.scenario_types == ["HardBrake"])
    path = _write(tmp_path, route, edit)
    assert main(["datagen", "check", path, "--maps", str(tmp_path / "maps")]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and path in err[0] and field in err[0], err


def test_route_that_does_not_connect_exits_2(generated, tmp_path, capsys):
    _, routes = generated
    route = next(r for r in routes if len(r.roads) >= 2)
    broken = replace(route, roads=(route.roads[0], route.roads[0]))  # a road does not lead onto itself
    path = tmp_path / "broken.toml"
    broken.save(path)
    assert main(["datagen", "check", str(path), "--maps", str(tmp_path / "maps")]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and str(path) in err[0] and "does not connect" in err[0]


def test_routes_help_lists_every_scenario_type():
    out = subprocess.run(
        [sys.executable, "-m", "cli", "datagen", "routes", "--help"],
        capture_output=True,
        text=True,
        check=True,
    ).stdout
    for name, cls in SCENARIOS.items():
        assert any(line.strip().startswith(name) and cls.summary in line for line in out.splitlines())


def test_routes_command_writes_files_and_an_index(tmp_path, capsys):
    out = tmp_path / "routes"
    assert (
        main(
            [
                "datagen",
                "routes",
                "--out",
                str(out),
                "--scenarios",
                "StopSign,HardBrake",
                "--per-scenario",
                "2",
                "--split",
                "eval",
            ]
        )
        == 0
    )
    index = json.loads((out / "routes.json").read_text())
    assert index["split"] == "eval" and len(index["routes"]) == 4
    for entry in index["routes"]:
        assert RouteFile.load(out / entry["file"]).split == "eval"
    assert main(["datagen", "check", str(out)]) == 0
    assert main(["datagen", "routes", "--out", str(out), "--scenarios", "Nope"]) == 2
    assert "unknown scenario type 'Nope'" in capsys.readouterr().err


def test_scenario_names_core_stays_the_demo_set():
    """`--scenarios core` names the demo's and the driving benches' types, all in the catalogue,
    so their tables stay comparable as types are added; an unknown name is refused."""
    from cli.routes import scenario_names
    from datagen.errors import InputError
    from datagen.scenarios import CORE_SCENARIOS, SCENARIOS

    assert scenario_names("core") == CORE_SCENARIOS
    assert len(CORE_SCENARIOS) == 16 and set(CORE_SCENARIOS) <= set(SCENARIOS)
    assert scenario_names("all") == tuple(SCENARIOS)
    with pytest.raises(InputError, match="unknown scenario type 'Nope'"):
        scenario_names("StopSign,Nope")
