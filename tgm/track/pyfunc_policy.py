"""MLflow pyfunc wrapper for a trained TGM policy.

Logged as MLflow "models from code": this file is copied into the model and ``set_model`` below declares the
model, so nothing is pickled at all. The model's only artifact is the checkpoint folder (safetensors weights +
JSON config). The policy is loaded lazily, on the first ``predict``, through
``tgm.model.policy.load_checkpoint_policy``.

Input: a list of ``{"observation": ..., "instruction": str}`` dicts (or one dict, or a DataFrame with those
columns). Output: a list of actions, each as a plain dict/list (whatever ``Action`` converts to).
"""

from __future__ import annotations

import mlflow.models
import mlflow.pyfunc


class TGMPolicyModel(mlflow.pyfunc.PythonModel):
    def __init__(self):
        self._policy = None
        self._checkpoint = None

    def load_context(self, context):
        self._checkpoint = context.artifacts["checkpoint"]
        self._policy = None

    @property
    def policy(self):
        if self._policy is None:
            from tgm.model.policy import load_checkpoint_policy

            self._policy = load_checkpoint_policy(self._checkpoint)
        return self._policy

    def predict(self, context, model_input, params=None):
        rows = model_input
        if hasattr(rows, "to_dict"):
            rows = rows.to_dict(orient="records")
        if isinstance(rows, dict):
            rows = [rows]
        out = []
        for row in rows:
            action = self.policy.act(row["observation"], row["instruction"])
            for conv in ("to_dict", "tolist", "to_list"):
                if hasattr(action, conv):
                    action = getattr(action, conv)()
                    break
            out.append(action)
        return out


mlflow.models.set_model(TGMPolicyModel())
