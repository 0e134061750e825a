"""`drivebuckets train`: it trains from the bucket index, resumes exactly, and splits draws over ranks."""

from __future__ import annotations

import os
import subprocess
import sys

import numpy as np
import pyarrow.parquet as pq
import pytest
import torch

import model.metrics as metrics_module
import model.train as trainer
from cli.main import main
from datagen.errors import InputError
from model.train import (
    TrainConfig,
    held_out_routes,
    learning_rate,
    load_model,
    make_sampler,
    read_metrics,
    straight_on,
    train,
)


@pytest.fixture(scope="module")
def index(train_index):
    return train_index


def config(index, out, **kw) -> TrainConfig:
    base = dict(
        steps=6,
        batch_size=4,
        workers=0,
        warmup=2,
        lr=1e-3,
        checkpoint_every=3,
        log_every=1,
        val_every=3,
        val_fraction=0.5,
        val_samples=16,
        progress=False,
    )
    return TrainConfig(index=index, out=out, **(base | kw))


@pytest.mark.e2e
def test_train_writes_a_checkpoint_metrics_and_validation(index, tmp_path):
    metrics = train(config(index, tmp_path / "run"))
    rows = read_metrics(tmp_path / "run")
    assert [r["step"] for r in rows] == [1, 2, 3, 4, 5, 6]
    assert {"val_waypoint_l2_1s", "val_waypoint_l2_2s", "val_path_l2_1s", "val_path_l2_2s"} <= set(rows[2])
    assert "val_loss" not in rows[0]  # validation runs every val_every steps
    for guess in ("speed", "accel"):  # the no-image guesses beside the model, in the run's record
        assert np.isfinite(metrics[f"val_constant_{guess}_l2_1s"])
    assert list((tmp_path / "run" / "tb").iterdir())  # TensorBoard events
    model, state = load_model(tmp_path / "run" / "checkpoint.pt")
    assert state["step"] == 6 and metrics["step"] == 6 and not model.training


@pytest.mark.e2e
def test_a_checkpoint_from_before_the_speed_prior_and_acceleration_input_loads_as_it_was(index, tmp_path):
    """Checkpoints written before those fields (and the image positions, the acceleration prior,
    the fixed measurement scales, the waypoints' weighting and the stand head) existed name none of
    them: they load without them, their measurements batch-normalised as then."""
    train(config(index, tmp_path / "run", steps=1))
    path = tmp_path / "run" / "checkpoint.pt"
    state = torch.load(path, weights_only=False)
    dropped = ("speed_prior", "accel_input", "image_positions", "accel_prior", "fixed_scales")
    dropped += ("waypoint_power", "stand_loss")
    state["model_config"] = {k: v for k, v in state["model_config"].items() if k not in dropped}
    del state["model"]["row_position"], state["model"]["column_position"]
    state["model"] = {k: v for k, v in state["model"].items() if not k.startswith("stand_")}
    norm = {"weight": torch.ones(5), "bias": torch.zeros(5), "running_mean": torch.zeros(5),
            "running_var": torch.ones(5), "num_batches_tracked": torch.tensor(0)}  # fmt: skip
    state["model"].update({f"measurement_norm.{k}": v for k, v in norm.items()})  # 5 measurements, as then
    state["model"]["measurement.0.weight"] = state["model"]["measurement.0.weight"][:, :5]
    torch.save(state, tmp_path / "old.pt")
    model, _ = load_model(tmp_path / "old.pt")
    assert not model.cfg.speed_prior and not model.cfg.accel_input and not model.cfg.image_positions
    assert not model.cfg.fixed_scales and isinstance(model.measurement_norm, torch.nn.BatchNorm1d)
    assert model.cfg.waypoint_power == 1.0  # their waypoints were weighted as their path
    assert model.stand_head is None and model.cfg.stand_loss == 0.0  # the stop rule alone decides


