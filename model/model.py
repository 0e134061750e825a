"""The CarLLaVA-style driving model, readable in one sitting.

    front image ──tiles──> ViT (or one CNN) ──concat, 2:1 merge, project──┐
    (previous frame, rear view: the same ViT + an embedding) ─┤
    target points, speed, accel ──norm──> MLP ────────────────┤──> LLaMA decoder ──> path (20 x 1 m)
    20 path queries, 10 waypoint queries ─────────────────────┘                 └──> waypoints (10 x 0.25 s)

Images are split into square tiles ("anyres" without the global low-resolution tile: the wide
front view keeps its detail instead of being squashed into one square), each tile goes through the
same ViT, and the patch features of all tiles are laid side by side as one wide feature map. Pairs
of horizontally adjacent features are merged (concatenated, then projected), which halves the
tokens the decoder attends over at little cost in detail. The decoder is a LLaMA stack (RMSNorm,
rotary position embeddings, SwiGLU) over [image tokens, measurement token, queries]; each query's
output goes through an MLP that predicts a step, and the cumulative sum of steps gives the points,
so the heads learn small, similar increments instead of absolute positions. The waypoints'
increments are added to driving straight on at the current speed (`speed_prior`): a tiny model
otherwise spends its first thousands of steps learning to multiply the speed by time, and still
misses at 1 s by more than that constant-velocity guess does (1.29 m against 0.78 m on held-out
routes of the demo's data).

Each image token carries a learned embedding of its row and its column in the merged feature map
(`image_positions`). The CNN's features say what is there, not where, and the decoder's rotary
embedding gives a place in the flattened sequence of tokens, not in the image; yet where the lane
markings sit in the image is what tells how far the car stands off its lane and how it is turned,
which the shifted camera's labels ask for. On the demo's data (2,500 steps, seeds 0 / 1) the
held-out error at 1 s fell from 0.75 / 0.68 m to 0.59 / 0.56 m, nearly all of it lateral (the
model had predicted a lateral offset of 0.28 m at 0.25 s on frames where the expert stayed in its
lane), and the 16 eval routes drove DS(B2D) 41.9 / 49.2, RC 73.1 / 89.0 (29.4 / 56.5 for seed 0
without them).

The ego's measured acceleration is a measurement beside the speed (`accel_input`): the speed alone
says nothing of whether the car is braking for the light or pulling away from it, which is most of
the error at 1 s (driving on at constant acceleration misses by 0.44 m where constant speed misses
by 0.77 m on the demo's held-out routes). With it the demo's tiny model's held-out error at 1 s fell
from 0.85 m to 0.67 m at 2,500 steps. The acceleration is the ego's over the last recorded frame
interval (`model.samples.interval_accel`, what the agent measures between two predictions), not the
last 50 ms tick's, which pulses with the pedals (2.9 m/s² on a tick of throttle, -0.1 on the next):
on the demo's data and 16 eval routes, two training seeds, DS(B2D) 31.2 / 46.3 -> 39.7 / 48.7,
routes standing at their start 4 / 0 -> 0 / 0, held-out error at 1 s 0.60 / 0.56 -> 0.53 / 0.61 m.
With the tick's acceleration, a prior that drove on at it (`accel_prior`) drove far worse
closed-loop (DS(B2D) 20.4 against 47.2, one run each): it fed the pedals' jerks back into the plan.
At the interval's it does not, and the prior now drives on at the measured acceleration, braking
no further than a standstill (the guess `straight_on` that the held-out errors are read against).

The measurements are divided by fixed scales (`fixed_scales`, MEASUREMENT_SCALES), not
batch-normalised. In training a batch norm reads each car's speed against the mean and spread of
its batch, which over 16 frames drawn from the buckets wander by about 1 m/s: a car at 4 m/s meant
something else in every batch, its prediction hung on the other frames drawn with it, and in eval
mode (the running statistics) the model drove on 0.30 m short at 1 s on moving held-out frames
(seed 0). With fixed scales and the acceleration prior (the demo's data of f5bdeb8, its
TrainConfig, 2,500 steps, seeds 0 / 1), the held-out error at 1 s is 0.52 / 0.64 m against 0.64 /
0.71 with the prior alone and 0.70 / 0.62 with neither, on the training routes' own frames 0.38 /
0.42 against 0.47 / 0.48, and along the path at 1 s 0.22 / 0.38 m against 0.42 / 0.41.
On the 16 eval routes the model drives DS(B2D) 32.9 / 40.6 and stands at the start of 5 / 2 of
them (with neither change 53.0 / 32.8 and 0 / 5: a standing car predicts that it stays, with or
without the batch norm's noise); with the creep rule (model/agent.py) it stands at the start of
none and drives DS(B2D) 64.3 / 62.9 against 53.1 / 51.0 (the naive baseline: 61.3). Per-sample
noise of 1 m/s on the speed as read (not in the prior) instead of the batch norm's: 0.51 m held
out, 2 routes standing at their start, DS(B2D) 38.4, 56.6 with creep (seed 0 only; not kept).

Fewer shifted views (`--aug-prob 0.25` against 0.5) lower the held-out error on the same two seeds
(0.49 / 0.55 m) and drive worse (DS(B2D) 33.3 / 30.2, 4 / 5 routes standing at their start): the
held-out frames are the front camera's, and the recovery that the shifted views teach is what the
closed loop needs.

Also tried on the demo's data and dropped (2,500 steps, one run each, the demo's 16 eval routes
and the learning curve's 32): the measurement token added to every query, a direct path from the
speed and acceleration to the outputs, lowered the held-out error at 1 s from 0.67 m to 0.55 m but
drove worse (DS(B2D) 39.2 -> 28.7 on the 32 routes, routes blocked at their start 4 -> 7): the more
directly the outputs read the ego's own state, the more surely a standing car predicts that it
stays (the inertia of behaviour cloning, Codevilla et al., ICCV 2019; "ego status" shortcuts, Li
et al., CVPR 2024). `accel_queries` keeps the sharpest such shortcut as an arm of
`bench/recipe.py --study ego-state`, which measures over seeds what it does open- and closed-loop.
At a standstill the model predicts "wait about 0.75 s, then go" whatever it sees; on held-out
routes it predicts the same 2.6 m of travel in 2.5 s where the expert stayed and where it pulled
away, so no rule on the model's far waypoints can tell a start from a wait. The front camera alone
(no shifted views): 0.56 m, but DS(B2D) 22.4 on the 16 routes, for the shifted views are what teach
a recovery, which the held-out error does not see. An L1 loss: the path improved (0.49 m -> 0.37 m
at 1 s) but the waypoints stayed at the constant-speed guess (0.81 m). With the image positions (the
demo's data of 5102a9b, seeds 0 / 1, held-out error at 1 s 0.59 / 0.56 m, path 0.47 / 0.51, DS(B2D)
41.9 / 49.2): the Euclidean distance per point as the loss, 0.73 / 0.49 (path 0.30 / 0.35); for the
path only, 0.56 / 0.50 (path 0.35 / 0.40) but DS(B2D) 28.6 / 37.8 (52.5 / 48.9 with creep, against
44.7 / 48.8); `--aug-prob 0.3`, 0.57 / 0.53. What is left at 1 s on moving frames is more along the
path than across it (0.36-0.45 m against 0.29-0.30 m), where driving on at the measured
acceleration misses by 0.22 m along it.

The ViT mirrors CLIP's vision tower (pre-norm, a class token, learned positions, a pre- and a
post-LayerNorm), so pretrained CLIP weights load into it (model/clip.py). With `encoder="cnn"` a
small ResNet (basic blocks, batch norm) reads the whole resized image instead and hands the decoder
the same feature map, one cell per `patch` pixels: without pretrained weights a convolutional
encoder learns far more per CPU minute (the paper's own ablation: a ViT from scratch DS 0.45 against
a ResNet-34 2.71). Sizes: `tiny` for CPU tests and the demo, `small`, and `base` (the paper's
shape: ViT-L/14 on 336 px tiles and a 50M LLaMA).

The loss is the mean squared error of every point weighted by the inverse of its horizon (path
point k weighs 1/k, normalised to mean 1; `horizon_weighting=False` for plain MSE): a plain MSE in
metres is dominated by the far waypoints (errors of metres at 2.5 s), while the controllers read
the first waypoints (the speed) and the path within ~10 m. A waypoint weighs 1/k**2
(`waypoint_power`): at 1/k the far waypoints still drowned the near ones, and the model read its
speed worse than the prior it is added to. On the demo's held-out moving frames where the expert
drove straight on, its point at 1 s missed by 0.44 m along and across where driving on at the
measured acceleration misses by 0.15 m (0.33 m of the miss along the lane, the model predicting
braking that did not come). At 1/k**2 (the demo's data of 10490b1, its TrainConfig, 2,500 steps,
seeds 0 / 1) the held-out error at 1 s is 0.44 / 0.45 m against 0.52 / 0.51 (along the lane 0.15
m where it was 0.33 on those frames), at 2 s 1.43 against 1.60 (seed 0), and with the creep rule
the 16 eval routes drive DS(B2D) 60.9 / 62.1 against 54.5 (seed 0). Without it the model stands at
the start of 9 / 11 routes against 6 / 1: on held-out standing frames it predicts 0.26 m/s where
the expert went and 0.12 where it stayed (0.37 and 0.17 at 1/k), further under the 0.4 m/s stop
rule: the more surely it reads the first waypoints, the more surely a standing car learns the
standing frames' mean, which is to stay (docs/results.md, "Standing still").

So whether a standing car goes is asked of a head that cannot see that it stands. The stand query
sits between the image tokens and the measurement token, and the decoder is causal: it reads the
images and nothing of the ego's speed, acceleration or target points (with C1T2 the previous frame
is among the images, and motion can be read from the pair). Its output is the logit that
the expert stands now (its waypoints imply a speed under STOP_BELOW), learned by a cross-entropy
weighted `stand_loss`; where the waypoints say stop and the head sees no reason to, the agent
starts (model/agent.py). A regression that reads the speed learns that a standing car stays; a
classifier that does not has to find the reason in the image, the light, the sign, the car or the
walker, and what it learns from the moving frames (where a clear road means go) carries to a
standing start. On the demo's data (10490b1's, its TrainConfig, 2,500 steps, seeds 0 / 1) the head
says go on all 10 held-out route-start frames and on none of the 34 at a stop sign, and also behind
most vehicles and obstacles the expert waited behind (85-90 %); on the 16 eval routes the model
stands at the start of 1 / 0 routes (9 / 11 without the head) and drives DS(B2D) 53.2 / 61.3
(10.1 / 5.5), 53.5 / 59.3 with the creep rule beside (60.9 / 62.1), held-out error at 1 s 0.42 /
0.49 m (0.44 / 0.45). Weighted 0.5, not 0.1 (seed 0): it says go more often everywhere, 55.5,
blocked 1.
"""

