"""Small file utilities shared by every stage: atomic writes, content hashes, manifests."""

from __future__ import annotations

import hashlib
import json
import os
import tempfile
from pathlib import Path


def atomic_write_bytes(path: str | Path, data: bytes) -> None:
    """Write to a temporary file in the same folder, fsync, then rename: readers never see a partial file."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(prefix=f".{path.name}.", suffix=".tmp", dir=path.parent)
    try:
        with os.fdopen(fd, "wb") as f:
            f.write(data)
            f.flush()
            os.fsync(f.fileno())
        os.replace(tmp, path)
    except BaseException:
        try:
            os.unlink(tmp)
        except FileNotFoundError:
            pass
        raise


def atomic_write_text(path: str | Path, text: str) -> None:
    atomic_write_bytes(path, text.encode())


def atomic_write_json(path: str | Path, obj) -> None:
    atomic_write_text(path, json.dumps(obj, indent=2, sort_keys=True, default=_json_default) + "\n")


def _json_default(o):
    import numpy as np

    if isinstance(o, (np.integer,)):
        return int(o)
    if isinstance(o, (np.floating,)):
        return float(o)
    if isinstance(o, np.ndarray):
        return o.tolist()
    if isinstance(o, Path):
        return str(o)
    raise TypeError(f"not JSON serialisable: {type(o).__name__}")


def sha256_file(path: str | Path, chunk: int = 1 << 20) -> str:
    h = hashlib.sha256()
    with open(path, "rb") as f:
        while True:
            b = f.read(chunk)
            if not b:
                break
            h.update(b)
    return h.hexdigest()


def hash_obj(obj) -> str:
    """Stable short hash of a JSON-serialisable object."""
    return hashlib.sha256(json.dumps(obj, sort_keys=True, default=_json_default).encode()).hexdigest()[:16]


def write_manifest(out_dir: str | Path, manifest: dict) -> Path:
    """Every stage ends by writing ``manifest.json`` into its output folder (ARCHITECTURE.md contract)."""
    path = Path(out_dir) / "manifest.json"
    atomic_write_json(path, manifest)
    return path


def read_manifest(out_dir: str | Path) -> dict | None:
    path = Path(out_dir) / "manifest.json"
    if not path.exists():
        return None
    return json.loads(path.read_text())


def source_checkout() -> Path | None:
    """The repository this package runs from (pyproject.toml beside tgm/), or None for an installed wheel."""
    repo = Path(__file__).resolve().parents[2]
    return repo if (repo / "pyproject.toml").is_file() and (repo / "tgm" / "__init__.py").is_file() else None


def state_dir() -> Path:
    """Where the embedded defaults live (MLflow's SQLite store, Prefect's home, stage outputs):
    ``$TGM_HOME/.tgm`` when TGM_HOME is set, else ``<repository>/.tgm`` in a source checkout, else (an installed
    wheel: never inside the install tree) the user data folder ``$XDG_DATA_HOME/tgm`` (``~/.local/share/tgm``)."""
    root = os.environ.get("TGM_HOME")
    if root:
        return Path(root).expanduser().resolve() / ".tgm"
    if source_checkout() is not None:
        return source_checkout() / ".tgm"
    data = os.environ.get("XDG_DATA_HOME") or Path.home() / ".local" / "share"
    return Path(data).expanduser().resolve() / "tgm"


def cache_dir(*parts: str) -> Path:
    """A folder for derived files (the low-poly robot URDF, procedural textures): ``$TGM_CACHE`` or the
    system temp folder."""
    root = Path(os.environ.get("TGM_CACHE") or Path(tempfile.gettempdir()) / "tgm_cache")
    path = root.joinpath(*parts)
    path.mkdir(parents=True, exist_ok=True)
    return path


def jsonable(obj):
    """Numpy scalars and arrays, tuples and sets -> plain JSON types (recursively)."""
    import numpy as np

    if isinstance(obj, dict):
        return {str(k): jsonable(v) for k, v in obj.items()}
    if isinstance(obj, (list, tuple, set)):
        return [jsonable(v) for v in obj]
    if isinstance(obj, np.ndarray):
        return obj.tolist()
    if isinstance(obj, (np.floating, np.integer, np.bool_)):
        return obj.item()
    return obj
