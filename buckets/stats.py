"""What the buckets hold and how an epoch draws from them: the numbers a researcher tunes by."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pyarrow as pa

from buckets.definitions import BucketConfig


def bucket_stats(table: pa.Table, cfg: BucketConfig) -> dict:
    """Per bucket: frames, share of the usable frames, weight, share of an epoch's draws, and how
    many epochs it takes to see each of its frames once; and the bucket sizes per scenario type."""
    usable = table.column("usable").to_numpy(zero_copy_only=False)
    n_usable = int(usable.sum())
    epoch = max(1, round(cfg.epoch_fraction * n_usable))
    present = {n: int(table.column(n).to_numpy(zero_copy_only=False).sum()) for n in cfg.names}
    total_weight = sum(w for n, w in cfg.weights.items() if present[n] > 0)
    rows = {}
    for name in cfg.names:
        frames = present[name]
        share = cfg.weights[name] / total_weight if frames and total_weight else 0.0
        draws = share * epoch
        rows[name] = {
            "frames": frames,
            "share_of_usable": frames / n_usable if n_usable else 0.0,
            "weight": cfg.weights[name],
            "share_of_epoch": share,
            "epochs_to_see_all": frames / draws if draws else float("inf"),
        }
    scenarios = table.column("scenario").to_numpy(zero_copy_only=False)
    per_scenario = {}
    for scen in sorted(set(scenarios.tolist())):
        sel = scenarios == scen
        per_scenario[scen] = {
            n: int(table.column(n).to_numpy(zero_copy_only=False)[sel].sum()) for n in cfg.names
        }
    return {
        "frames": table.num_rows,
        "usable": n_usable,
        "epoch_size": epoch,
        "buckets": rows,
        "per_scenario": per_scenario,
    }


def format_stats(stats: dict) -> str:
    head = f"  {'bucket':<20} {'frames':>8} {'usable %':>9} {'weight':>7} {'epoch %':>8} {'epochs/all':>11}"
    lines = [
        f"  {stats['frames']} frames, {stats['usable']} usable, epoch = {stats['epoch_size']} draws",
        head,
    ]
    for name, r in stats["buckets"].items():
        lines.append(
            f"  {name:<20} {r['frames']:>8d} {100 * r['share_of_usable']:>9.1f} {r['weight']:>7.3f}"
            f" {100 * r['share_of_epoch']:>8.1f} {r['epochs_to_see_all']:>11.1f}"
        )
    return "\n".join(lines)


def plot_stats(stats: dict, path: Path) -> None:
    """A bar chart: each bucket's share of the usable frames beside its share of an epoch's draws."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    names = list(stats["buckets"])
    x = np.arange(len(names))
    usable = [100 * stats["buckets"][n]["share_of_usable"] for n in names]
    epoch = [100 * stats["buckets"][n]["share_of_epoch"] for n in names]
    fig, ax = plt.subplots(figsize=(11, 4.5))
    ax.bar(x - 0.2, usable, 0.4, label="share of usable frames")
    ax.bar(x + 0.2, epoch, 0.4, label="share of an epoch's draws")
    ax.set_xticks(x, names, rotation=40, ha="right")
    ax.set_ylabel("%")
    ax.set_title(f"{stats['usable']} usable frames, epoch of {stats['epoch_size']} draws")
    ax.legend()
    fig.tight_layout()
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_name(path.stem + ".tmp" + path.suffix)
    fig.savefig(tmp, dpi=110)
    plt.close(fig)
    tmp.replace(path)