from __future__ import annotations

import math
from dataclasses import asdict, dataclass, replace

import torch
import torch.nn.functional as F
from torch import nn

from datagen.shards.labels import WAYPOINT_DT

# CLIP's image normalisation (the pretrained encoder expects it; harmless when training from scratch).
CLIP_MEAN = (0.48145466, 0.4578275, 0.40821073)
CLIP_STD = (0.26862954, 0.26130258, 0.27577711)
CONFIGURATIONS = ("C1T1", "C1T2", "C2T1")  # cameras x time steps: front; front + previous; front + rear
MEASUREMENTS = 5  # two target points (x, y) and the speed; the acceleration makes 6 (`accel_input`)
# What each measurement is divided by (`fixed_scales`): target points (m), the speed (m/s), the
# acceleration (m/s²), so that each is of order one on the data.
MEASUREMENT_SCALES = (25.0, 25.0, 25.0, 25.0, 10.0, 3.0)
STOP_BELOW = 0.4  # m/s: waypoints implying a speed under this mean "stand" (the public CarLLaVA / TF++ rule)


ENCODERS = ("vit", "cnn")

# How the model reads the ego's measured acceleration (`--accel`), the ego-state study's arms:
# in the measurement token beside the speed (the recipe), not at all, or also added to every
# waypoint query (a shortcut from the ego's state to its plan).
ACCEL = {
    "token": {"accel_input": True, "accel_queries": False},
    "none": {"accel_input": False, "accel_queries": False},
    "queries": {"accel_input": True, "accel_queries": True},
}


