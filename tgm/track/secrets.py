"""Credentials never travel in plain text: a secret-looking value (a URI with userinfo or a token query parameter,
the value of a ``--set`` key with a secret-looking name) is put in an environment variable of this process, and
what Prefect stores as a flow-run parameter is a reference to it, ``${env:TGM_SECRET_<hash>}``. The flow resolves
the references (``reveal``); a deployment's worker must define the variable itself."""

from __future__ import annotations

import hashlib
import os
import re

from tgm.track.mlflow_store import is_secret_key, redact_value

_REF = re.compile(r"\$\{env:([A-Za-z_][A-Za-z0-9_]*)\}")


def hide(value: str | None, force: bool = False) -> str | None:
    """``value`` itself when it holds no credential (and not ``force``), else a ``${env:NAME}`` reference to it."""
    if not value or not isinstance(value, str) or (not force and redact_value(value) == value):
        return value
    name = "TGM_SECRET_" + hashlib.sha256(value.encode()).hexdigest()[:12].upper()
    os.environ[name] = value
    return "${env:" + name + "}"


def hide_overrides(overrides: list[str] | None) -> list[str] | None:
    """``section.key=value`` overrides with each secret-looking value replaced by a reference."""
    if overrides is None:
        return None
    out = []
    for item in overrides:
        key, sep, value = str(item).partition("=")
        out.append(f"{key}{sep}{hide(value, force=is_secret_key(key))}" if sep else item)
    return out


def reveal(obj):
    """``obj`` (a string, or lists and dicts of them) with every ``${env:NAME}`` reference resolved."""
    if isinstance(obj, str):
        def sub(m):
            if m[1] not in os.environ:
                raise ValueError(f"a parameter refers to the environment variable {m[1]}, which is not set here")
            return os.environ[m[1]]
        return _REF.sub(sub, obj)
    if isinstance(obj, list):
        return [reveal(v) for v in obj]
    if isinstance(obj, dict):
        return {k: reveal(v) for k, v in obj.items()}
    return obj
