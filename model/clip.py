"""Pretrained CLIP vision weights from a local file, into model.model.VisionTransformer.

Two layouts are read: open_clip's (and OpenAI's original `clip`: `visual.conv1.weight`,
`visual.transformer.resblocks.N.attn.in_proj_weight`, ...) and Hugging Face's CLIPVisionModel /
CLIPModel (`vision_model.embeddings.patch_embedding.weight`, `...encoder.layers.N.self_attn.q_proj`,
...), as a torch pickle (.pt, .pth, .bin) or a .safetensors file. Nothing is downloaded: a
researcher who has the weights points at them. Learned positions are resized (bicubic) when the
checkpoint was trained on another tile size; any other mismatch is an error naming the file.
"""

from __future__ import annotations

from pathlib import Path

import torch
import torch.nn.functional as F

from datagen.errors import InputError, describe_error
from model.model import VisionTransformer


def load_clip_vision(vit: VisionTransformer, path: str | Path) -> None:
    """Copy the vision tower of the CLIP checkpoint at `path` into `vit` (in place)."""
    path = Path(path)
    state = _read(path)
    ours = _from_open_clip(state) if _prefix(state, "conv1.weight") is not None else None
    if ours is None and _prefix(state, "embeddings.patch_embedding.weight") is not None:
        ours = _from_hugging_face(state)
    if ours is None:
        raise InputError(f"{path}: not a CLIP vision checkpoint (neither open_clip nor Hugging Face layout)")
    ours["positional_embedding"] = _resize_positions(ours["positional_embedding"], vit.grid, path)
    expected = vit.state_dict()
    missing = sorted(set(expected) - set(ours))
    if missing:
        raise InputError(
            f"{path}: the checkpoint lacks {missing[0]} (the model has {len(vit.blocks)} blocks)"
        )
    for name, tensor in expected.items():
        if ours[name].shape != tensor.shape:
            raise InputError(
                f"{path}: {name} is {tuple(ours[name].shape)} in the checkpoint, the model needs "
                f"{tuple(tensor.shape)} (choose the model size that matches the weights)"
            )
    extra = sorted(k for k in ours if k not in expected and k.startswith("blocks."))
    if extra:
        raise InputError(f"{path}: the checkpoint has more blocks than the model ({extra[0]})")
    vit.load_state_dict({k: ours[k] for k in expected})


def _read(path: Path) -> dict[str, torch.Tensor]:
    if not path.is_file():
        raise InputError(f"{path}: no such file (pretrained CLIP weights)")
    try:
        if path.suffix == ".safetensors":
            from safetensors.torch import load_file

            state = load_file(str(path))
        else:
            state = torch.load(path, map_location="cpu", weights_only=True)
    except ImportError:
        raise InputError(f"{path}: reading .safetensors needs the safetensors package") from None
    except Exception as exc:  # pickle, zip and safetensors errors come in many types
        raise InputError(f"{path}: not a readable weights file ({describe_error(exc)})") from None
    for key in ("state_dict", "model"):  # training checkpoints wrap the weights
        if isinstance(state, dict) and isinstance(state.get(key), dict):
            state = state[key]
    if not isinstance(state, dict):
        raise InputError(f"{path}: not a state dict")
    return {k.removeprefix("module."): v for k, v in state.items() if isinstance(v, torch.Tensor)}


def _prefix(state: dict[str, torch.Tensor], suffix: str) -> str | None:
    """The key prefix in front of `suffix` (the vision tower's namespace), if a key ends with it."""
    for key in state:
        if key.endswith(suffix) and "text" not in key:
            return key[: -len(suffix)]
    return None


def _from_open_clip(state: dict[str, torch.Tensor]) -> dict[str, torch.Tensor]:
    p = _prefix(state, "conv1.weight")
    out = {name: state[p + name] for name in ("conv1.weight", "class_embedding", "positional_embedding")}
    for norm in ("ln_pre", "ln_post"):
        out[f"{norm}.weight"], out[f"{norm}.bias"] = state[f"{p}{norm}.weight"], state[f"{p}{norm}.bias"]
    names = {
        "ln_1": "ln_1", "attn.in_proj_weight": "qkv.weight", "attn.in_proj_bias": "qkv.bias",
        "attn.out_proj": "proj", "ln_2": "ln_2", "mlp.c_fc": "fc", "mlp.c_proj": "fc_out",
    }  # fmt: skip
    return out | _blocks(state, f"{p}transformer.resblocks.", names)


def _from_hugging_face(state: dict[str, torch.Tensor]) -> dict[str, torch.Tensor]:
    p = _prefix(state, "embeddings.patch_embedding.weight")
    out = {
        "conv1.weight": state[p + "embeddings.patch_embedding.weight"],
        "class_embedding": state[p + "embeddings.class_embedding"],
        "positional_embedding": state[p + "embeddings.position_embedding.weight"],
    }
    for ours, theirs in (("ln_pre", "pre_layrnorm"), ("ln_post", "post_layernorm")):
        out[f"{ours}.weight"], out[f"{ours}.bias"] = state[f"{p}{theirs}.weight"], state[f"{p}{theirs}.bias"]
    layers = f"{p}encoder.layers."
    for i in range(_count(state, layers)):
        attn = f"{layers}{i}.self_attn."
        for kind in ("weight", "bias"):
            out[f"blocks.{i}.qkv.{kind}"] = torch.cat([state[f"{attn}{x}_proj.{kind}"] for x in "qkv"])
    names = {"self_attn.out_proj": "proj", "layer_norm1": "ln_1", "layer_norm2": "ln_2", "mlp.fc1": "fc",
             "mlp.fc2": "fc_out"}  # fmt: skip
    return out | _blocks(state, layers, names)


def _count(state: dict[str, torch.Tensor], prefix: str) -> int:
    return len({k[len(prefix) :].split(".")[0] for k in state if k.startswith(prefix)})


def _blocks(state: dict[str, torch.Tensor], prefix: str, names: dict[str, str]) -> dict[str, torch.Tensor]:
    """Per block i: every checkpoint key `prefix i.theirs[.weight|.bias]` as `blocks.i.ours[...]`."""
    out = {}
    for key, tensor in state.items():
        if not key.startswith(prefix):
            continue
        index, rest = key[len(prefix) :].split(".", 1)
        for theirs, ours in names.items():
            if rest == theirs or rest.startswith(theirs + "."):
                out[f"blocks.{index}.{ours}{rest[len(theirs) :]}"] = tensor
    return out


def _resize_positions(positions: torch.Tensor, grid: int, path: Path) -> torch.Tensor:
    """Learned positions (1 + g², width) of a g x g checkpoint grid, resized to grid x grid."""
    old = round((positions.shape[0] - 1) ** 0.5)
    if old * old != positions.shape[0] - 1:
        raise InputError(f"{path}: positional embedding of {positions.shape[0]} rows is not 1 + a square")
    if old == grid:
        return positions
    patches = positions[1:].reshape(1, old, old, -1).permute(0, 3, 1, 2)
    resized = F.interpolate(patches.float(), size=(grid, grid), mode="bicubic", align_corners=False)
    return torch.cat(
        [positions[:1], resized.permute(0, 2, 3, 1).reshape(grid * grid, -1).to(positions.dtype)]
    )