@dataclass(frozen=True)
class ModelConfig:
    # the vision encoder: a CLIP-shaped ViT applied per square tile of `tile` pixels, or a CNN over
    # the whole image of `tiles` x `tile` by `tile` pixels; either gives one feature per `patch` px
    encoder: str = "vit"
    tile: int = 64
    patch: int = 16
    vit_width: int = 64
    vit_layers: int = 2
    vit_heads: int = 2
    vit_mlp: int = 256
    quick_gelu: bool = False  # OpenAI's CLIP weights use x * sigmoid(1.702 x)
    tiles: int = 2  # tiles across the front image (its height is resized to one tile)
    cnn_widths: tuple[int, ...] = (32, 48)  # the CNN's stem and stages before the last (vit_width)
    # the LLaMA decoder
    dim: int = 64
    layers: int = 2
    heads: int = 2
    hidden: int = 176  # SwiGLU width
    rope_base: float = 10000.0
    # outputs and inputs
    path_points: int = 20
    waypoints: int = 10
    configuration: str = "C1T1"
    rear_tiles: int = 2  # tiles across the low-resolution rear view (C2T1)
    path_loss: float = 1.0  # weight of the path term; 0 trains on waypoints alone (an ablation)
    # Waypoints as the residual over driving straight on at the current speed (see the docstring)
    speed_prior: bool = True
    # ...at the measured acceleration (with accel_input), braking no further than a standstill
    accel_prior: bool = True
    # The ego's measured longitudinal acceleration as a sixth measurement (see the docstring)
    accel_input: bool = True
    # Also the acceleration added to every waypoint query: a direct path from the ego's state to its
    # plan, for the ego-state study (bench/recipe.py --study ego-state); it drives worse (docstring)
    accel_queries: bool = False
    waypoint_dt: float = WAYPOINT_DT
    horizon_weighting: bool = True  # point k's squared error weighs 1/k (see the module docstring)
    # ...and a waypoint's 1/k**waypoint_power (the path's stays 1/k; see the module docstring)
    waypoint_power: float = 2.0
    # A learned embedding of each image token's row and column (see the docstring)
    image_positions: bool = True
    # Measurements divided by MEASUREMENT_SCALES, not batch-normalised (see the docstring)
    fixed_scales: bool = True
    # Weight of the stand head's cross-entropy: from the images alone, does the expert stand now
    # (its waypoints' speed under STOP_BELOW)? 0: no such head (see the docstring)
    stand_loss: float = 0.1

    def __post_init__(self) -> None:
        if self.configuration not in CONFIGURATIONS:
            raise ValueError(f"configuration must be one of {CONFIGURATIONS}, got {self.configuration!r}")
        if self.encoder not in ENCODERS:
            raise ValueError(f"encoder must be one of {ENCODERS}, got {self.encoder!r}")
        if not (math.isfinite(self.stand_loss) and self.stand_loss >= 0):
            raise ValueError(f"stand_loss must be a finite number >= 0, got {self.stand_loss}")
        if self.accel_queries and not self.accel_input:
            raise ValueError("accel_queries needs accel_input: it lifts the measured acceleration")
        if self.tile % self.patch or (self.grid * self.tiles) % 2 or (self.grid * self.rear_tiles) % 2:
            raise ValueError("tiles must hold a whole number of patches, an even number across")
        if self.encoder == "cnn" and self.patch != 4 * 2 ** len(self.cnn_widths):
            stride = 4 * 2 ** len(self.cnn_widths)
            raise ValueError(
                f"a CNN of {len(self.cnn_widths)} widths has stride {stride}, not patch {self.patch}"
            )

    @property
    def grid(self) -> int:
        return self.tile // self.patch

    def to_dict(self) -> dict:
        return asdict(self)


