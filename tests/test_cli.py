"""The `tgm` command: demos generate / verify / show, replay build / compare, and clear errors for bad input."""

from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parent.parent


def tgm(*args, check=True):
    p = subprocess.run([sys.executable, "-m", "tgm.cli", *args], cwd=ROOT, capture_output=True, text=True,
                       timeout=600, env={**os.environ, "TGM_CACHE": os.environ.get("TGM_CACHE", "/tmp/tgm_cache")})
    if check and p.returncode != 0:
        raise AssertionError(f"tgm {' '.join(args)} -> {p.returncode}\n{p.stdout[-2000:]}\n{p.stderr[-3000:]}")
    return p


@pytest.fixture(scope="module")
def store(tmp_path_factory):
    out = tmp_path_factory.mktemp("cli") / "demos"
    tgm("demos", "generate", "--tasks", "stack_blocks", "--episodes", "3", "--workers", "2", "--image-size", "48",
        "--out", str(out))
    return out


def test_generate_writes_an_index_and_reports_keyframe_agreement(store):
    index = json.loads((store / "index.json").read_text())
    assert len(index["episodes"]) == 3
    manifest = json.loads((store / "manifest.json").read_text())
    assert manifest["episodes"] == {"stack_blocks": 3}
    assert 0.0 <= manifest["heuristic_keyframe_agreement"]["f1"] <= 1.0


def test_rerun_skips_valid_episodes(store):
    before = {p.name: p.stat().st_mtime_ns for p in store.glob("*.npz")}
    p = tgm("demos", "generate", "--tasks", "stack_blocks", "--episodes", "3", "--image-size", "48",
            "--out", str(store))
    assert json.loads(p.stdout)["new_episodes"] == 0
    assert {p.name: p.stat().st_mtime_ns for p in store.glob("*.npz")} == before


