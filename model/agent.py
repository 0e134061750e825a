"""The learned agent: a trained model drives a route through the expert's own controllers.

Every frame of its training data (5 Hz by default) the agent renders the same synthetic camera the
collector recorded (and JPEG-encodes it at the same quality, so the model sees the artefacts it was
trained on), feeds the image, the next two route target points, the speed and the acceleration
since its last prediction to the model, and keeps the predicted path in world coordinates. Every
tick (20 Hz) the expert's RouteFollower steers along that path, interpolated to 0.1 m, and drives
towards the speed the waypoints imply: twice the distance between the first and the third waypoint
(0.5 s apart), zero under 0.4 m/s (the public CarLLaVA / TransFuser++ rule), unless the model's
stand head, which reads the images alone, sees no reason to stand: then `start_speed`. Judging a model
through the expert's controllers means its score measures its plan, not a different controller. A
model trained without the path loss (the paper's output ablation) steers along its waypoints
instead.

`early_stop_m` is the paper's trick for long leaderboard routes (stop for good once that far along
and driving straight); it is off by default. `creep_after_s` is the public TF++/SimLingo agents'
creep rule: after that long at a standstill, drive at `creep_speed` for `creep_s` whatever the
model says, then listen to it again: a timer, where the stand head is the model's own decision.
A camera-only agent has no privileged hazard check to gate it
(TF++ asks its LiDAR), so the rule can push into whatever keeps the model waiting; off unless
configured, and measured on its own (the demo drives its model with and without it, and
bench/learning_curve.py does with --creep).
"""

from __future__ import annotations

from dataclasses import dataclass, replace
from pathlib import Path

import cv2
import numpy as np
import torch

from datagen.camera.camera import CameraSpec
from datagen.camera.render import Renderer
from datagen.camera.weather import Weather
from datagen.collect import CollectConfig
from datagen.shards.labels import from_ego, to_ego
from expert.controllers import RouteFollower
from expert.plan import Hazards, LeadingObject, Plan
from expert.world import Control, WorldView
from model.dataset import decode_rgb, image_tensor
from model.model import STOP_BELOW, desired_speed, says_stand
from model.train import load_model

JPEG_QUALITY = CollectConfig().jpeg_quality  # what the collector writes


@dataclass(frozen=True)
class AgentConfig:
    early_stop_m: float | None = None  # stop for good after this many metres driven, once |steer| is small
    early_stop_steer: float = 0.05
    creep_after_s: float | None = None  # creep after this long stopped (None: never)
    creep_speed: float = 2.0  # m/s
    creep_s: float = 1.5  # seconds of a creep
    # m/s where the waypoints' speed is under STOP_BELOW and the stand head says "go" (0: the stop
    # rule alone, as for a model without the head)
    start_speed: float = 2.0
    threads: int = 1  # torch threads: eval runs one agent per worker process


def densify(points: np.ndarray, spacing: float = 0.1) -> np.ndarray:
    """A polyline resampled every `spacing` metres along its length."""
    seg = np.hypot(*np.diff(points, axis=0).T)
    s = np.concatenate([[0.0], np.cumsum(seg)])
    if s[-1] <= spacing:
        return points
    at = np.arange(0.0, s[-1], spacing)
    return np.stack([np.interp(at, s, points[:, 0]), np.interp(at, s, points[:, 1])], axis=1)


