"""The policy folder: the one writer and the one reader of what training hands to evaluation and deployment.

Layout (``FORMAT`` 2)::

    <dir>/model.safetensors   the network's state dict (CPU tensors)
    <dir>/text.safetensors    {"features": [n, 1 + T, D]}: every instruction of the trained tasks, so evaluation
                              needs the text encoder only for an instruction outside those tasks
    <dir>/policy.json         {"format", "config" (the ExperimentConfig dump), "text_dim", "instructions" (in
                              the features' order), "sha256": {file: digest}}

Nothing is unpickled; a folder of another format is refused with a message naming the format it holds.
"""

from __future__ import annotations

import hashlib
import json
from pathlib import Path

import numpy as np
import torch

FORMAT = 2
FILES = ("policy.json", "model.safetensors", "text.safetensors")
# model keys whose default changed: a policy.json written before them was trained with these values
_BEFORE_KEYS = {"color_grounding": 0, "color_grounding_loss": 0.0, "color_grounding_teacher": False}


class PolicyFolderError(ValueError):
    """Not a policy folder, another format, or a file that is truncated or altered; the message names it."""


def write_policy_folder(directory, net: torch.nn.Module, config: dict, embedding: dict) -> Path:
    """Write ``net``'s weights, the instruction features ``embedding`` (instruction -> [1 + T, D]) and ``config``
    (an ExperimentConfig's ``model_dump(mode="json")``) as a policy folder."""
    from safetensors.torch import save

    from tgm.core.io import atomic_write_bytes, atomic_write_json

    directory = Path(directory)
    directory.mkdir(parents=True, exist_ok=True)
    model_blob = save({k: v.detach().cpu().contiguous() for k, v in net.state_dict().items()})
    atomic_write_bytes(directory / "model.safetensors", model_blob)
    instructions = sorted(embedding)
    feats = torch.from_numpy(np.stack([np.asarray(embedding[t], np.float32) for t in instructions]))
    text_blob = save({"features": feats.contiguous()})
    atomic_write_bytes(directory / "text.safetensors", text_blob)
    atomic_write_json(directory / "policy.json", {
        "format": FORMAT, "config": config, "text_dim": int(feats.shape[-1]), "instructions": instructions,
        "sha256": {"model.safetensors": hashlib.sha256(model_blob).hexdigest(),
                   "text.safetensors": hashlib.sha256(text_blob).hexdigest()}})
    return directory


def resolve(path) -> Path:
    """A policy folder, or a training run folder holding one under ``policy/``."""
    path = Path(path)
    return path / "policy" if (path / "policy").is_dir() else path


def weights_sha256(path) -> str | None:
    """The weights' sha256 that a policy (or run) folder's policy.json records; None where there is none."""
    try:
        return json.loads((resolve(path) / "policy.json").read_text())["sha256"]["model.safetensors"]
    except (OSError, ValueError, KeyError, TypeError):
        return None


def read_policy_folder(path, device: str | torch.device = "cpu"):
    """-> (network on ``device`` in eval mode, {instruction: features [1 + T, D] float32}, policy.json's dict)."""
    from safetensors.torch import load_file

    from tgm.config import ModelConfig
    from tgm.model.policy import TGMPolicyNet

    path = resolve(path)
    meta_path, weights, text = (path / f for f in FILES)
    if not all(p.exists() for p in (meta_path, weights, text)):
        raise FileNotFoundError(f"{path} is not a policy folder (needs {', '.join(FILES)})")
    try:
        meta = json.loads(meta_path.read_text())
    except (ValueError, UnicodeDecodeError) as e:
        raise PolicyFolderError(f"{meta_path}: not valid JSON ({e})") from None
    if not isinstance(meta, dict) or meta.get("format") != FORMAT:
        got = meta.get("format") if isinstance(meta, dict) else type(meta).__name__
        raise PolicyFolderError(f"{meta_path}: policy folder format {got!r}, this tgm reads format {FORMAT} "
                                "(retrain, or load it with the tgm version that wrote it)")
    for f in (weights, text):
        want = (meta.get("sha256") or {}).get(f.name)
        if want and hashlib.sha256(f.read_bytes()).hexdigest() != want:
            raise PolicyFolderError(f"{f}: checksum differs from {meta_path.name} (truncated or altered)")
    try:
        net = TGMPolicyNet(ModelConfig.model_validate({**_BEFORE_KEYS, **meta["config"]["model"]}),
                           text_dim=meta["text_dim"])
    except (KeyError, TypeError, ValueError) as e:
        raise PolicyFolderError(f"{meta_path}: not a policy description ({type(e).__name__}: {e})") from None
    try:
        net.load_state_dict(load_file(str(weights)))
    except Exception as e:  # noqa: BLE001 - safetensors and torch raise their own types
        raise PolicyFolderError(f"{weights}: cannot load the weights ({type(e).__name__}: {e})") from None
    try:
        feats = load_file(str(text))["features"].float().numpy()
    except Exception as e:  # noqa: BLE001
        raise PolicyFolderError(f"{text}: cannot load the instruction features ({type(e).__name__}: {e})") from None
    if len(feats) != len(meta.get("instructions", ())):
        raise PolicyFolderError(f"{text}: {len(feats)} feature rows for {len(meta.get('instructions', ()))} "
                                f"instructions in {meta_path.name}")
    return net.to(device).eval(), dict(zip(meta["instructions"], feats)), meta
