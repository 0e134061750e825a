"""Per-actor paint: the palettes of car, cargo, shirt, trouser and skin colours, and the hash of an
actor's id that picks from them, the same in every process, so a car keeps its colour in every
shard and every view."""

from __future__ import annotations

import zlib

import numpy as np

from expert.world import ActorKind

CAR_PAINT = np.array([
    (235, 235, 232), (30, 30, 32), (175, 175, 178), (110, 110, 115), (120, 55, 25), (40, 40, 190),
    (170, 100, 40), (55, 90, 40), (150, 185, 205), (30, 170, 230), (25, 100, 210), (60, 40, 110),
    (200, 200, 195), (70, 70, 75),
], dtype=float)  # fmt: skip
CARGO_PAINT = np.array([(225, 225, 225), (200, 205, 210), (180, 190, 200), (150, 160, 170)], dtype=float)
SHIRTS = np.array([
    (40, 40, 180), (170, 90, 30), (40, 150, 40), (210, 210, 210), (30, 160, 220), (120, 50, 120),
    (60, 60, 60), (180, 140, 80), (50, 100, 220), (150, 150, 40),
], dtype=float)  # fmt: skip
TROUSERS = np.array([(50, 40, 30), (30, 30, 30), (110, 80, 50), (90, 90, 95), (60, 90, 120)], dtype=float)
SKINS = np.array([(150, 175, 225), (110, 140, 195), (70, 100, 150), (50, 70, 110)], dtype=float)


def actor_hash(actor_id: str) -> int:
    """A hash of an actor id that is the same in every process (unlike Python's `hash`)."""
    return zlib.crc32(actor_id.encode())


def actor_colour(actor_id: str, kind: ActorKind = ActorKind.CAR) -> tuple[int, int, int]:
    """The BGR paint of an actor (its shirt for a walker or rider): stable per id."""
    return tuple(int(c) for c in actor_palette(actor_id, kind)[0])


def actor_palette(actor_id: str, kind: ActorKind) -> np.ndarray:
    """The three palette colours (3, 3) of an actor: paint or shirt, trousers, skin."""
    h = actor_hash(actor_id)
    if kind in (ActorKind.WALKER, ActorKind.BICYCLE, ActorKind.MOTORCYCLE):
        first = SHIRTS[h % len(SHIRTS)]
    elif kind is ActorKind.EMERGENCY:
        first = np.array([235.0, 235.0, 235.0])
    elif kind is ActorKind.TRUCK:
        first = CARGO_PAINT[h % len(CARGO_PAINT)]
    else:
        first = CAR_PAINT[h % len(CAR_PAINT)]
    return np.stack([first, TROUSERS[(h >> 8) % len(TROUSERS)], SKINS[(h >> 16) % len(SKINS)]])
