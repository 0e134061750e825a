"""The learned agent: a checkpoint drives closed loop through the expert's controllers."""

from __future__ import annotations

import json

import numpy as np
import pytest
import torch

import model.agent as agent_module
from cli.main import main
from datagen.drive import drive_route
from datagen.routes.file import RouteFile
from datagen.shards.reader import ShardReader
from model.agent import AgentConfig, LearnedAgent, densify
from model.model import CarLLaVA, desired_speed
from model.train import TrainConfig, train

ENDINGS = {
    "Completed",
    "Failed - Agent collided",
    "Failed - Route deviation",
    "Failed - Agent got blocked",
    "Failed - Route timeout",
}


@pytest.fixture(scope="module")
def checkpoint(train_index, tmp_path_factory):
    out = tmp_path_factory.mktemp("agent_run")
    train(
        TrainConfig(
            index=train_index,
            out=out,
            steps=4,
            batch_size=4,
            workers=0,
            warmup=1,
            val_fraction=0.5,
            progress=False,
        )
    )
    return out / "checkpoint.pt"


def test_desired_speed_and_path_densifying_by_hand():
    waypoints = np.array([[1.0, 0.0], [2.0, 0.0], [3.5, 0.0]] + [[4.0, 0.0]] * 7)
    assert desired_speed(waypoints) == pytest.approx(2.5 / 0.5)  # 2.5 m between 0.25 s and 0.75 s
    dense = densify(np.array([[0.0, 0.0], [1.0, 0.0], [1.0, 1.0]]))
    assert len(dense) == 20 and np.allclose(np.hypot(*np.diff(dense, axis=0).T), 0.1)


@pytest.mark.e2e
def test_a_checkpoint_drives_a_route_to_an_ending(checkpoint, routes, map_cache):
    route = RouteFile.load(routes / "StopSign-train-0000.toml")
    agent = LearnedAgent(checkpoint)
    score = drive_route(route, agent, map_cache)
    assert score.status in ENDINGS and agent.tick > 0 and agent.plan is not None
    assert agent.plan.path.shape == (20, 2) and np.isfinite(agent.plan.path).all()


@pytest.mark.e2e
def test_early_stop_brakes_for_good_once_far_enough(checkpoint, routes, map_cache, monkeypatch):
    """Whatever the model says: here its waypoints are taken to ask for 8 m/s, so without the early
    stop the car drives off, and with it (after 0 m, at any steering) it never moves."""
    monkeypatch.setattr(agent_module, "desired_speed", lambda waypoints: 8.0)
    route = RouteFile.load(routes / "StopSign-train-0000.toml")
    free = drive_route(route, LearnedAgent(checkpoint), map_cache)
    assert free.driven_m > 1.0
    agent = LearnedAgent(checkpoint, AgentConfig(early_stop_m=0.0, early_stop_steer=2.0))
    controls = []
    score = drive_route(route, agent, map_cache, observer=lambda tick: controls.append(tick.control))
    assert agent.stopped and score.driven_m < 1.0
    assert controls and all(c.brake == 1.0 and c.throttle == 0.0 for c in controls)


@pytest.mark.e2e
def test_the_model_reads_the_acceleration_since_its_last_prediction(
    checkpoint, routes, map_cache, monkeypatch
):
    """As the training samples give it (model.samples.interval_accel): the speed's change between
    two predictions over their interval, 0 at the first, not the last tick's pedal pulse."""
    monkeypatch.setattr(agent_module, "desired_speed", lambda waypoints: 8.0)  # drive off
    seen = []
    forward = CarLLaVA.forward

    def recording(self, batch):
        seen.append((batch["speed"].item(), batch["accel"].item()))
        return forward(self, batch)

    monkeypatch.setattr(CarLLaVA, "forward", recording)
    route = RouteFile.load(routes / "StopSign-train-0000.toml")
    agent = LearnedAgent(checkpoint)
    drive_route(route, agent, map_cache)
    interval = agent.every * agent.episode.world.dt
    speeds, accels = np.array(seen).T
    assert accels[0] == 0.0 and speeds.max() > 3.0
    assert np.allclose(accels[1:], np.diff(speeds) / interval, atol=1e-4)


@pytest.mark.e2e
def test_creep_rule_moves_a_model_that_would_stand_for_good(checkpoint, routes, map_cache, monkeypatch):
    """Here the model's waypoints are taken to ask for 0 m/s: without the rule the car never moves;
    with it (after 2 s standing) it creeps forward for 1.5 s at a time, and only then."""
    monkeypatch.setattr(agent_module, "desired_speed", lambda waypoints: 0.0)
    route = RouteFile.load(routes / "StopSign-train-0000.toml")
    standing = LearnedAgent(checkpoint, AgentConfig(start_speed=0.0))  # the stand head not asked
    seen = []
    drive_route(route, standing, map_cache, observer=lambda tick: seen.append(tick.view.ego.speed))
    assert max(seen) < 0.1 and standing.creeps == 0
    agent = LearnedAgent(
        checkpoint, AgentConfig(creep_after_s=2.0, creep_speed=2.0, creep_s=1.5, start_speed=0.0)
    )
    ticks = []
    drive_route(
        route, agent, map_cache, observer=lambda tick: ticks.append((tick.view.time, tick.view.ego.speed))
    )
    moving = [t for t, v in ticks if v > 0.1]
    assert agent.creeps >= 2 and moving and moving[0] >= 2.0  # not before 2 s of standing
    assert max(v for _, v in ticks) < 2.5  # a creep, not a drive


