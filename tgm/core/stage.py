"""The stage contract: every stage is ``run(cfg, inputs, out) -> manifest`` plus ``key(cfg, inputs) -> str``.

A stage's key hashes the configuration sections it reads, its inputs' identities (their content hash, else
their own stage key) and the source of the stage's import closure, computed from the code (every ``tgm``
module its entry module imports, transitively, function-level imports included). Its output folder is
finished for a key exactly when ``manifest.json`` there records that key: that manifest is the one cache.
"""

from __future__ import annotations

import ast
import hashlib
import os
import socket
import time
from collections.abc import Callable, Mapping
from dataclasses import dataclass, field
from functools import lru_cache
from pathlib import Path

from tgm.core.io import hash_obj, read_manifest, write_manifest

PACKAGE_ROOT = Path(__file__).resolve().parents[1]   # the tgm package folder
CACHED, RAN = "cached", "ran"   # what a stage instance did: found finished, or ran


def _module_file(module: str, root: Path) -> Path | None:
    parts = module.split(".")
    if parts[0] != root.name:
        return None
    base = root.parent.joinpath(*parts)
    for f in (base.with_suffix(".py"), base / "__init__.py"):
        if f.exists():
            return f
    return None


def _imports(f: Path, module: str, root: Path) -> set[str]:
    """The project modules ``f`` imports (``from a import b`` counts b when b is a module)."""
    is_pkg = f.name == "__init__.py"
    out: set[str] = set()
    for node in ast.walk(ast.parse(f.read_text(), str(f))):
        if isinstance(node, ast.Import):
            out.update(a.name for a in node.names)
        elif isinstance(node, ast.ImportFrom):
            if node.level:
                base = module.split(".")[: len(module.split(".")) - node.level + (1 if is_pkg else 0)]
                mod = ".".join(base + ([node.module] if node.module else []))
            else:
                mod = node.module or ""
            out.add(mod)
            out.update(f"{mod}.{a.name}" for a in node.names)
        elif isinstance(node, ast.Call) and getattr(node.func, "attr", getattr(node.func, "id", "")) == "import_module":
            out.update(_dynamic_targets(node.args[0], root) if node.args else ())
    return {m for m in out if m.split(".")[0] == root.name and _module_file(m, root)}


def _dynamic_targets(arg: ast.expr, root: Path) -> set[str]:
    """``import_module("tgm.a.b")`` names one module; ``import_module(f"tgm.a.{name}")`` any module of tgm.a."""
    if isinstance(arg, ast.Constant) and isinstance(arg.value, str):
        return {arg.value}
    if isinstance(arg, ast.JoinedStr) and arg.values and isinstance(arg.values[0], ast.Constant):
        pkg = str(arg.values[0].value).rstrip(".")
        folder = _module_file(pkg, root)
        if folder is not None and folder.name == "__init__.py":
            return {f"{pkg}.{f.stem}" for f in folder.parent.glob("*.py") if f.stem != "__init__"}
    return set()


def import_closure(module: str, root: Path = PACKAGE_ROOT) -> list[Path]:
    """Every project source file that importing ``module`` executes: its imports, transitively, and the
    ``__init__`` of every package on the way."""
    seen: set[str] = set()
    todo = [module]
    while todo:
        m = todo.pop()
        if m in seen:
            continue
        seen.add(m)
        parts = m.split(".")
        todo.extend(".".join(parts[:i]) for i in range(1, len(parts)))   # parent packages run first
        f = _module_file(m, root)
        if f is not None:
            todo.extend(_imports(f, m, root) - seen)
    return sorted({f for m in seen if (f := _module_file(m, root)) is not None})


@lru_cache(maxsize=None)
def code_hash(module: str, root: Path = PACKAGE_ROOT) -> str:
    h = hashlib.sha256()
    for f in import_closure(module, root):
        h.update(f.relative_to(root.parent).as_posix().encode())
        h.update(f.read_bytes())
    return h.hexdigest()[:12]


def input_identity(folder: str | Path) -> str:
    """What a downstream key records of an input folder: its content hash, else the key it was made with."""
    m = read_manifest(folder)
    if m is None:
        raise FileNotFoundError(f"{folder} is not a finished stage folder (no manifest.json)")
    ident = m.get("content_hash") or m.get("stage_key")
    if not ident:
        raise ValueError(f"{Path(folder) / 'manifest.json'} names neither a content_hash nor a stage_key")
    return str(ident)


def owned(out: str | Path, wait_s: float = 0.0):
    """The lock of a stage folder (``.<folder>.lock`` beside it): one writer at a time, so two runs never append
    to one folder's records; another writer is waited for up to ``wait_s``, then refused naming its holder."""
    from tgm.core.lock import exclusive

    out = Path(out)
    return exclusive(out.parent / f".{out.name}.lock", f"the stage folder {out}", wait_s=wait_s)


@dataclass(frozen=True)
class Stage:
    """One stage of the study. ``fn(cfg, inputs, out, **options) -> manifest`` does the work; ``sections`` are
    the configuration sections it reads; ``params`` are the extra arguments (not config) that change its output."""
    name: str
    fn: Callable[..., dict]
    sections: tuple[str, ...]
    params: tuple[str, ...] = field(default=())

    @property
    def module(self) -> str:
        return self.fn.__module__

    def key(self, cfg: Mapping, inputs: Mapping[str, str | Path], root: Path = PACKAGE_ROOT, **params) -> str:
        """``cfg``: the experiment configuration as JSON (``model_dump(mode="json")``)."""
        stray = set(params) - set(self.params)
        if stray:
            raise TypeError(f"stage {self.name} takes no key parameter(s) {sorted(stray)}")
        return hash_obj({"stage": self.name, "code": code_hash(self.module, root),
                         "config": {s: cfg[s] for s in self.sections},
                         "inputs": {n: input_identity(p) for n, p in sorted(inputs.items())},
                         "params": {p: params.get(p) for p in self.params}})

    def finished(self, out: str | Path, key: str) -> dict | None:
        """The manifest of ``out`` when it holds this stage's finished output for ``key``, else None."""
        m = read_manifest(out)
        return m if m and m.get("stage_key") == key and m.get("complete", True) else None

    def obtain(self, out: str | Path, key: str, make: Callable[[], dict], wait_s: float = 0.0) -> tuple[dict, str]:
        """(manifest, "cached" | "ran"): the finished output for ``key`` in ``out``, else ``make()``'s, with the
        folder's lock held (``owned``: another writer is waited for up to ``wait_s``, then refused)."""
        with owned(out, wait_s=wait_s):
            if (m := self.finished(out, key)) is not None:
                return m, CACHED
            return make(), RAN

    def run(self, cfg, inputs: Mapping[str, str | Path], out: str | Path, key: str, **options) -> dict:
        """Run into ``out`` and mark it finished for ``key``; the manifest records when and where (host, process)
        the stage ran."""
        started = time.time()
        m = self.fn(cfg, {n: Path(p) for n, p in inputs.items()}, Path(out), **options)
        m = {**(m or read_manifest(out) or {}), "stage_key": key, "stage_interval": [started, time.time()],
             "stage_host": socket.gethostname(), "stage_pid": os.getpid()}
        write_manifest(out, m)
        return m