def test_verify_names_a_truncated_episode_and_the_rest_stays_usable(store, tmp_path):
    import shutil

    copy = tmp_path / "copy"
    shutil.copytree(store, copy)
    victim = sorted(copy.glob("*.npz"))[0]
    victim.write_bytes(victim.read_bytes()[: victim.stat().st_size // 2])
    p = tgm("demos", "verify", str(copy), check=False)
    assert p.returncode == 1 and victim.name in p.stdout
    p = tgm("demos", "show", str(copy), "--episode", "1", "--out", str(tmp_path / "sheet.png"))
    assert (tmp_path / "sheet.png").stat().st_size > 1000
    # the replay builder names the corrupt file instead of failing obscurely
    p = tgm("replay", "build", "--demos", str(copy), "--strategy", "optimized", "--out", str(tmp_path / "r"),
            check=False)
    assert p.returncode == 2 and victim.name in p.stderr


def test_replay_build_and_compare(store, tmp_path):
    a = tgm("replay", "build", "--demos", str(store), "--strategy", "conventional", "--out", str(tmp_path / "a"))
    b = tgm("replay", "build", "--demos", str(store), "--strategy", "optimized", "--out", str(tmp_path / "b"))
    sa, sb = json.loads(a.stdout), json.loads(b.stdout)
    assert sb["bytes_on_disk"] < sa["bytes_on_disk"] and sb["num_samples"] <= sa["num_samples"]
    p = tgm("replay", "compare", str(tmp_path / "a"), str(tmp_path / "b"))
    assert "bytes_on_disk" in p.stdout and (tmp_path / "b" / "temporal_histograms.png").exists()


@pytest.mark.parametrize("args, message", [
    (["demos", "generate", "--tasks", "stack_blokcs", "--out", "/tmp/x"], "valid tasks"),
    (["demos", "generate", "--perturbation", "mo_colour", "--out", "/tmp/x"], "valid: "),
    (["demos", "generate", "--preset", "quik", "--out", "/tmp/x"],
     "Invalid value for '--preset': Value error, 'quik' is not one of 'smoke', 'quick', 'study', 'standard', 'paper', 'tests'."),
    (["demos", "export", "/tmp", "--format", "zarr", "--out", "/tmp/x"],
     "Invalid value for '--format': Value error, 'zarr' is not one of 'lerobot', 'robomimic'."),
    (["replay", "build", "--demos", "/nonexistent", "--out", "/tmp/x"], "/nonexistent"),
    (["replay", "build", "--demos", "/tmp", "--strategy", "fancy", "--out", "/tmp/x"],
     "Invalid value for '--strategy': Value error, 'fancy' is not one of 'conventional', 'optimized'."),
    (["replay", "build", "--demos", "/tmp", "--checkers", "pybullet", "--out", "/tmp/x"],
     "Invalid value for '--checkers': Value error, 'pybullet' is not one of 'sim', 'none'."),
    (["train", "--replay", "/nonexistent", "--out", "/tmp/x"], "not a replay folder"),
    (["train", "--variant", "fulll", "--replay", "/tmp", "--out", "/tmp/x"],
     "Invalid value for '--variant': Value error, 'fulll' is not one of 'full', 'wo_ctm', 'wo_itm', 'wo_cib', "
     "'depth_branch', 'baseline', 'wo_motion_saliency'"),
    (["eval", "--policy", "oracle", "--suite", "rlbenchh", "--out", "/tmp/x"],
     "Invalid value for '--suite': Value error, 'rlbenchh' is not one of 'rlbench', 'colosseum'."),
    (["eval", "--policy", "oracle", "--max-actions", "0", "--out", "/tmp/x"], "--max-actions must be at least 1"),
    (["eval", "--policy", "oracle", "--split", "validation", "--out", "/tmp/x"],
     "Invalid value for '--split': Value error, 'validation' is not one of 'train', 'val', 'test'."),
    (["eval", "--policy", "oracle", "--split", "TEST", "--out", "/tmp/x"],
     "Invalid value for '--split': Value error, 'TEST' is not one of 'train', 'val', 'test'."),
    (["ablate", "--preset", "smoke", "--runner", "ray"],
     "Invalid value for '--runner': 'ray' is not one of local, dask-local, dask://HOST:PORT"),
    (["ablate", "--preset", "smok"], "'smok' is not one of 'smoke', 'quick', 'study', 'standard', 'paper', 'tests'."),
])
def test_bad_input_is_a_clear_error(args, message):
    """Choices are typer choice types (Literal): rejected before any work (exit 2, nothing written), the message
    naming every valid value, on one line (click's plain error, not a wrapped box, so it can be grepped)."""
    p = tgm(*args, check=False)
    assert p.returncode == 2, p.stderr
    assert message in p.stderr, p.stderr


def test_help_lists_the_choices_and_completion_offers_them():
    p = tgm("eval", "--help")
    assert "<rlbench|colosseum>" in p.stdout and "<train|val|test>" in p.stdout
    assert "<local|dask-local|dask://HOST:PORT>" in tgm("ablate", "--help").stdout
    env = {**os.environ, "_TGM_COMPLETE": "complete_bash", "COMP_WORDS": "tgm train --preset ", "COMP_CWORD": "3"}
    c = subprocess.run([str(Path(sys.executable).parent / "tgm")], env=env, capture_output=True, text=True,
                       timeout=120)
    assert c.stdout.split() == ["smoke", "quick", "study", "standard", "paper", "tests"], c.stdout + c.stderr


def test_eval_caps_the_actions_per_episode(tmp_path):
    p = tgm("eval", "--policy", "random", "--tasks", "meat_off_grill", "--episodes", "2", "--repeats", "1",
            "--workers", "1", "--max-actions", "2", "--out", str(tmp_path / "e"))
    assert json.loads(p.stdout)["max_actions"] == 2
    records = [json.loads(line) for line in (tmp_path / "e" / "episodes.jsonl").read_text().splitlines()]
    assert len(records) == 2 and all(1 <= r["n_actions"] <= 2 for r in records)


def test_eval_split_val_draws_validation_seeds(tmp_path):
    from tgm.sim.seeds import split_of, val_seed

    p = tgm("eval", "--policy", "random", "--tasks", "meat_off_grill", "--episodes", "2", "--repeats", "1",
            "--workers", "1", "--max-actions", "1", "--split", "val", "--out", str(tmp_path / "e"))
    assert json.loads(p.stdout)["split"] == "val"
    records = [json.loads(line) for line in (tmp_path / "e" / "episodes.jsonl").read_text().splitlines()]
    assert sorted(r["seed"] for r in records) == [val_seed(0, 0), val_seed(0, 1)]
    assert {split_of(r["seed"]) for r in records} == {"val"} and {r["split"] for r in records} == {"val"}


def test_tasks_names_the_paper_column_or_section_of_every_task():
    import json as _json

    proc = subprocess.run([sys.executable, "-m", "tgm.cli", "tasks", "--json"], cwd=ROOT, capture_output=True,
                          text=True, timeout=300)
    assert proc.returncode == 0, proc.stderr
    rows = _json.loads(proc.stdout[proc.stdout.index("["):])
    by = {r["task"]: r["paper"] for r in rows}
    assert by["stack_cups"] == "Table I: Stack Cups" and by["setup_chess"].startswith("Table III")
    assert all(v and v != "-" for v in by.values()), by