SIZES = {
    "tiny": ModelConfig(),
    "small": ModelConfig(
        tile=224, patch=16, vit_width=384, vit_layers=6, vit_heads=6, vit_mlp=1536,
        dim=384, layers=6, heads=6, hidden=1024,
    ),
    # ViT-L/14-336 (OpenAI CLIP's shape) and a LLaMA of ~50M parameters
    "base": ModelConfig(
        tile=336, patch=14, vit_width=1024, vit_layers=24, vit_heads=16, vit_mlp=4096, quick_gelu=True,
        dim=640, layers=10, heads=10, hidden=1728,
    ),
}  # fmt: skip


# What `encoder="cnn"` changes in a size: the whole image at twice the tiny ViT's resolution
# (256 x 128 px, 16 x 8 features); the larger sizes keep their tiles and read them with a CNN of
# ResNet-like widths.
CNN_SIZES = {
    "tiny": {"tile": 128, "cnn_widths": (32, 48)},
    "small": {"cnn_widths": (64, 128)},
    "base": {"patch": 16, "tile": 320, "cnn_widths": (128, 256)},
}


def model_config(size: str, **overrides) -> ModelConfig:
    if size not in SIZES:
        raise ValueError(f"unknown model size {size!r} (known: {', '.join(SIZES)})")
    cnn = CNN_SIZES[size] if overrides.get("encoder") == "cnn" else {}
    return replace(SIZES[size], **{**cnn, **overrides})


# -- the vision encoder (CLIP's vision tower) ------------------------------------------------------


class QuickGELU(nn.Module):
    def forward(self, x: torch.Tensor) -> torch.Tensor:
        return x * torch.sigmoid(1.702 * x)


