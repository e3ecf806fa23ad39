"""Secrets never reach MLflow or Prefect in plain text.

Redaction (what MLflow sees): a param/tag whose name is a secret's name is logged as ``[redacted]``: a word token,
secret, password, passwd, passphrase, pwd, apikey, accesskey, secretkey, credential(s), auth, sig(nature), a word
ending in one of them, or "key" after api|access|secret|private|signing|encryption|client|ssh|master|account, or a
name that is just "key" (``api_key``, ``AWS_SECRET_ACCESS_KEY``); names that merely contain "key" (``content_key``,
``replay.keyframe_period``) are not secrets. URL userinfo and token-like query parameters are removed from values.

References (what Prefect stores): a secret-looking value (a URI with userinfo or a token query parameter, the value
of a ``--set`` key with a secret-looking name) is put in an environment variable of this process, and the flow-run
parameter is a reference to it, ``${env:TGM_SECRET_<hash>}``. The flow resolves the references (``reveal``); a
deployment's worker must define the variable itself."""

from __future__ import annotations

import hashlib
import os
import re
from collections.abc import Mapping
from typing import Any

REDACTED = "[redacted]"
_SECRET_WORDS = {"token", "secret", "password", "passwd", "passphrase", "pwd", "apikey", "accesskey", "secretkey",
                 "credential", "credentials", "auth", "authorization", "sig", "signature"}
_SECRET_ENDINGS = ("token", "password", "passwd", "passphrase", "secret", "secretkey", "accesskey", "apikey", "pwd",
                   "credentials")
# "key" is a secret's name only after one of these (api_key, access_key, private_key ...) or on its own
_KEY_QUALIFIERS = {"api", "access", "secret", "private", "signing", "encryption", "client", "ssh", "master",
                   "account", "auth"}
_WORD_SPLIT = re.compile(r"[._\-/\s]+")


def is_secret_key(key: str) -> bool:
    """Whether a param/tag/variable name names a secret (see the module docstring); ``content_key`` does not."""
    words = [w.lower() for w in _WORD_SPLIT.split(str(key)) if w]
    if any(w in _SECRET_WORDS or w.endswith(_SECRET_ENDINGS) for w in words):
        return True
    if words and words[-1] == "key" and len(words) == 1:
        return True
    return any(w == "key" and i > 0 and words[i - 1] in _KEY_QUALIFIERS for i, w in enumerate(words)) or \
        any(w.endswith("key") and w[:-3] in _KEY_QUALIFIERS for w in words)


_URL_USERINFO = re.compile(r"(?P<scheme>[a-zA-Z][a-zA-Z0-9+.-]*://)[^/@\s]+@")
_QUERY_PARAM = re.compile(r"(?P<lead>[?&;](?P<name>[^=&#\s]+)=)(?P<value>[^&#\s]*)")


def redact_value(v: str) -> str:
    """Credentials embedded in URLs (``https://user:pass@host``) and query parameters with a secret-looking name
    (``?token=...``, ``&X-Amz-Signature=...``) are removed from any logged value."""
    v = _URL_USERINFO.sub(lambda m: m["scheme"] + REDACTED + "@", v)
    return _QUERY_PARAM.sub(lambda m: m["lead"] + REDACTED if is_secret_key(m["name"]) else m[0], v)


def looks_secret(key: str, value) -> bool:
    """Whether a (key, value) pair would be redacted before logging."""
    return is_secret_key(key) or (isinstance(value, str) and redact_value(value) != value)


def redact_tree(obj: Any) -> Any:
    """A config tree with every secret-named entry redacted."""
    if isinstance(obj, Mapping):
        return {k: (REDACTED if is_secret_key(k) else redact_tree(v)) for k, v in obj.items()}
    if isinstance(obj, list):
        return [redact_tree(v) for v in obj]
    return obj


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
