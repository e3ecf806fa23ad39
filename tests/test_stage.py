"""The stage contract: keys follow the code a stage really imports, and the manifest is the only cache."""

from __future__ import annotations

import shutil
from pathlib import Path

import pytest

from tgm.core.io import write_manifest
from tgm.core.stage import (
    PACKAGE_ROOT,
    Stage,
    code_hash,
    import_closure,
    input_identity,
)
from tgm.data.stage import DEMOS, REPLAY
from tgm.evaluate.stage import EVALUATE
from tgm.train.stage import TRAIN


def _rel(files):
    return {f.relative_to(PACKAGE_ROOT.parent).as_posix() for f in files}


def test_import_closure_includes_function_level_and_dynamic_imports():
    train = _rel(import_closure(TRAIN.module))
    # the in-training closed-loop check runs the simulator and the evaluator (imported inside functions)
    for f in ("tgm/train/loop.py", "tgm/sim/env.py", "tgm/evaluate/rollout.py", "tgm/core/pointcloud.py",
              "tgm/data/replay/reader.py", "tgm/sim/tasks/stack_cups.py", "tgm/config.py", "tgm/__init__.py"):
        assert f in train, f
    replay = _rel(import_closure(REPLAY.module))
    assert {"tgm/data/cleaning.py", "tgm/data/sampling.py", "tgm/sim/checks.py"} <= replay
    demos = _rel(import_closure(DEMOS.module))
    assert "tgm/sim/tasks/meat_off_grill.py" in demos          # tasks are imported by name
    assert not any(f.startswith(("tgm/model/", "tgm/train/", "flows/")) for f in demos)


def test_changing_a_file_of_train_changes_only_train_and_what_follows(tmp_path):
    copy = tmp_path / "tgm"
    shutil.copytree(PACKAGE_ROOT, copy, ignore=shutil.ignore_patterns("__pycache__"))
    loop = copy / "train" / "loop.py"
    loop.write_text(loop.read_text() + "\n# a change\n")
    before = {s.name: code_hash(s.module) for s in (DEMOS, REPLAY, TRAIN, EVALUATE)}
    after = {s.name: code_hash(s.module, copy) for s in (DEMOS, REPLAY, TRAIN, EVALUATE)}
    assert before["demos"] == after["demos"] and before["replay"] == after["replay"]
    assert before["train"] != after["train"]
    # evaluation follows through its input: the training folder's identity is the key it was made with
    cfg = {s: {} for s in ("demos", "eval", "sim")}
    a, b = tmp_path / "a", tmp_path / "b"
    write_manifest(a, {"stage_key": "k1"})
    write_manifest(b, {"stage_key": "k2"})
    assert EVALUATE.key(cfg, {"policy": a}, suite="rlbench") != EVALUATE.key(cfg, {"policy": b}, suite="rlbench")


def _double(cfg, inputs, out, factor=2):
    out.mkdir(parents=True, exist_ok=True)
    (out / "value.txt").write_text(str(cfg.value * factor))
    return {"value": cfg.value * factor}


class _Cfg:
    value = 3


def test_manifest_alone_decides_whether_a_stage_is_finished(tmp_path):
    stage = Stage("double", _double, sections=("x",), params=("factor",))
    key = stage.key({"x": 1}, {}, factor=2)
    assert key != stage.key({"x": 2}, {}, factor=2) != stage.key({"x": 1}, {}, factor=3)
    out = tmp_path / "out"
    assert stage.finished(out, key) is None
    m = stage.run(_Cfg(), {}, out, key, factor=2)
    assert m["value"] == 6 and stage.finished(out, key)["stage_key"] == key
    assert stage.finished(out, "another") is None
    shutil.rmtree(out)                       # a deleted folder is not finished, whatever else remains
    assert stage.finished(out, key) is None
    with pytest.raises(TypeError):
        stage.key({"x": 1}, {}, bogus=1)


def test_input_identity_needs_a_finished_folder(tmp_path):
    with pytest.raises(FileNotFoundError):
        input_identity(tmp_path / "nothing")
    write_manifest(tmp_path / "r", {"content_hash": "abc", "stage_key": "k"})
    assert input_identity(tmp_path / "r") == "abc"
    write_manifest(tmp_path / "t", {"stage": "train"})
    with pytest.raises(ValueError):
        input_identity(tmp_path / "t")


def test_every_stage_reads_existing_config_sections():
    from tgm.config import load_config

    cfg = load_config("smoke", "full", []).model_dump(mode="json")
    for stage in (DEMOS, REPLAY, TRAIN, EVALUATE):
        assert set(stage.sections) <= set(cfg), stage.name
        assert Path(import_closure(stage.module)[0]).exists()
