"""Checkpoints: safetensors weights plus a JSON sidecar (config, step, metrics), both written atomically.

Loading never unpickles: weights come from safetensors, everything else from JSON, so a checkpoint from an
untrusted folder cannot run code. Optimizer state (for resume) is flattened into the same safetensors file under
an ``optim/`` prefix, with its non-tensor structure in the JSON.

Layout of a checkpoint folder::

    <dir>/step_000250.safetensors   tensors: model/<name>, optim/<param index>/<state key>
    <dir>/step_000250.json          {"step", "config", "metrics", "optim": {...}, "extra": {...}, "format": 1}
    <dir>/latest.json               {"step": 250, "name": "step_000250"} (written last: points at a complete pair)
"""

from __future__ import annotations

import hashlib
import json
from pathlib import Path

import torch
from safetensors.torch import load as st_load
from safetensors.torch import save as st_save

from tgm.core.io import atomic_write_bytes, atomic_write_json

FORMAT = 1


class CheckpointError(ValueError):
    """A checkpoint folder or file is missing, truncated or corrupt; the message names the file."""


def _read_json(path: Path) -> dict:
    try:
        data = json.loads(Path(path).read_text())
    except FileNotFoundError:
        raise CheckpointError(f"{path}: missing") from None
    except (ValueError, UnicodeDecodeError) as e:
        raise CheckpointError(f"{path}: not valid JSON ({e})") from None
    if not isinstance(data, dict):
        raise CheckpointError(f"{path}: holds {type(data).__name__}, not a JSON object")
    return data


def _optim_to_flat(opt: torch.optim.Optimizer) -> tuple[dict[str, torch.Tensor], dict]:
    sd = opt.state_dict()
    tensors, scalars = {}, {}
    for pid, st in sd["state"].items():
        for k, v in st.items():
            if torch.is_tensor(v):
                tensors[f"optim/{pid}/{k}"] = v.detach().cpu().contiguous()
            else:
                scalars[f"{pid}/{k}"] = v
    return tensors, {"param_groups": sd["param_groups"], "scalars": scalars}


def _optim_from_flat(tensors: dict[str, torch.Tensor], meta: dict) -> dict:
    state: dict[int, dict] = {}
    for key, v in tensors.items():
        if key.startswith("optim/"):
            _, pid, k = key.split("/", 2)
            state.setdefault(int(pid), {})[k] = v
    for key, v in meta.get("scalars", {}).items():
        pid, k = key.split("/", 1)
        state.setdefault(int(pid), {})[k] = v
    # JSON turned tuples (Adam's betas) into lists; optimizers expect them back as tuples
    groups = [{k: (tuple(v) if isinstance(v, list) and k != "params" else v) for k, v in g.items()}
              for g in meta["param_groups"]]
    return {"state": state, "param_groups": groups}


def save_checkpoint(directory: str | Path, step: int, model: torch.nn.Module, config: dict,
                    optimizer: torch.optim.Optimizer | None = None, metrics: dict | None = None,
                    extra: dict | None = None, ema: torch.nn.Module | None = None) -> Path:
    """Write ``step_XXXXXX.safetensors`` + ``.json`` and then ``latest.json``. Returns the weights path.
    ``ema``: a weight average of ``model`` kept beside it (``ema/`` tensors)."""
    directory = Path(directory)
    name = f"step_{step:06d}"
    tensors = {f"model/{k}": v.detach().cpu().contiguous() for k, v in model.state_dict().items()}
    if ema is not None:
        tensors.update({f"ema/{k}": v.detach().cpu().contiguous() for k, v in ema.state_dict().items()})
    meta = {"format": FORMAT, "step": int(step), "config": config, "metrics": metrics or {}, "extra": extra or {}}
    if optimizer is not None:
        opt_tensors, meta["optim"] = _optim_to_flat(optimizer)
        tensors.update(opt_tensors)
    weights = directory / f"{name}.safetensors"
    blob = st_save(tensors, metadata={"format": str(FORMAT), "step": str(step)})
    meta["weights_sha256"] = hashlib.sha256(blob).hexdigest()   # verified on load
    atomic_write_bytes(weights, blob)
    atomic_write_json(directory / f"{name}.json", meta)
    atomic_write_json(directory / "latest.json", {"step": int(step), "name": name})
    return weights


def latest_checkpoint(directory: str | Path) -> Path | None:
    """The weights file ``latest.json`` points at, or None when the folder has no complete checkpoint."""
    directory = Path(directory)
    pointer = directory / "latest.json"
    if not pointer.exists():
        return None
    name = _read_json(pointer).get("name")
    if not isinstance(name, str) or "/" in name or name.startswith("."):
        raise CheckpointError(f"{pointer}: names no checkpoint ({name!r})")
    path = directory / f"{name}.safetensors"
    return path if path.exists() and path.with_suffix(".json").exists() else None


def checkpoint_meta(path: str | Path) -> dict:
    """The JSON sidecar of a weights path (what a resume checks before loading any tensor)."""
    return _read_json(Path(path).with_suffix(".json"))


def load_checkpoint(path: str | Path, model: torch.nn.Module | None = None,
                    optimizer: torch.optim.Optimizer | None = None, strict: bool = True,
                    ema: torch.nn.Module | None = None) -> dict:
    """Read a checkpoint (a weights path or a folder, meaning its latest). Loads the weights into ``model``, the
    state into ``optimizer`` and the weight average into ``ema`` when given (a checkpoint without one gives
    ``ema`` the model's weights); returns the JSON metadata plus ``"model_state"``."""
    path = Path(path)
    if path.is_dir():
        found = latest_checkpoint(path)
        if found is None:
            raise CheckpointError(f"no complete checkpoint in {path} (no latest.json pointing at a "
                                  f"step_*.safetensors + .json pair)")
        path = found
    meta = _read_json(path.with_suffix(".json"))
    blob = path.read_bytes()
    want = meta.get("weights_sha256")
    if want and hashlib.sha256(blob).hexdigest() != want:
        raise CheckpointError(f"{path}: checksum differs from {path.with_suffix('.json').name} (the weights were "
                              f"truncated or altered)")
    try:
        tensors = st_load(blob)            # safetensors: plain tensors, never pickle
    except Exception as e:  # noqa: BLE001 - safetensors raises its own error types
        raise CheckpointError(f"{path}: not a readable safetensors file ({e})") from None
    if meta.get("format") != FORMAT:
        raise ValueError(f"{path}: checkpoint format {meta.get('format')} is not {FORMAT}")
    state = {k[len("model/"):]: v for k, v in tensors.items() if k.startswith("model/")}
    if model is not None:
        model.load_state_dict(state, strict=strict)
    if ema is not None:
        avg = {k[len("ema/"):]: v for k, v in tensors.items() if k.startswith("ema/")}
        ema.load_state_dict(avg or state, strict=strict)
    if optimizer is not None:
        if "optim" not in meta:
            raise ValueError(f"{path} holds no optimizer state")
        optimizer.load_state_dict(_optim_from_flat(tensors, meta["optim"]))
    meta["model_state"] = state
    meta["path"] = str(path)
    return meta
