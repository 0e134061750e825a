"""The command line a user meets first: help, usage errors, the demo."""

from __future__ import annotations

import json
import subprocess
import sys

import pytest

from cli.main import main


def test_help_lists_the_command_groups():
    out = subprocess.run(
        [sys.executable, "-m", "cli", "--help"], capture_output=True, text=True, check=True
    ).stdout
    for group in ("datagen", "buckets", "train", "eval", "view", "demo"):
        assert group in out


def test_usage_error_is_one_line_and_exit_2(capsys):
    assert main(["datagen", "map"]) == 2
    assert len(capsys.readouterr().err.strip().splitlines()) == 1


def test_demo_refuses_no_routes_or_steps_with_one_line(tmp_path, capsys):
    for flag in ("--train-routes", "--train-steps"):
        assert main(["demo", "--out", str(tmp_path / "demo"), flag, "0"]) == 2
        err = capsys.readouterr().err.strip().splitlines()
        assert len(err) == 1 and f"{flag} must be at least 1" in err[0]
    assert not (tmp_path / "demo").exists()


@pytest.mark.e2e
def test_demo_runs_traffic_and_writes_only_under_out(tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)
    out = tmp_path / "demo"
    assert (
        main(
            [
                "demo",
                "--out",
                str(out),
                "--seconds",
                "5",
                "--scenarios",
                "StopSign,PedestrianCrossing",
                "--train-steps",
                "20",
                "--train-routes",
                "2",
            ]
        )
        == 0
    )
    summary = json.loads((out / "demo_summary.json").read_text())
    assert summary["simulated_s"] == pytest.approx(5.0)
    assert summary["mean_vehicles"] > 50 and summary["walked_km"] > 0
    assert summary["routes_train"] == 4 and summary["routes_eval"] == 2
    assert (
        summary["shards"] == 4 and summary["frames"] > 200 and len(list((out / "data").rglob("*.mcap"))) == 4
    )
    assert summary["index_frames"] == summary["frames"] and (out / "data" / "index.parquet").exists()
    # The expert beats the naive agent on the same routes.
    assert summary["eval_expert"]["driving_score_b2d"] > summary["eval_naive"]["driving_score_b2d"]
    # The tiny model trained and drove the same routes; the pictures and videos are there.
    assert (out / "run" / "checkpoint.pt").exists() and summary["train"]["loss"] > 0
    assert 0 <= summary["eval_model"]["driving_score"] <= 100
    assert 0 <= summary["eval_model+creep"]["driving_score"] <= 100  # the creep rule, beside it
    for name in ("town.png", "buckets.png", "eval.png", "preview.mp4", "model_drive.mp4"):
        assert (out / name).stat().st_size > 0, name
    # Its own table, in markdown, with the commit and the machine's speed it ran on.
    table = (out / "demo_table.md").read_text()
    assert "| expert |" in table and "| model |" in table and "speed probe" in table and "commit" in table
    assert "at constant acceleration" in table and "nan" not in table  # the no-image guesses, measured
    assert sorted(p.name for p in tmp_path.iterdir()) == ["demo"]
