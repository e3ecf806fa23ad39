"""What MLflow is given: nested params flattened to dotted keys, secrets redacted (``tgm.track.secrets``), values
stringified and truncated to MLflow's limits."""

from __future__ import annotations

import hashlib
import json
from collections.abc import Mapping
from typing import Any

from tgm.track.secrets import REDACTED, is_secret_key, redact_value

# MLflow limits (mlflow.utils.validation): param values 6000 chars, keys 250, tag values 8000;
# log_batch: 1000 metrics, 100 params, 100 tags per call.
MAX_PARAM_VAL = 6000
MAX_KEY = 250
MAX_TAG_VAL = 8000
BATCH_METRICS = 1000
BATCH_PARAMS = 100
BATCH_TAGS = 100

DATASET_DIGEST_MAX = 36      # MLflow's datasets table keeps 36 characters of a digest


def flatten(d: Mapping[str, Any], prefix: str = "") -> dict[str, Any]:
    """Nested dicts -> dotted keys. Lists stay values (JSON-encoded when logged)."""
    out: dict[str, Any] = {}
    for k, v in d.items():
        key = f"{prefix}.{k}" if prefix else str(k)
        if isinstance(v, Mapping) and v:
            out.update(flatten(v, key))
        else:
            out[key] = v
    return out


def _to_str(v: Any) -> str:
    if isinstance(v, str):
        return v
    if isinstance(v, (list, tuple, dict)):
        return json.dumps(v, sort_keys=True, default=str)
    return str(v)


def _truncate(s: str, limit: int) -> str:
    if len(s) <= limit:
        return s
    digest = hashlib.sha1(s.encode()).hexdigest()[:8]
    marker = f"...[truncated {len(s)} chars, sha1 {digest}]"
    return s[: limit - len(marker)] + marker


def clean_params(params: Mapping[str, Any]) -> dict[str, str]:
    """Flatten, redact secrets, stringify, truncate to MLflow's limits."""
    out = {}
    for k, v in flatten(params).items():
        key = _truncate(str(k), MAX_KEY)
        out[key] = REDACTED if is_secret_key(k) else _truncate(redact_value(_to_str(v)), MAX_PARAM_VAL)
    return out


def clean_tags(tags: Mapping[str, Any] | None) -> dict[str, str]:
    out = {}
    for k, v in (tags or {}).items():
        if v is None:
            continue
        out[_truncate(str(k), MAX_KEY)] = (REDACTED if is_secret_key(k)
                                           else _truncate(redact_value(_to_str(v)), MAX_TAG_VAL))
    return out