@pytest.mark.e2e
def test_an_interrupted_run_resumes_to_the_same_losses(index, tmp_path, monkeypatch):
    whole = tmp_path / "whole"
    train(config(index, whole, workers=1))
    cut = tmp_path / "cut"
    real = trainer.learning_rate

    def crash_at_step_5(step, total, cfg):
        if step == 4:  # the fifth step: after the checkpoint of step 3 and one more logged step
            raise KeyboardInterrupt
        return real(step, total, cfg)

    monkeypatch.setattr(trainer, "learning_rate", crash_at_step_5)
    with pytest.raises(KeyboardInterrupt):
        train(config(index, cut, workers=1))
    monkeypatch.setattr(trainer, "learning_rate", real)
    assert [r["step"] for r in read_metrics(cut)] == [1, 2, 3, 4]
    train(config(index, cut, workers=1, resume=True))
    a, b = read_metrics(whole), read_metrics(cut)
    assert [r["step"] for r in b] == [1, 2, 3, 4, 5, 6]
    assert [r["loss"] for r in a] == pytest.approx([r["loss"] for r in b], rel=1e-6)


@pytest.mark.e2e
def test_rows_every_n_steps_average_their_steps_and_are_the_only_reads_from_the_device(
    index, tmp_path, monkeypatch
):
    """--log-every 4 over 10 steps, checkpoints every 5, validation every 10: rows at 4, 5, 8 and 10,
    each the mean of the per-step losses since the row before; the losses are read back from the
    device once a row, never in between."""
    train(config(index, tmp_path / "every", steps=10))
    reads = []
    real = metrics_module.mean_across_ranks
    monkeypatch.setattr(metrics_module, "mean_across_ranks", lambda *a: reads.append(1) or real(*a))
    train(config(index, tmp_path / "n", steps=10, log_every=4, checkpoint_every=5, val_every=10))
    every, rows = read_metrics(tmp_path / "every"), read_metrics(tmp_path / "n")
    assert [r["step"] for r in rows] == [4, 5, 8, 10] and len(reads) == len(rows)
    losses = [r["loss"] for r in every]
    for row, (a, b) in zip(rows, ((0, 4), (4, 5), (5, 8), (8, 10)), strict=True):
        assert row["loss"] == pytest.approx(np.mean(losses[a:b]), rel=1e-5)
    assert "val_loss" in rows[-1] and all("val_loss" not in r for r in rows[:-1])


@pytest.mark.e2e
def test_keep_k_keeps_the_k_latest_step_checkpoints_and_the_best_by_validation_loss(index, tmp_path):
    run = tmp_path / "run"
    train(config(index, run, steps=12, checkpoint_every=2, val_every=4, keep=2))
    steps = sorted(p.name for p in run.glob("checkpoint-step*.pt"))
    assert steps == ["checkpoint-step00000010.pt", "checkpoint-step00000012.pt"]
    latest = load_model(run / "checkpoint.pt")[1]
    assert latest["step"] == 12 and os.path.samefile(run / "checkpoint.pt", run / steps[-1])  # written once
    rows = read_metrics(run)
    validated = {int(r["step"]): r["val_loss"] for r in rows if "val_loss" in r}
    best = load_model(run / "checkpoint-best.pt")[1]
    assert set(validated) == {4, 8, 12} and best["step"] == min(validated, key=validated.get)
    assert best["best_val_loss"] == pytest.approx(min(validated.values()))
    assert not list(run.glob("*.tmp"))  # every file renamed into place
    train(config(index, run, steps=16, checkpoint_every=2, val_every=4, keep=1, resume=True))
    assert [p.name for p in run.glob("checkpoint-step*.pt")] == ["checkpoint-step00000016.pt"]
    train(config(index, tmp_path / "none", steps=4, checkpoint_every=2, keep=0))
    assert not list((tmp_path / "none").glob("checkpoint-step*.pt"))
    assert load_model(tmp_path / "none" / "checkpoint.pt")[1]["step"] == 4


@pytest.mark.e2e
def test_an_interrupted_run_with_rows_of_several_steps_resumes_to_the_same_rows(index, tmp_path, monkeypatch):
    """A crash between two checkpoints with rows of 2 steps: the resumed run's rows (and the
    checkpoint it continues from) are the uninterrupted run's."""
    kw = dict(steps=9, log_every=2, checkpoint_every=3, val_every=9, workers=1)
    train(config(index, tmp_path / "whole", **kw))
    real = trainer.learning_rate

    def crash_at_step_8(step, total, cfg):
        if step == 7:
            raise KeyboardInterrupt
        return real(step, total, cfg)

    monkeypatch.setattr(trainer, "learning_rate", crash_at_step_8)
    with pytest.raises(KeyboardInterrupt):
        train(config(index, tmp_path / "cut", **kw))
    monkeypatch.setattr(trainer, "learning_rate", real)
    train(config(index, tmp_path / "cut", resume=True, **kw))
    whole, cut = read_metrics(tmp_path / "whole"), read_metrics(tmp_path / "cut")
    assert [r["step"] for r in cut] == [r["step"] for r in whole] == [2, 3, 4, 6, 8, 9]
    for key in ("loss", "loss_path", "loss_waypoints"):
        assert [r[key] for r in cut] == pytest.approx([r[key] for r in whole], rel=1e-6)
    assert cut[-1]["val_loss"] == pytest.approx(whole[-1]["val_loss"], rel=1e-6)


