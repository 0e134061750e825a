"""`drivebuckets view`: a shard as a preview video or a contact sheet, camera beside top-down."""

from __future__ import annotations

import argparse
import tempfile

from datagen.shards.view import write_preview


def run(args: argparse.Namespace) -> int:
    if args.maps is not None:
        done = write_preview(args.shard, args.out, args.maps, every=args.every)
    else:  # maps rebuild from the shard's route in well under a second: no cache to keep
        with tempfile.TemporaryDirectory(prefix="drivebuckets-view-maps-") as maps:
            done = write_preview(args.shard, args.out, maps, every=args.every)
    rate = f" at {done['fps']:g} fps" if done["fps"] else ""
    print(f"Wrote {done['path']}: {done['frames']} frames of {args.shard}{rate}")
    return 0
