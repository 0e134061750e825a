"""`drivebuckets eval`: parallel workers, one result per route, resumable, bad input refused."""

from __future__ import annotations

import json

import pytest

from cli.main import main


@pytest.mark.e2e
def test_eval_writes_results_and_a_rerun_drives_only_what_is_missing(tmp_path, capsys):
    routes = tmp_path / "routes"
    assert (
        main(
            [
                "datagen",
                "routes",
                "--out",
                str(routes),
                "--scenarios",
                "StopSign,HardBrake",
                "--split",
                "eval",
            ]
        )
        == 0
    )
    out = tmp_path / "eval"
    assert main(["eval", str(routes), "--agent", "expert", "--out", str(out), "--workers", "2"]) == 0
    table = capsys.readouterr().out
    assert "StopSign" in table and "HardBrake" in table and "DS(B2D)" in table
    summary = json.loads((out / "summary.json").read_text())
    assert summary["routes"] == 2 and summary["agent"] == "expert" and summary["route_completion"] == 100.0
    results = sorted((out / "routes").glob("*.json"))
    assert len(results) == 2
    stamps = [p.stat().st_mtime_ns for p in results]
    (results[0]).unlink()  # as if interrupted after one route
    assert main(["eval", str(routes), "--agent", "expert", "--out", str(out)]) == 0
    assert sorted((out / "routes").glob("*.json")) == results
    assert results[1].stat().st_mtime_ns == stamps[1]  # the finished route was not driven again


def test_eval_refuses_bad_input_before_driving(tmp_path, capsys):
    bad = tmp_path / "bad.toml"
    bad.write_text('schema = 1\nid = "x"\n')
    out = tmp_path / "eval"
    assert main(["eval", str(bad), "--out", str(out)]) == 2
    assert str(bad) in capsys.readouterr().err and not out.exists()
    assert main(["eval", str(bad), "--agent", "wizard", "--out", str(out)]) == 2
    assert "unknown agent 'wizard'" in capsys.readouterr().err
