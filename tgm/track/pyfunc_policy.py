"""MLflow pyfunc wrapper for a trained TGM policy.

Logged as MLflow "models from code": this file is copied into the model and ``set_model`` below declares the
model, so nothing is pickled at all. The model's artifact is the checkpoint folder (safetensors weights + JSON
config); the project's ``tgm`` package travels with it as ``code_paths``; its pip requirements are the PyPI
packages the policy imports (``tgm.track.mlflow_store.POLICY_PACKAGES``). The policy is loaded lazily, on the
first ``predict``, through ``tgm.model.policy.load_checkpoint_policy``, on the device the model config names
(``mlflow.pyfunc.load_model(uri, model_config={"device": "cuda"})``; default "auto": CUDA where there is one).

Input (the signature): named tensors with a leading batch axis, one row per observation, in the stacked camera
layout of ``tgm.sim.env.stack_observation``: ``rgb`` (B, C, H, W, 3) uint8, ``depth`` (B, C, H, W) metric
float32, ``intrinsics`` (B, C, 3, 3), camera-to-world ``extrinsics`` (B, C, 4, 4), ``gripper_open`` (B, 1);
the ``instruction`` is a parameter (``params={"instruction": "stack the cups"}``). Output: (B, 8) float32, one
8-D keyframe action per row (``tgm.core.action``: xyz, Euler xyz, gripper open, ignore collisions).
"""

from __future__ import annotations

import mlflow.models
import mlflow.pyfunc
import numpy as np

INPUTS = {"rgb": (np.uint8, (-1, -1, -1, -1, 3)), "depth": (np.float32, (-1, -1, -1, -1)),
          "intrinsics": (np.float32, (-1, -1, 3, 3)), "extrinsics": (np.float32, (-1, -1, 4, 4)),
          "gripper_open": (np.float32, (-1, 1))}


def signature():
    from mlflow.models.signature import ModelSignature
    from mlflow.types.schema import ParamSchema, ParamSpec, Schema, TensorSpec

    inputs = Schema([TensorSpec(np.dtype(t), shape, name) for name, (t, shape) in INPUTS.items()])
    outputs = Schema([TensorSpec(np.dtype(np.float32), (-1, 8), "action")])
    return ModelSignature(inputs, outputs, params=ParamSchema([ParamSpec("instruction", "string", "")]))


def input_example(cameras: int = 4, size: int = 16):
    """One small observation (a table-top seen from 0.5 m) and an instruction, in the signature's layout."""
    k = np.array([[size, 0, size / 2], [0, size, size / 2], [0, 0, 1]], np.float32)
    ext = np.eye(4, dtype=np.float32)
    ext[:3, 3] = (0.0, 0.0, 0.5)
    ext[:3, :3] = np.diag([1.0, -1.0, -1.0])          # looking down
    obs = {"rgb": np.full((1, cameras, size, size, 3), 128, np.uint8),
           "depth": np.full((1, cameras, size, size), 0.5, np.float32),
           "intrinsics": np.tile(k, (1, cameras, 1, 1)), "extrinsics": np.tile(ext, (1, cameras, 1, 1)),
           "gripper_open": np.ones((1, 1), np.float32)}
    return obs, {"instruction": "stack the cups"}


def _rows(model_input) -> list[dict]:
    if isinstance(model_input, dict):
        batch = {k: np.asarray(v) for k, v in model_input.items()}
        n = len(batch["rgb"]) if batch["rgb"].ndim == 5 else None
        if n is None:                                      # one observation without the batch axis
            return [batch]
        return [{k: v[i] for k, v in batch.items()} for i in range(n)]
    if hasattr(model_input, "to_dict"):
        model_input = model_input.to_dict(orient="records")
    return list(model_input)


class TGMPolicyModel(mlflow.pyfunc.PythonModel):
    def __init__(self):
        self._policy = None
        self._checkpoint = None
        self._device = "auto"

    def load_context(self, context):
        self._checkpoint = context.artifacts["checkpoint"]
        self._device = (getattr(context, "model_config", None) or {}).get("device", "auto")
        self._policy = None

    @property
    def policy(self):
        if self._policy is None:
            from tgm.model.policy import load_checkpoint_policy

            self._policy = load_checkpoint_policy(self._checkpoint, device=self._device)
        return self._policy

    def predict(self, context, model_input, params=None):
        """Every row on its own (a deterministic prediction, seed 0), all rows in one forward pass."""
        instruction = (params or {}).get("instruction", "")
        observations, texts = [], []
        for row in _rows(model_input):
            if "observation" in row:                       # {"observation": {...}, "instruction": str} rows
                obs, text = dict(row["observation"]), row.get("instruction", instruction)
            else:
                obs, text = dict(row), instruction
            if "gripper_open" in obs:
                obs["gripper_open"] = np.float32(np.asarray(obs["gripper_open"]).reshape(-1)[0])
            observations.append(obs)
            texts.append(text)
        return self.policy.act_batch(observations, texts).astype(np.float32).reshape(-1, 8)


mlflow.models.set_model(TGMPolicyModel())