@pytest.mark.e2e
def test_snapshots_keep_the_model_after_minutes_of_training_also_across_a_resume(
    index, tmp_path, monkeypatch
):
    """--snapshots 0.0001 (6 ms): a copy of the checkpoint once that much training time has passed;
    the training clock is kept in the checkpoint, so a resumed run goes on counting from it."""
    run = tmp_path / "run"
    train(config(index, run, steps=3, snapshots=(1e-4,)))
    snapshot, state = load_model(run / "checkpoint-0.0001min.pt")[1], load_model(run / "checkpoint.pt")[1]
    assert 1 <= snapshot["step"] <= 3 and 0 < state["train_seconds"]
    assert snapshot["train_seconds"] >= 60 * 1e-4
    first = state["train_seconds"]
    train(config(index, run, steps=6, resume=True))
    assert load_model(run / "checkpoint.pt")[1]["train_seconds"] > first
    assert read_metrics(run)[-1]["train_seconds"] > first
    with pytest.raises(InputError, match="--snapshots"):
        config(index, tmp_path / "bad", snapshots=(float("nan"),))


@pytest.mark.e2e
def test_training_with_loader_workers_after_opencv_ran_threaded_here(index, tmp_path):
    """The demo renders and writes video (OpenCV on its thread pool) before it trains: the forked
    loader worker must not hang on the parent's pool (it did, in worker_init_fn's setNumThreads)."""
    script = (
        "import sys, cv2, numpy as np\n"
        "from pathlib import Path\n"
        "from model.train import TrainConfig, train\n"
        "cv2.setNumThreads(2)\n"
        "img = np.random.randint(0, 255, (1024, 1024, 3), np.uint8)\n"
        "for _ in range(5): cv2.GaussianBlur(img, (31, 31), 5)\n"
        "train(TrainConfig(index=Path(sys.argv[1]), out=Path(sys.argv[2]), steps=2, batch_size=4, workers=1,"
        " warmup=1, val_fraction=0.5, val_samples=8, progress=False))\n"
    )
    done = subprocess.run(
        [sys.executable, "-c", script, str(index), str(tmp_path / "run")], timeout=120, capture_output=True
    )
    assert done.returncode == 0, done.stderr.decode()[-2000:]
    assert (tmp_path / "run" / "checkpoint.pt").exists()


@pytest.mark.e2e
def test_the_sampler_trains_on_buckets_of_the_training_routes_only(index):
    table = pq.read_table(index)
    held = held_out_routes(table.column("route_id").to_pylist(), 0.5)
    assert len(held) == 1
    train_rows = ~np.isin(table.column("route_id").to_numpy(zero_copy_only=False), sorted(held))
    sampler = make_sampler(table, config(index, None), train_rows, trainer.Ranks())
    drawn = sampler.epoch_list(0)
    assert train_rows[drawn].all() and table.column("usable").to_numpy()[drawn].all()
    uniform = make_sampler(table, config(index, None, sampling="uniform"), train_rows, trainer.Ranks())
    assert uniform.names == ["all"]


def test_the_guess_without_an_image_drives_on_at_constant_acceleration_and_stops_braking():
    speed, accel = torch.tensor([5.0, 5.0, 0.0, 4.0]), torch.tensor([0.0, -2.0, 1.0, -2.0])
    assert straight_on(speed, accel, 1.0).tolist() == pytest.approx([5.0, 4.0, 0.5, 3.0])
    # braking from 5 m/s at 2 m/s² stands after 2.5 s, at 6.25 m, and stays there
    assert straight_on(speed, accel, 3.0).tolist() == pytest.approx([15.0, 6.25, 4.5, 4.0])


