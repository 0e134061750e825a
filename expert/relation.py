"""How another vehicle's heading relates to the ego's: oncoming, crossing, or along its way.

One rule for both sides of the dataset: the expert's hazard flags (recorded in every shard, with the
defaults) and the bucket tags (`buckets.definitions`, with the thresholds of a buckets TOML file,
whose defaults are these). Both classify the absolute relative yaw, wrapped to [0, pi]. The
expert follows a vehicle as its leading one within ALONG_YAW of its path's heading
(expert/config.py), the same angle past which the labels call a vehicle crossing.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

ALONG_YAW = math.radians(35.0)  # a vehicle heading within this of the ego's way goes along it


@dataclass(frozen=True)
class RelationRule:
    oncoming_yaw: float = 0.6  # rad: |relative yaw| within this of pi is oncoming
    crossing_yaw: float = ALONG_YAW  # rad: |relative yaw| above this, and not oncoming, is crossing
    leading_distance: float = 30.0  # m: a vehicle along the ego's way this close is a leading hazard

    def oncoming(self, yaw):
        """Whether |relative yaw| `yaw` (a float or an array) is oncoming."""
        return yaw >= np.pi - self.oncoming_yaw

    def crossing(self, yaw):
        """Whether |relative yaw| `yaw` crosses the ego's way (neither along it nor oncoming)."""
        return (yaw > self.crossing_yaw) & (yaw < np.pi - self.oncoming_yaw)

    def leading(self, yaw, distance):
        """Whether a vehicle at |relative yaw| `yaw`, `distance` metres ahead, leads the ego."""
        return (yaw <= self.crossing_yaw) & (distance <= self.leading_distance)