@pytest.mark.e2e
@pytest.mark.parametrize("stands", [True, False])
def test_the_stand_head_decides_whether_a_car_the_waypoints_would_hold_drives_off(
    checkpoint, routes, map_cache, monkeypatch, stands
):
    """The waypoints are taken to ask for 0 m/s. Where the stand head says "stand" the car stays put;
    where it says "go" it drives off at once at the start speed, and keeps to it; without a start
    speed the stop rule alone holds it."""
    monkeypatch.setattr(agent_module, "desired_speed", lambda waypoints: 0.0)
    forward = CarLLaVA.forward

    def head_says(self, batch):
        out = forward(self, batch)
        return out | {"stand": torch.full_like(out["stand"], 5.0 if stands else -5.0)}

    monkeypatch.setattr(CarLLaVA, "forward", head_says)
    route = RouteFile.load(routes / "StopSign-train-0000.toml")
    for config, moves in ((AgentConfig(start_speed=1.5), not stands), (AgentConfig(start_speed=0.0), False)):
        agent, ticks = LearnedAgent(checkpoint, config), []
        drive_route(
            route,
            agent,
            map_cache,
            observer=lambda tick, seen=ticks: seen.append((tick.view.time, tick.view.ego.speed)),
        )
        moving = [t for t, v in ticks if v > 0.1]
        assert bool(moving) == moves and (agent.starts > 0) == moves
        if moves:
            assert moving[0] < 1.0 and 1.2 < max(v for _, v in ticks) < 1.8  # at once, at the start speed


@pytest.mark.e2e
def test_eval_with_a_checkpoint_scores_and_records_the_drives(checkpoint, routes, tmp_path, capsys):
    out = tmp_path / "eval"
    args = [
        "eval",
        str(routes / "HardBrake-train-0000.toml"),
        "--agent",
        str(checkpoint),
        "--out",
        str(out),
        "--record",
    ]
    assert main(args) == 0
    summary = json.loads((out / "summary.json").read_text())
    assert summary["routes"] == 1 and (out / "summary.png").stat().st_size > 0
    shard = out / "shards" / "HardBrake" / "HardBrake-train-0000.mcap"
    with ShardReader(shard) as reader:
        labels = reader.labels()
    assert labels and all(len(lab["path"]) == 20 for lab in labels)  # the model's own path
    assert main(["view", str(shard), "--out", str(tmp_path / "drive.png")]) == 0


@pytest.mark.e2e
def test_bad_agent_options_are_refused_before_driving(checkpoint, routes, tmp_path, capsys):
    for flags, problem in (
        (["--agent", str(checkpoint), "--creep", "-1"], "--creep must be a non-negative number"),
        (["--agent", str(checkpoint), "--creep", "nan"], "--creep: must be a finite number"),
        (["--agent", "expert", "--creep", "5"], "--creep applies to a learned agent only"),
        (["--agent", str(checkpoint), "--start-speed", "-2"], "--start-speed must be a non-negative"),
        (["--agent", "naive", "--start-speed", "2"], "--start-speed applies to a learned agent only"),
    ):
        assert main(["eval", str(routes), "--out", str(tmp_path / "eval"), *flags]) == 2
        err = capsys.readouterr().err.strip().splitlines()
        assert len(err) == 1 and problem in err[0], err
    assert not (tmp_path / "eval").exists()


@pytest.mark.e2e
def test_start_speed_is_refused_for_a_model_without_a_stand_head(checkpoint, routes, tmp_path, capsys):
    # A model trained with --stand-loss 0 has no head to overrule the stop rule: the flag would do
    # nothing, so it is refused rather than silently ignored.
    state = torch.load(checkpoint, weights_only=False)
    state["model_config"]["stand_loss"] = 0.0
    state["model"] = {k: v for k, v in state["model"].items() if not k.startswith("stand_")}
    headless = tmp_path / "headless.pt"
    torch.save(state, headless)
    flags = ["--agent", str(headless), "--start-speed", "2"]
    assert main(["eval", str(routes), "--out", str(tmp_path / "eval"), *flags]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and str(headless) in err[0] and "needs a model with a stand head" in err[0], err
    assert not (tmp_path / "eval").exists()


@pytest.mark.e2e
def test_a_missing_checkpoint_is_refused_before_driving(routes, tmp_path, capsys):
    out = tmp_path / "eval"
    assert (
        main(["eval", str(routes), "--agent", str(tmp_path / "run" / "checkpoint.pt"), "--out", str(out)])
        == 2
    )
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "no such checkpoint" in err[0] and not out.exists()