class VitBlock(nn.Module):
    def __init__(self, width: int, heads: int, mlp: int, quick_gelu: bool) -> None:
        super().__init__()
        self.heads = heads
        self.ln_1 = nn.LayerNorm(width)
        self.qkv = nn.Linear(width, 3 * width)
        self.proj = nn.Linear(width, width)
        self.ln_2 = nn.LayerNorm(width)
        self.fc = nn.Linear(width, mlp)
        self.act = QuickGELU() if quick_gelu else nn.GELU()
        self.fc_out = nn.Linear(mlp, width)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        b, n, c = x.shape
        q, k, v = self.qkv(self.ln_1(x)).view(b, n, 3, self.heads, c // self.heads).permute(2, 0, 3, 1, 4)
        x = x + self.proj(F.scaled_dot_product_attention(q, k, v).transpose(1, 2).reshape(b, n, c))
        return x + self.fc_out(self.act(self.fc(self.ln_2(x))))


class VisionTransformer(nn.Module):
    """Square tiles (B, 3, tile, tile), normalised, to patch features (B, grid, grid, width)."""

    def __init__(self, cfg: ModelConfig) -> None:
        super().__init__()
        w = cfg.vit_width
        self.grid = cfg.grid
        self.conv1 = nn.Conv2d(3, w, kernel_size=cfg.patch, stride=cfg.patch, bias=False)
        self.class_embedding = nn.Parameter(torch.randn(w) * w**-0.5)
        self.positional_embedding = nn.Parameter(torch.randn(cfg.grid**2 + 1, w) * w**-0.5)
        self.ln_pre = nn.LayerNorm(w)
        self.blocks = nn.ModuleList(
            VitBlock(w, cfg.vit_heads, cfg.vit_mlp, cfg.quick_gelu) for _ in range(cfg.vit_layers)
        )
        self.ln_post = nn.LayerNorm(w)

    def forward(self, tiles: torch.Tensor) -> torch.Tensor:
        x = self.conv1(tiles).flatten(2).transpose(1, 2)  # (B, grid², width)
        cls = self.class_embedding.expand(x.shape[0], 1, -1)
        x = self.ln_pre(torch.cat([cls, x], dim=1) + self.positional_embedding)
        for block in self.blocks:
            x = block(x)
        return self.ln_post(x[:, 1:]).unflatten(1, (self.grid, self.grid))


class ConvBlock(nn.Module):
    """A ResNet basic block that halves the resolution: two 3x3 convolutions and a strided 1x1
    shortcut, batch-normalised."""

    def __init__(self, inputs: int, outputs: int) -> None:
        super().__init__()
        self.conv1 = nn.Conv2d(inputs, outputs, 3, stride=2, padding=1, bias=False)
        self.bn1 = nn.BatchNorm2d(outputs)
        self.conv2 = nn.Conv2d(outputs, outputs, 3, padding=1, bias=False)
        self.bn2 = nn.BatchNorm2d(outputs)
        self.shortcut = nn.Sequential(
            nn.Conv2d(inputs, outputs, 1, stride=2, bias=False), nn.BatchNorm2d(outputs)
        )

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        y = self.bn2(self.conv2(F.relu(self.bn1(self.conv1(x)))))
        return F.relu(y + self.shortcut(x))


class ConvEncoder(nn.Module):
    """Normalised images (B, 3, H, W) to features (B, H / patch, W / patch, vit_width): a stride-4
    stem (4x4 patches, as ConvNeXt's: a quarter of a 3x3 stride-2 stem's cost at full resolution),
    then one stride-2 basic block per further width."""

    def __init__(self, cfg: ModelConfig) -> None:
        super().__init__()
        widths = (*cfg.cnn_widths, cfg.vit_width)
        self.stem = nn.Sequential(
            nn.Conv2d(3, widths[0], 4, stride=4, bias=False), nn.BatchNorm2d(widths[0]), nn.ReLU()
        )
        self.stages = nn.Sequential(*(ConvBlock(a, b) for a, b in zip(widths[:-1], widths[1:], strict=True)))

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        return self.stages(self.stem(x)).permute(0, 2, 3, 1)


# -- the LLaMA decoder -------------------------------------------------------------------------------


class RMSNorm(nn.Module):
    def __init__(self, dim: int, eps: float = 1e-6) -> None:
        super().__init__()
        self.eps = eps
        self.weight = nn.Parameter(torch.ones(dim))

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        return x * torch.rsqrt(x.pow(2).mean(-1, keepdim=True) + self.eps) * self.weight


def rotary(seq: int, head_dim: int, base: float, device: torch.device) -> tuple[torch.Tensor, torch.Tensor]:
    """cos and sin (seq, head_dim / 2) of the rotary position embedding."""
    inv = base ** (-torch.arange(0, head_dim, 2, device=device, dtype=torch.float32) / head_dim)
    angles = torch.outer(torch.arange(seq, device=device, dtype=torch.float32), inv)
    return angles.cos(), angles.sin()


def apply_rotary(x: torch.Tensor, cos: torch.Tensor, sin: torch.Tensor) -> torch.Tensor:
    """Rotate each (even, odd) pair of channels of x (B, heads, seq, head_dim) by its position's angle."""
    x1, x2 = x[..., 0::2], x[..., 1::2]
    cos, sin = cos.to(x.dtype), sin.to(x.dtype)
    return torch.stack([x1 * cos - x2 * sin, x1 * sin + x2 * cos], dim=-1).flatten(-2)


class LlamaBlock(nn.Module):
    def __init__(self, cfg: ModelConfig) -> None:
        super().__init__()
        self.heads = cfg.heads
        self.attention_norm = RMSNorm(cfg.dim)
        self.wqkv = nn.Linear(cfg.dim, 3 * cfg.dim, bias=False)
        self.wo = nn.Linear(cfg.dim, cfg.dim, bias=False)
        self.ffn_norm = RMSNorm(cfg.dim)
        self.w1 = nn.Linear(cfg.dim, cfg.hidden, bias=False)  # gate
        self.w3 = nn.Linear(cfg.dim, cfg.hidden, bias=False)  # up
        self.w2 = nn.Linear(cfg.hidden, cfg.dim, bias=False)  # down

    def forward(self, x: torch.Tensor, cos: torch.Tensor, sin: torch.Tensor) -> torch.Tensor:
        b, n, c = x.shape
        q, k, v = (
            self.wqkv(self.attention_norm(x))
            .view(b, n, 3, self.heads, c // self.heads)
            .permute(2, 0, 3, 1, 4)
        )
        q, k = apply_rotary(q, cos, sin), apply_rotary(k, cos, sin)
        # Causal, as LLaMA: the queries come last, so they still attend to every input token.
        attended = F.scaled_dot_product_attention(q, k, v, is_causal=True)
        x = x + self.wo(attended.transpose(1, 2).reshape(b, n, c))
        h = self.ffn_norm(x)
        return x + self.w2(F.silu(self.w1(h)) * self.w3(h))


def mlp(inputs: int, hidden: int, outputs: int) -> nn.Sequential:
    return nn.Sequential(nn.Linear(inputs, hidden), nn.GELU(), nn.Linear(hidden, outputs))


# -- the driving model ---------------------------------------------------------------------------------


class CarLLaVA(nn.Module):
    def __init__(self, cfg: ModelConfig) -> None:
        super().__init__()
        self.cfg = cfg
        self.vit = VisionTransformer(cfg) if cfg.encoder == "vit" else None
        self.cnn = ConvEncoder(cfg) if cfg.encoder == "cnn" else None
        self.project = nn.Linear(2 * cfg.vit_width, cfg.dim)  # a merged pair of adjacent patch features
        if cfg.image_positions:  # over the merged feature map: grid rows, up to the widest view's columns
            columns = cfg.grid * max(cfg.tiles, cfg.rear_tiles) // 2
            self.row_position = nn.Parameter(torch.zeros(cfg.grid, 1, cfg.dim))
            self.column_position = nn.Parameter(torch.zeros(1, columns, cfg.dim))
        # which view a token came from: current front, previous front (C1T2) or rear (C2T1)
        self.view_embedding = nn.Embedding(2, cfg.dim) if cfg.configuration != "C1T1" else None
        measured = MEASUREMENTS + int(cfg.accel_input)
        if cfg.fixed_scales:
            scales = torch.tensor(MEASUREMENT_SCALES[:measured])
            self.register_buffer("measurement_scale", 1.0 / scales, persistent=False)
        else:
            self.measurement_norm = nn.BatchNorm1d(measured)
        self.measurement = mlp(measured, cfg.dim, cfg.dim)
        self.accel_query = nn.Linear(1, cfg.dim) if cfg.accel_queries else None
        self.queries = nn.Parameter(torch.randn(cfg.path_points + cfg.waypoints, cfg.dim) * 0.02)
        # the stand query sits between the image tokens and the measurement token: the decoder is
        # causal, so it reads the images and nothing of the ego's own speed
        self.stand_query, self.stand_head = None, None
        if cfg.stand_loss > 0:
            self.stand_query = nn.Parameter(torch.randn(cfg.dim) * 0.02)
            self.stand_head = mlp(cfg.dim, cfg.dim, 1)
        self.blocks = nn.ModuleList(LlamaBlock(cfg) for _ in range(cfg.layers))
        self.norm = RMSNorm(cfg.dim)
        self.path_head = mlp(cfg.dim, cfg.dim, 2)
        self.waypoint_head = mlp(cfg.dim, cfg.dim, 2)
        self.register_buffer("mean", torch.tensor(CLIP_MEAN).view(1, 3, 1, 1), persistent=False)
        self.register_buffer("std", torch.tensor(CLIP_STD).view(1, 3, 1, 1), persistent=False)
        self.apply(_init)

    def image_tokens(self, image: torch.Tensor, tiles: int) -> torch.Tensor:
        """uint8 images (B, 3, H, W) to decoder tokens (B, grid² · tiles / 2, dim)."""
        t = self.cfg.tile
        size = (t, t * tiles)
        if image.device.type == "cpu" and image.dtype == torch.uint8:  # ~10x faster than resizing floats
            x = F.interpolate(image, size=size, mode="bilinear", antialias=True).float() / 255.0
        else:
            x = F.interpolate(image.float() / 255.0, size=size, mode="bilinear", antialias=True)
        x = (x - self.mean) / self.std
        b = x.shape[0]
        if self.cnn is not None:
            wide = self.cnn(x.contiguous(memory_format=torch.channels_last))  # (B, grid, tiles·grid, width)
        else:
            tiled = x.unflatten(3, (tiles, t)).permute(0, 3, 1, 2, 4).reshape(b * tiles, 3, t, t)
            feats = self.vit(tiled)  # (B·tiles, grid, grid, width)
            g, w = feats.shape[1], feats.shape[3]
            wide = feats.view(b, tiles, g, g, w).permute(0, 2, 1, 3, 4).reshape(b, g, tiles * g, w)
        g, w = wide.shape[1], wide.shape[3]
        merged = wide.reshape(b, g, wide.shape[2] // 2, 2 * w)  # horizontally adjacent pairs, concatenated
        tokens = self.project(merged)  # (B, grid, columns, dim)
        if self.cfg.image_positions:
            tokens = tokens + self.row_position + self.column_position[:, : tokens.shape[2]]
        return tokens.flatten(1, 2)

    def forward(self, batch: dict[str, torch.Tensor]) -> dict[str, torch.Tensor]:
        """Predicted `path` (B, 20, 2) and `waypoints` (B, 10, 2) in the ego frame, and with the stand
        head the logit `stand` (B,) that the expert stands now; with labels in the batch also `loss`,
        `loss_path` and `loss_waypoints` (mean squared error) and `loss_stand` (cross-entropy)."""
        cfg = self.cfg
        tokens = [self.image_tokens(batch["image"], cfg.tiles)]
        second = {"C1T2": ("image_prev", cfg.tiles), "C2T1": ("image_rear", cfg.rear_tiles)}
        if cfg.configuration in second:
            key, tiles = second[cfg.configuration]
            views = self.view_embedding.weight
            tokens = [tokens[0] + views[0], self.image_tokens(batch[key], tiles) + views[1]]
        b = tokens[0].shape[0]
        if self.stand_query is not None:
            stand_at = sum(t.shape[1] for t in tokens)  # after the images, before the measurements
            tokens.append(self.stand_query.expand(b, 1, -1))
        measured = [batch["target_points"].flatten(1), batch["speed"].view(b, 1)]
        if cfg.accel_input:
            measured.append(batch["accel"].view(b, 1))
        measurements = torch.cat(measured, dim=1)
        if cfg.fixed_scales:
            normed = measurements.float() * self.measurement_scale
        else:
            normed = self.measurement_norm(measurements.float())
        tokens.append(self.measurement(normed).unsqueeze(1))
        queries = self.queries.expand(b, -1, -1)
        if self.accel_query is not None:
            lift = self.accel_query(normed[:, -1:]).unsqueeze(1)  # the normalised acceleration
            queries = torch.cat([queries[:, : cfg.path_points], queries[:, cfg.path_points :] + lift], dim=1)
        tokens.append(queries)
        x = torch.cat(tokens, dim=1)
        cos, sin = rotary(x.shape[1], cfg.dim // cfg.heads, cfg.rope_base, x.device)
        for block in self.blocks:
            x = block(x, cos, sin)
        out = self.norm(x[:, -(cfg.path_points + cfg.waypoints) :])
        path = self.path_head(out[:, : cfg.path_points]).float().cumsum(dim=1)
        waypoints = self.waypoint_head(out[:, cfg.path_points :]).float().cumsum(dim=1)
        if cfg.speed_prior:
            ahead = torch.arange(1, cfg.waypoints + 1, device=waypoints.device) * cfg.waypoint_dt
            speed = batch["speed"].view(b, 1).float()
            with_accel = cfg.accel_prior and cfg.accel_input
            accel = batch["accel"].view(b, 1).float() if with_accel else torch.zeros_like(speed)
            travel = straight_on(speed, accel, ahead)
            waypoints = waypoints + F.pad(travel.unsqueeze(-1), (0, 1))
        result = {"path": path, "waypoints": waypoints}
        if self.stand_head is not None:
            result["stand"] = self.stand_head(self.norm(x[:, stand_at])).float().squeeze(-1)
        if "path" in batch and "waypoints" in batch:
            result["loss_path"] = self._squared_error(path, batch["path"])
            result["loss_waypoints"] = self._squared_error(waypoints, batch["waypoints"], cfg.waypoint_power)
            result["loss"] = cfg.path_loss * result["loss_path"] + result["loss_waypoints"]
            if self.stand_head is not None:
                stands = (desired_speed(batch["waypoints"].float(), cfg.waypoint_dt) < STOP_BELOW).float()
                result["loss_stand"] = F.binary_cross_entropy_with_logits(result["stand"], stands)
                result["loss"] = result["loss"] + cfg.stand_loss * result["loss_stand"]
        return result

    def _squared_error(self, predicted: torch.Tensor, true: torch.Tensor, power: float = 1.0) -> torch.Tensor:
        """Mean squared error over (B, K, 2) points, point k weighted by 1/k**power with horizon
        weighting (normalised to mean 1)."""
        error = (predicted - true.float()).pow(2)
        if not self.cfg.horizon_weighting:
            return error.mean()
        k = predicted.shape[1]
        weight = torch.arange(1, k + 1, device=error.device, dtype=error.dtype).pow(-power)
        return (error * (weight * k / weight.sum()).view(1, k, 1)).mean()

    def parameter_groups(self, weight_decay: float) -> list[dict]:
        """AdamW groups: weight decay on matrices, none on norms, biases and embeddings of one vector."""
        decay = [p for p in self.parameters() if p.requires_grad and p.dim() >= 2]
        rest = [p for p in self.parameters() if p.requires_grad and p.dim() < 2]
        return [{"params": decay, "weight_decay": weight_decay}, {"params": rest, "weight_decay": 0.0}]


def _init(module: nn.Module) -> None:
    if isinstance(module, nn.Linear):
        nn.init.normal_(module.weight, std=0.02)
        if module.bias is not None:
            nn.init.zeros_(module.bias)
    elif isinstance(module, nn.Embedding):
        nn.init.normal_(module.weight, std=0.02)


def says_stand(logit):
    """The stand head's verdict on its logit (a probability of at least one half). Numpy or torch."""
    return logit >= 0.0


def desired_speed(waypoints, dt: float = WAYPOINT_DT):
    """The speed waypoints (..., K, 2) imply: the distance from the first to the third over their
    2 dt (what the learned agent drives at). Numpy arrays or tensors."""
    return ((waypoints[..., 2, :] - waypoints[..., 0, :]) ** 2).sum(-1) ** 0.5 / (2 * dt)


def straight_on(speed: torch.Tensor, accel: torch.Tensor, seconds: torch.Tensor | float) -> torch.Tensor:
    """Distance driven straight on in `seconds` (broadcast against speed and accel) at the constant
    acceleration `accel`, braking no further than a standstill: the waypoints' prior, and the
    guesses the held-out errors are read against."""
    moving = torch.where(accel < 0, (speed / -accel.clamp(max=-1e-6)).clamp(max=seconds), seconds)
    return speed * moving + 0.5 * accel * moving * moving


def count_parameters(module: nn.Module) -> int:
    return sum(p.numel() for p in module.parameters())


def build_model(cfg: ModelConfig, seed: int = 0) -> CarLLaVA:
    """The model with weights drawn from `seed` (the same seed, the same initial weights)."""
    with torch.random.fork_rng(devices=[]):
        torch.manual_seed(seed)
        return CarLLaVA(cfg)


def describe(cfg: ModelConfig) -> str:
    """One line: the encoder, the tokens the decoder sees per image, the decoder."""
    tokens = cfg.grid**2 * cfg.tiles // 2
    if cfg.encoder == "cnn":
        widths = "-".join(str(w) for w in (*cfg.cnn_widths, cfg.vit_width))
        encoder = f"CNN {widths} on {cfg.tiles * cfg.tile}x{cfg.tile} px (stride {cfg.patch})"
    else:
        encoder = (
            f"ViT {cfg.vit_layers}x{cfg.vit_width} on {cfg.tiles} tiles of {cfg.tile} px (patch {cfg.patch})"
        )
    return f"{encoder}, {tokens} tokens per front image; LLaMA {cfg.layers}x{cfg.dim}; {cfg.configuration}"