def test_learning_rate_warms_up_then_decays_to_the_floor():
    cfg = TrainConfig(index=None, out=None, lr=1.0, min_lr=0.1, warmup=10)
    lrs = [learning_rate(s, 100, cfg) for s in range(100)]
    assert lrs[0] == pytest.approx(0.1) and lrs[9] == pytest.approx(1.0)
    assert all(a >= b for a, b in zip(lrs[10:], lrs[11:], strict=False)) and lrs[-1] > 0.1


@pytest.mark.e2e
def test_two_ddp_ranks_on_cpu_draw_disjoint_halves_of_the_epoch(index, tmp_path):
    out = tmp_path / "ddp"
    env = {**os.environ, "OMP_NUM_THREADS": "1"}
    command = [
        sys.executable,
        "-m",
        "torch.distributed.run",
        "--standalone",
        "--nproc_per_node=2",
        "-m",
        "cli",
        "train",
        "--index",
        str(index),
        "--out",
        str(out),
        "--steps",
        "2",
        "--batch-size",
        "4",
        "--workers",
        "0",
        "--val-fraction",
        "0.5",
        "--log-rows",
        "--seed",
        "3",
    ]
    done = subprocess.run(command, env=env, capture_output=True, text=True, timeout=300)
    assert done.returncode == 0, done.stderr[-2000:]
    seen = [np.loadtxt(out / "rows" / f"rank{r}.txt", dtype=int)[:, 1] for r in (0, 1)]
    table = pq.read_table(index)
    held = held_out_routes(table.column("route_id").to_pylist(), 0.5)
    train_rows = ~np.isin(table.column("route_id").to_numpy(zero_copy_only=False), sorted(held))
    epoch = make_sampler(table, config(index, None, seed=3), train_rows, trainer.Ranks()).epoch_list(0)
    assert seen[0].tolist() == epoch[0::2][:8].tolist() and seen[1].tolist() == epoch[1::2][:8].tolist()
    assert (out / "checkpoint.pt").exists()


@pytest.mark.e2e
def test_bad_input_exits_2_with_one_line(index, tmp_path, capsys):
    assert main(["train", "--index", str(tmp_path / "none.parquet"), "--out", str(tmp_path / "r")]) == 2
    assert "no such index" in capsys.readouterr().err
    assert main(["train", "--index", str(index), "--out", str(tmp_path / "r"), "--resume"]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "no checkpoint to resume from" in err[0]
    assert main(["train", "--index", str(index), "--out", str(tmp_path / "r"), "--steps", "0"]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "--steps must be positive" in err[0] and not (tmp_path / "r").exists()
    not_parquet = tmp_path / "index.parquet"
    not_parquet.write_text("hello")
    assert main(["train", "--index", str(not_parquet), "--out", str(tmp_path / "r")]) == 2
    assert "not a Parquet index" in capsys.readouterr().err
    for flags, problem in (
        (["--snapshots", "nan"], "minutes must be positive numbers"),
        (["--aug-prob", "1.5"], "--aug-prob must lie in [0, 1]"),
        (["--waypoint-power", "-1"], "--waypoint-power must be a number >= 0"),
        (["--stand-loss", "-0.1"], "--stand-loss must be a number >= 0"),
        (["--encoder", "cnn", "--clip-weights", str(tmp_path / "w.pt")], "CLIP weights load into the ViT"),
    ):
        assert main(["train", "--index", str(index), "--out", str(tmp_path / "r"), *flags]) == 2
        err = capsys.readouterr().err.strip().splitlines()
        assert len(err) == 1 and problem in err[0], err


def test_aug_prob_is_the_share_of_mixed_draws_through_the_shifted_camera(tmp_path):
    _, dcfg = trainer._configs(trainer.TrainConfig(index=tmp_path / "i", out=tmp_path / "o", aug_prob=0.25))
    assert dcfg.camera == "mixed" and dcfg.aug_prob == 0.25


def test_accel_picks_how_the_model_reads_the_acceleration(tmp_path):
    """`--accel`: the ego-state study's three arms become the model's configuration; anything else
    is refused before a run starts."""
    arms = {"token": (True, False), "none": (False, False), "queries": (True, True)}
    for accel, (reads, lifts) in arms.items():
        mcfg, _ = trainer._configs(trainer.TrainConfig(index=tmp_path / "i", out=tmp_path / "o", accel=accel))
        assert (mcfg.accel_input, mcfg.accel_queries) == (reads, lifts)
    with pytest.raises(InputError, match="--accel must be one of token, none, queries"):
        trainer.TrainConfig(index=tmp_path / "i", out=tmp_path / "o", accel="both")
