"""Bad input, as a user mistypes it: one line on stderr naming the file or option and the problem,
exit status 2, no traceback, and nothing already written changed (issue 23's cases)."""

from __future__ import annotations

import hashlib
import os
import subprocess
import sys
from pathlib import Path

import pytest
import torch

from cli.main import main

HARD_BRAKE = "HardBrake-train-0000.toml"


def digests(*roots: Path) -> dict[str, str]:
    """sha256 of every file under `roots` (or of the files themselves): what must not change."""
    files = [p for root in roots for p in ([root] if root.is_file() else sorted(root.rglob("*")))]
    return {str(p): hashlib.sha256(p.read_bytes()).hexdigest() for p in files if p.is_file()}


def refused(capsys, argv: list[str], *names: str) -> str:
    """Run the command; it must exit 2 with exactly one stderr line that holds every one of `names`."""
    assert main([str(a) for a in argv]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and all(n in err[0] for n in names), err
    return err[0]


@pytest.fixture()
def a_file(tmp_path) -> Path:
    path = tmp_path / "notes.txt"
    path.write_text("a user's own file\n")
    return path


@pytest.mark.parametrize("under", [False, True], ids=["the-file", "below-the-file"])
@pytest.mark.parametrize("command", ["collect", "routes", "map", "eval", "train", "demo", "check"])
def test_out_naming_an_existing_file_is_refused(
    command, under, routes, train_index, a_file, tmp_path, capsys
):
    out = a_file / "sub" if under else a_file
    spec = tmp_path / "spec.toml"
    spec.write_text('kind = "grid"\nsize = 2\n')
    argv = {
        "collect": ["datagen", "collect", routes / HARD_BRAKE, "--out", out],
        "routes": ["datagen", "routes", "--scenarios", "HardBrake", "--out", out],
        "map": ["datagen", "map", spec, "--out", out],
        "eval": ["eval", routes / HARD_BRAKE, "--out", out],
        "train": ["train", "--index", train_index, "--out", out, "--steps", "1", "--workers", "0"],
        "demo": ["demo", "--out", out],
        "check": ["datagen", "check", routes / HARD_BRAKE, "--maps", out],
    }[command]
    before = digests(a_file)
    refused(capsys, argv, str(out), "not a folder")
    assert digests(a_file) == before


def test_a_route_folder_with_a_symlink_loop_names_the_link(tmp_path, capsys):
    folder = tmp_path / "routes"
    folder.mkdir()
    os.symlink("loop.toml", folder / "loop.toml")
    refused(capsys, ["datagen", "collect", folder, "--out", tmp_path / "data"], "loop.toml", "cannot read")
    refused(capsys, ["datagen", "check", folder], "loop.toml")


def test_buckets_build_out_onto_a_foreign_file_or_a_folder(tmp_path, a_file, capsys):
    data = tmp_path / "data"
    data.mkdir()
    before = digests(a_file)
    refused(capsys, ["buckets", "build", data, "--out", a_file], str(a_file), "not a Parquet index")
    assert digests(a_file) == before
    folder = tmp_path / "index-folder"
    folder.mkdir()
    refused(capsys, ["buckets", "build", data, "--out", folder], str(folder), "is a folder")


def test_buckets_stats_plot_into_a_new_folder_is_written_and_under_a_file_refused(
    train_index, tmp_path, a_file, capsys
):
    plot = tmp_path / "charts" / "stats.png"
    assert main(["buckets", "stats", str(train_index), "--plot", str(plot)]) == 0
    assert plot.stat().st_size > 0
    capsys.readouterr()
    refused(capsys, ["buckets", "stats", train_index, "--plot", a_file / "stats.png"], str(a_file), "a file")


def _truncated_checkpoint(path: Path) -> None:
    torch.save({"step": 1, "model": {"w": torch.zeros(1000)}}, path)
    path.write_bytes(path.read_bytes()[: path.stat().st_size // 2])


@pytest.mark.parametrize(
    "write, problem",
    [
        (_truncated_checkpoint, "not a readable checkpoint"),
        (lambda p: p.write_bytes(os.urandom(4096)), "not a readable checkpoint"),
        (lambda p: torch.save([1, 2, 3], p), "not a drivebuckets checkpoint"),
    ],
    ids=["truncated", "random-bytes", "foreign"],
)
def test_resume_from_a_broken_checkpoint(train_index, tmp_path, capsys, write, problem):
    run = tmp_path / "run"
    run.mkdir()
    write(run / "checkpoint.pt")
    before = digests(run)
    argv = ["train", "--index", train_index, "--out", run, "--resume", "--workers", "0", "--steps", "1"]
    refused(capsys, argv, str(run / "checkpoint.pt"), problem)
    assert digests(run) == before


def test_eval_with_a_random_bytes_checkpoint_as_agent(routes, tmp_path, capsys):
    agent = tmp_path / "checkpoint.pt"
    agent.write_bytes(os.urandom(4096))
    argv = ["eval", routes / HARD_BRAKE, "--agent", agent, "--out", tmp_path / "eval"]
    refused(capsys, argv, str(agent), "not a readable checkpoint")
    assert not (tmp_path / "eval").exists()


def test_clip_weights_of_random_bytes_is_one_line(train_index, tmp_path, capsys):
    weights = tmp_path / "clip.pt"
    weights.write_bytes(os.urandom(4096))
    argv = ["train", "--index", train_index, "--out", tmp_path / "run", "--clip-weights", weights]
    refused(capsys, argv, str(weights), "not a readable weights file")


def test_eval_rerun_over_a_corrupt_route_result(routes, tmp_path, capsys):
    out = tmp_path / "eval"
    result = out / "routes" / HARD_BRAKE.replace(".toml", ".json")
    result.parent.mkdir(parents=True)
    result.write_text('{"route_id": "HardBrake-train-00')
    before = digests(out)
    refused(capsys, ["eval", routes / HARD_BRAKE, "--out", out], str(result), "delete it")
    assert digests(out) == before


@pytest.mark.parametrize(
    "edit, expected",
    [
        (
            lambda t: t.replace("start_speed =", "start_speeed ="),
            "'ego.start_speeed' (did you mean 'ego.start_speed'?)",
        ),
        (lambda t: t.replace("schema = 1\n", "schema = 1\nwheather = 'clear'\n"), "did you mean 'weather'?"),
        (lambda t: t.replace("vehicles =", "vehicle ="), "did you mean 'traffic.vehicles'?"),
        (lambda t: t.replace("trigger_s =", "trigger =", 1), "did you mean 'scenarios[0].trigger_s'?"),
        (lambda t: t.replace("decel =", "decell ="), "of HardBrake (did you mean 'decel'?)"),
        (
            lambda t: t.replace('split = "train"', 'split = "eval"'),
            "the id 'HardBrake-train-0000' says train",
        ),
        (lambda t: t.replace("start_s =", "start_s = nan #"), "ego.start_s must be a number"),
        (lambda t: t.replace("seed = ", "seed = true #", 1), "seed must be an integer"),
    ],
    ids=["ego", "top-level", "traffic", "scenario", "param", "split-vs-id", "nan", "bool"],
)
def test_route_file_mistakes_are_refused_with_a_suggestion(routes, tmp_path, capsys, edit, expected):
    path = tmp_path / HARD_BRAKE
    path.write_text(edit((routes / HARD_BRAKE).read_text()))
    refused(capsys, ["datagen", "check", path, "--maps", tmp_path / "maps"], str(path), expected)


@pytest.mark.parametrize(
    "text, expected",
    [
        (
            "[thresholds]\nsteer_slight = [2.0, 0.1]",
            "thresholds.steer_slight must be non-negative, increasing",
        ),
        ("[thresholds]\nleading_distance = -30", "thresholds.leading_distance must be a non-negative number"),
        ("[thresholds]\noncoming_yaw = 4.0", "an angle in [0, pi]"),
        ("[thresholds]\naccel_bins = [-20, -1, -5, 1, 5, 20]", "accel_bins must be increasing"),
        ("[thresholds]\nleading_distanse = 20", "did you mean 'thresholds.leading_distance'?"),
        ("[weights]\nwalkers = 0.1", "did you mean 'weights.walker'?"),
        ("[weights]\nwalker = inf", "weights.walker must be a non-negative number"),
        ("epoch_fraction = true", "epoch_fraction must be a number"),
    ],
)
def test_bucket_config_mistakes_are_refused(train_index, tmp_path, capsys, text, expected):
    config = tmp_path / "buckets.toml"
    config.write_text(text)
    before = digests(train_index)
    refused(capsys, ["buckets", "stats", train_index, "--config", config], str(config), expected)
    assert digests(train_index) == before


@pytest.mark.parametrize("value", ["nan", "inf", "-inf"])
def test_number_options_must_be_finite(value, tmp_path, capsys):
    route = tmp_path / "r.toml"
    refused(
        capsys,
        ["eval", route, "--out", tmp_path / "e", f"--observation-noise={value}"],
        "--observation-noise",
    )
    refused(capsys, ["train", "--index", route, "--out", tmp_path / "r", f"--lr={value}"], "--lr")


def test_routes_per_scenario_is_bounded_before_anything_is_written(tmp_path, capsys):
    out = tmp_path / "routes"
    refused(capsys, ["datagen", "routes", "--out", out, "--per-scenario", "1000000000"], "--per-scenario")
    assert not out.exists()


def test_routes_are_written_as_they_are_made(routes, tmp_path, monkeypatch, capsys):
    """A failure late in a long generation keeps the files made before it."""
    import cli.routes
    from datagen.routes.file import RouteFile
    from datagen.routes.generate import GenerationError

    def one_then_fail(cfg, maps, progress):
        yield RouteFile.load(routes / HARD_BRAKE)
        raise GenerationError("no room for StopSign on any map")

    monkeypatch.setattr(cli.routes, "iter_routes", one_then_fail)
    out = tmp_path / "routes"
    assert main(["datagen", "routes", "--out", str(out), "--scenarios", "HardBrake,StopSign"]) == 2
    assert "no room" in capsys.readouterr().err.splitlines()[-1]  # after the progress bar's lines
    assert (out / HARD_BRAKE).read_text() == (routes / HARD_BRAKE).read_text()


def test_a_folder_whose_only_shard_is_corrupt_names_it(tmp_path, capsys):
    data = tmp_path / "data"
    (data / "HardBrake").mkdir(parents=True)
    shard = data / "HardBrake" / "r.mcap"
    shard.write_bytes(os.urandom(2048))
    refused(capsys, ["buckets", "build", data], str(shard), "no readable shard")
    assert not (data / "index.parquet").exists()


def test_collect_tells_written_from_kept():
    from cli.collect import written_line

    rows = [{"status": "collected"}] * 3 + [{"status": "skipped"}, {"status": "failed"}]
    assert written_line(rows) == "Wrote 3 shards, kept 1 already complete"
    assert written_line([{"status": "collected"}]) == "Wrote 1 shard"


TINY_RUN = ["--steps", "2", "--batch-size", "4", "--workers", "0", "--warmup", "1", "--val-fraction", "0.5"]
TINY_RUN += ["--val-every", "2", "--checkpoint-every", "2", "--encoder", "cnn"]


def test_an_index_written_elsewhere_finds_its_shards_and_trains(train_index, tmp_path, capsys):
    data = train_index.parent
    index = tmp_path / "other" / "index.parquet"
    assert main(["buckets", "build", str(data), "--out", str(index)]) == 0
    assert main(["train", "--index", str(index), "--out", str(tmp_path / "run"), *TINY_RUN]) == 0
    assert (tmp_path / "run" / "checkpoint.pt").is_file()


def test_an_index_from_before_the_data_root_was_recorded_reads_beside_its_shards(train_index):
    import pyarrow.parquet as pq

    from buckets.index import data_root

    table = pq.read_table(train_index)
    metadata = {k: v for k, v in table.schema.metadata.items() if k != b"data_root"}
    assert data_root(table.replace_schema_metadata(metadata), train_index) == train_index.parent
    assert data_root(table, train_index).resolve() == train_index.parent.resolve()


def test_a_shard_cut_short_after_indexing_is_found_before_training(train_index, tmp_path, capsys):
    import shutil

    data = tmp_path / "data"
    shutil.copytree(train_index.parent, data)
    shard = sorted(data.rglob("*.mcap"))[-1]  # not the first, which training opens at once
    shard.write_bytes(shard.read_bytes()[: shard.stat().st_size // 2])
    run = tmp_path / "run"
    refused(
        capsys, ["train", "--index", data / "index.parquet", "--out", run, *TINY_RUN], str(shard), "bytes"
    )
    assert not run.exists()


@pytest.mark.parametrize("bench", ["recipe.py", "learning_curve.py"])
@pytest.mark.parametrize("creep", ["-1", "nan"])
def test_a_driving_bench_refuses_a_bad_creep_before_it_collects_anything(tmp_path, bench, creep):
    """bench/recipe.py and bench/learning_curve.py run for an hour and more: a --creep that
    `drivebuckets eval` would refuse is refused as it is parsed (exit 2, one error line), not after
    the collection and the trainings, and no output folder is made."""
    root = Path(__file__).resolve().parent.parent
    out = tmp_path / "bench_out"
    done = subprocess.run(
        [sys.executable, str(root / "bench" / bench), "--out", str(out), "--creep", creep],
        capture_output=True,
        text=True,
        env=dict(os.environ, PYTHONPATH=str(root)),
        timeout=60,  # a bench that took the value would start collecting: a failure, not a hang
    )
    assert done.returncode == 2, done.stderr
    errors = [line for line in done.stderr.splitlines() if "error:" in line]
    assert len(errors) == 1 and "--creep" in errors[0] and "Traceback" not in done.stderr
    assert not out.exists()