class LearnedAgent:
    """`drive_route`'s agent protocol (reset, act) around a checkpoint of `drivebuckets train`."""

    def __init__(
        self, checkpoint: str | Path, config: AgentConfig | None = None, device: str = "cpu"
    ) -> None:
        self.checkpoint = Path(checkpoint)
        self.config = config or AgentConfig()
        self.device = torch.device(device)
        self.model = None  # loaded on the first reset: in the worker process, not in the parent
        self.plan: Plan | None = None

    def reset(self, episode) -> None:
        if self.model is None:
            torch.set_num_threads(self.config.threads)
            cv2.setNumThreads(1)
            self.model, state = load_model(self.checkpoint, self.device)
            data = state["data"]
            self.camera = CameraSpec(**data["camera"])
            self.rear_camera = CameraSpec(**data["rear_camera"]) if data.get("rear_camera") else None
            self.fps = float(data["fps"])
            self.equalize = bool(state["dataset_config"]["equalize_night"])
        self.episode = episode
        self.weather = Weather.preset(episode.file.weather)
        self.renderer = Renderer(episode.map, camera=self.camera)
        self.follower = RouteFollower(dt=episode.world.dt)
        self.every = max(1, round(1.0 / (self.fps * episode.world.dt)))
        self.tick = 0
        self.previous: torch.Tensor | None = None
        self.path_world: np.ndarray | None = None
        self.speed = 0.0
        self.stands = True  # the stand head's verdict (a model without one: the stop rule decides)
        self.starts = 0  # predictions where the stand head overruled the stop rule
        self.last_speed: float | None = None  # the ego's speed at the previous prediction
        self.driven, self.last_xy, self.stopped = 0.0, None, False
        self.still_s, self.creep_left_s, self.creeps = 0.0, 0.0, 0

    def act(self, view: WorldView) -> Control:
        ego = view.ego
        if self.last_xy is not None:
            self.driven += float(np.hypot(ego.x - self.last_xy[0], ego.y - self.last_xy[1]))
        self.last_xy = (ego.x, ego.y)
        if self.tick % self.every == 0:
            self._predict(view)
        self.tick += 1
        control = self.follower.control(ego, self.path_world, self._target_speed(ego.speed, view.dt))
        c = self.config
        if (
            c.early_stop_m is not None
            and self.driven >= c.early_stop_m
            and abs(control.steer) < c.early_stop_steer
        ):
            self.stopped = True
        if self.stopped:
            control = replace(control, throttle=0.0, brake=1.0)
        return control

    def _target_speed(self, speed: float, dt: float) -> float:
        """The model's speed (`_model_speed`), or the creep speed while a creep lasts."""
        c = self.config
        self.still_s = self.still_s + dt if speed < STOP_BELOW else 0.0
        if self.creep_left_s <= 0.0 and c.creep_after_s is not None and self.still_s >= c.creep_after_s:
            self.creep_left_s, self.still_s = c.creep_s, 0.0
            self.creeps += 1
        if self.creep_left_s > 0.0:
            self.creep_left_s -= dt
            return c.creep_speed
        return self._model_speed()

    def _model_speed(self) -> float:
        """What the model asks for: the waypoints' speed; under STOP_BELOW zero, or the start speed
        where the stand head sees no reason to stand."""
        if self.speed >= STOP_BELOW:
            return self.speed
        return 0.0 if self.stands else self.config.start_speed

    @torch.no_grad()
    def _predict(self, view: WorldView) -> None:
        ego, cfg = view.ego, self.model.cfg
        # Rendered together, as the collector renders them (one face table for the frame).
        cameras = (self.camera, self.rear_camera) if cfg.configuration == "C2T1" else (self.camera,)
        bgr = self.renderer.render_views(view, self.weather, cameras)
        image = self._image(bgr[0])
        targets = to_ego(self.episode.route.next_target_points(self.episode.ego_s), ego)
        batch = {
            "image": image[None],
            "target_points": torch.as_tensor(targets, dtype=torch.float32)[None],
            "speed": torch.tensor([ego.speed], dtype=torch.float32),
            "accel": torch.tensor([self._interval_accel(ego.speed, view.dt)], dtype=torch.float32),
        }
        if cfg.configuration == "C1T2":
            batch["image_prev"] = (self.previous if self.previous is not None else image)[None]
        if cfg.configuration == "C2T1":
            batch["image_rear"] = self._image(bgr[1])[None]
        self.previous = image
        out = self.model({k: v.to(self.device) for k, v in batch.items()})
        path = out["path"][0].cpu().numpy()
        waypoints = out["waypoints"][0].cpu().numpy()
        self.speed = float(desired_speed(waypoints))
        if "stand" in out:
            self.stands = bool(says_stand(out["stand"][0]))
            self.starts += int(self.speed < STOP_BELOW and self._model_speed() > 0.0)
        # A model trained without the path loss (the output ablation) steers along its waypoints.
        steer_along = path if cfg.path_loss > 0 else waypoints
        if np.hypot(*steer_along[-1]) >= 1.0:
            self.path_world = densify(from_ego(np.vstack([[0.0, 0.0], steer_along]), ego.x, ego.y, ego.yaw))
        elif self.path_world is None:  # the waypoints of a standing start: head for the target point
            self.path_world = densify(from_ego(np.vstack([[0.0, 0.0], targets[:1]]), ego.x, ego.y, ego.yaw))
        self.plan = self._as_plan(path, waypoints)

    def _interval_accel(self, speed: float, dt: float) -> float:
        """The acceleration since the previous prediction, as model.samples.interval_accel reads it
        from the recorded frames (0 at the first)."""
        last, self.last_speed = self.last_speed, speed
        return 0.0 if last is None else (speed - last) / (self.every * dt)

    def _image(self, bgr: np.ndarray) -> torch.Tensor:
        """A rendered image as the model reads it: through the shard's JPEG, decoded as in training."""
        ok, jpeg = cv2.imencode(".jpg", bgr, [int(cv2.IMWRITE_JPEG_QUALITY), JPEG_QUALITY])
        return image_tensor(decode_rgb(jpeg.tobytes(), equalize=self.equalize and self.weather.night))

    def _as_plan(self, path: np.ndarray, waypoints: np.ndarray) -> Plan:
        """The prediction in the expert's Plan record, so a recorded drive shows the model's path."""
        route, s, asked = self.episode.route, self.episode.ego_s, self._model_speed()
        return Plan(
            path=path,
            path_original=path,
            changed_route=False,
            target_speed=asked,
            speed_limit=0.0,
            leading=LeadingObject(),
            hazards=Hazards(),
            command=route.command_at(s),
            next_command=route.command_at(s + 20.0),
            commentary=f"Drive at {asked * 3.6:.0f} km/h along the predicted path.",
            route_s=s,
        )
