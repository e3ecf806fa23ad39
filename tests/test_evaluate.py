"""Closed-loop evaluation: the oracle and random checks, statistics, resume and crash handling."""

from __future__ import annotations

import json
import math
import textwrap
from collections import Counter

import numpy as np
import pandas as pd
import pytest

from tgm.evaluate import evaluate, load_policy, stats
from tgm.evaluate.plan import plan_episodes, record_key, resolve_settings, wants_strip
from tgm.evaluate.policies import OraclePolicy, PolicyLoadError, RandomPolicy
from tgm.evaluate.records import RecordLog
from tgm.sim.seeds import TEST_SEED_BASE
from tgm.sim.tasks import TASK_NAMES


def _lines(path):
    return [json.loads(x) for x in path.read_text().splitlines() if x.strip()]


# ------------------------------------------------------------------------------------------ oracle / random


@pytest.mark.parametrize("settings", [["none", "distractor"], ["mo_size", "all_factors"]])
def test_oracle_high_on_stack_blocks(tmp_path, settings):
    s = evaluate("oracle", "colosseum", ["stack_blocks"], settings, episodes=2, repeats=1, workers=0,
                 out_dir=tmp_path, progress=False)
    assert s["complete"] and s["recorded_episodes"] == 2 * len(settings)
    for setting in settings:
        assert s["settings"][setting]["mean"] >= 95.0, s["failures"]
    recs = _lines(tmp_path / "episodes.jsonl")
    assert all(r["seed"] >= TEST_SEED_BASE for r in recs)          # test seeds, disjoint from training
    assert all(r["rendered"] is False for r in recs)                # the oracle needs no observations


def _other_tasks():
    try:
        return [t for t in TASK_NAMES if t != "stack_blocks"]
    except Exception:  # noqa: BLE001  (a task module being written elsewhere may not import yet)
        return []


OTHER_TASKS = _other_tasks()


@pytest.mark.parametrize("task", OTHER_TASKS)
def test_oracle_high_on_other_available_tasks(tmp_path, task):
    s = evaluate("oracle", "rlbench", [task], None, episodes=2, repeats=1, workers=0, out_dir=tmp_path,
                 progress=False)
    assert s["overall"]["mean"] >= 95.0, s["failures"]


def test_random_low_and_failure_causes(tmp_path):
    # reachable random poses run to the action limit (kept short here); unconstrained ones end in IK failures
    s = evaluate("random", "colosseum", ["stack_blocks"], ["none", "table_color"], episodes=2, repeats=1,
                 workers=0, out_dir=tmp_path / "a", progress=False, max_actions=6)
    assert s["overall"]["mean"] <= 25.0
    recs = _lines(tmp_path / "a" / "episodes.jsonl")
    assert {r["failure_cause"] for r in recs} <= {"collision", "timeout", "wrong_object", "dropped"}
    assert all(r["n_actions"] == 6 for r in recs)
    s = evaluate("random", "rlbench", ["stack_blocks"], None, episodes=3, repeats=1, workers=0,
                 out_dir=tmp_path / "b", progress=False, max_actions=8, policy_kwargs={"reachable_only": False})
    assert s["overall"]["mean"] <= 25.0
    recs = _lines(tmp_path / "b" / "episodes.jsonl")
    assert {r["failure_cause"] for r in recs} <= {"ik_failure", "collision", "timeout", "wrong_object", "dropped"}
    assert all(0 < r["n_actions"] <= 8 for r in recs)


def test_rendered_rollout_and_png_strip(tmp_path):
    s = evaluate("oracle", "rlbench", ["stack_blocks"], None, episodes=2, repeats=1, workers=0, out_dir=tmp_path,
                 progress=False, render="always", strip_episodes=["stack_blocks:1"])
    assert s["overall"]["mean"] == 100.0 and s["rendered"] is True
    strips = list((tmp_path / "strips").glob("*.png"))
    assert len(strips) == 1 and "_e1_" in strips[0].name
    import cv2

    img = cv2.imread(str(strips[0]))
    rec = [r for r in _lines(tmp_path / "episodes.jsonl") if r["episode"] == 1][0]
    assert img is not None and img.shape[1] > 128 * (rec["n_actions"] + 1)   # reset + one frame per action


def test_load_policy_specs(tmp_path):
    assert isinstance(load_policy("oracle"), OraclePolicy)
    assert isinstance(load_policy("random"), RandomPolicy)
    with pytest.raises(PolicyLoadError):
        load_policy("no_such_policy")
    ckpt = tmp_path / "ckpt"
    ckpt.mkdir()
    try:
        import tgm.model.policy as mp
        has_loader = hasattr(mp, "load_checkpoint_policy")
    except ImportError:
        has_loader = False
    if not has_loader:
        with pytest.raises(PolicyLoadError, match="load_checkpoint_policy|not importable"):
            load_policy(str(ckpt))


def test_plan_seeds_settings_and_strip_selectors():
    specs, skipped = plan_episodes("rlbench", ["stack_blocks"], ["none"], 5, 3)
    assert len(specs) == 15 and len({s["seed"] for s in specs}) == 15
    assert resolve_settings("rlbench") == ["none"]
    col = resolve_settings("colosseum")
    assert col[0] == "none" and col[-1] == "all_factors" and len(col) == 14
    assert resolve_settings("colosseum", ["All", "none", "mo-color"]) == ["all_factors", "none", "mo_color"]
    spec = {"task": "stack_blocks", "setting": "none", "repeat": 0, "episode": 2}
    assert wants_strip(spec, ["2"]) and wants_strip(spec, ["stack_blocks:*:2"])
    assert not wants_strip(spec, ["1"]) and not wants_strip({**spec, "repeat": 1}, ["2"])


def test_unsupported_factors_are_skipped_and_reported(monkeypatch):
    from tgm.sim.tasks.stack_blocks import StackBlocks

    monkeypatch.setattr(StackBlocks, "unsupported_factors", {"camera_pose": "for the test"})
    specs, skipped = plan_episodes("colosseum", ["stack_blocks"], ["none", "camera_pose"], 2, 1)
    assert {s["setting"] for s in specs} == {"none"}
    assert skipped == [{"task": "stack_blocks", "setting": "camera_pose", "reason": "for the test"}]


# ------------------------------------------------------------------------------------------------ statistics


def _rec(task, setting, repeat, i, success, variant=None):
    r = {"suite": "colosseum", "task": task, "setting": setting, "repeat": repeat, "seed": 1000 + i,
         "success": success, "failure_cause": None if success else "timeout", "wall_time_s": 1.0}
    if variant:
        r["variant"] = variant
    return r


def test_mean_std_over_repeats():
    # task A, setting none: repeat 0 -> 3/4, repeat 1 -> 1/4, repeat 2 -> 2/4
    recs = []
    for rep, wins in enumerate([3, 1, 2]):
        recs += [_rec("A", "none", rep, i, i < wins) for i in range(4)]
    # task B, setting none: 4/4 in every repeat
    for rep in range(3):
        recs += [_rec("B", "none", rep, i, True) for i in range(4)]
    t = stats.mean_std(recs).set_index("task")
    assert t.loc["A", "mean"] == pytest.approx(50.0)
    assert t.loc["A", "std"] == pytest.approx(np.std([75, 25, 50], ddof=1))
    assert t.loc["A", "repeats"] == 3 and t.loc["A", "episodes"] == 12
    assert t.loc["B", "std"] == 0.0
    assert stats.mean_std(recs, ddof=0).set_index("task").loc["A", "std"] == pytest.approx(np.std([75, 25, 50]))
    avg = stats.setting_averages(recs).set_index("setting")
    assert avg.loc["none", "mean"] == pytest.approx(75.0)
    # per repeat, the task average: (75+100)/2, (25+100)/2, (50+100)/2
    assert avg.loc["none", "std"] == pytest.approx(np.std([87.5, 62.5, 75.0], ddof=1))
    summ = stats.summarize(recs)
    assert summ["overall"]["mean"] == pytest.approx(75.0)
    assert summ["failures"]["A/none"] == {"timeout": 6}
    one = stats.mean_std([_rec("A", "none", 0, 0, True)])
    assert one["std"].iloc[0] == 0.0                                  # a single repeat has no spread


def test_setting_averages_and_perturbed_average():
    recs = [_rec("A", "none", 0, i, True) for i in range(2)]
    recs += [_rec("A", "distractor", 0, i, i == 0) for i in range(2)]
    recs += [_rec("A", "mo_color", 0, i, False) for i in range(2)]
    s = stats.summarize(recs)
    assert s["settings"]["none"]["mean"] == 100.0 and s["settings"]["distractor"]["mean"] == 50.0
    assert s["overall"]["mean"] == pytest.approx(50.0)
    assert s["perturbed_average"]["mean"] == pytest.approx(25.0)


def test_average_rank_with_ties():
    table = pd.DataFrame({"s1": [90.0, 80.0, 80.0], "s2": [50.0, 60.0, 70.0], "s3": [10.0, 10.0, 10.0]},
                         index=["full", "wo_ctm", "baseline"])
    ranks = stats.rank_table(table)
    assert ranks["s1"].tolist() == [1.0, 2.5, 2.5]
    assert ranks["s2"].tolist() == [3.0, 2.0, 1.0]
    assert ranks["s3"].tolist() == [2.0, 2.0, 2.0]
    avg = stats.average_rank(table)
    assert avg["full"] == pytest.approx((1 + 3 + 2) / 3)
    assert avg["wo_ctm"] == pytest.approx((2.5 + 2 + 2) / 3)
    assert avg["baseline"] == pytest.approx((2.5 + 1 + 2) / 3)
    assert avg.mean() == pytest.approx(2.0)                            # ranks of 3 variants average to 2
    # missing cells are not ranked
    table.loc["baseline", "s3"] = math.nan
    assert stats.rank_table(table)["s3"].tolist()[:2] == [1.5, 1.5]
    # from records of several variants
    recs = [_rec("A", "none", 0, i, i < 2, "full") for i in range(4)]
    recs += [_rec("A", "none", 0, i, i < 1, "wo_itm") for i in range(4)]
    recs += [_rec("A", "distractor", 0, i, i < 1, "full") for i in range(4)]
    recs += [_rec("A", "distractor", 0, i, i < 1, "wo_itm") for i in range(4)]
    r = stats.average_rank_from_records(recs)
    assert r["full"] == pytest.approx(1.25) and r["wo_itm"] == pytest.approx(1.75)


# ------------------------------------------------------------------------------------ resume and crashes


def test_resume_after_interruption_records_each_episode_once(tmp_path):
    # bookkeeping only: three actions an episode (a random pose is reached by sampling IK, so episodes run long)
    kw = dict(policy_spec="random", suite="colosseum", tasks=["stack_blocks"], perturbations=["none", "distractor"],
              episodes=2, repeats=2, workers=0, out_dir=tmp_path, progress=False, max_actions=3,
              policy_kwargs={"reachable_only": False})
    first = evaluate(**kw, limit=4)                                   # interrupted after 4 episodes
    assert first["recorded_episodes"] == 4 and not first["complete"]
    path = tmp_path / "episodes.jsonl"
    # an interrupted write: the last record is cut in half
    data = path.read_bytes()
    last_start = data.rstrip(b"\n").rfind(b"\n") + 1
    path.write_bytes(data[: last_start + (len(data) - last_start) // 2])
    assert len(RecordLog(path).load(repair=False)) == 3
    second = evaluate(**kw)
    assert second["complete"] and second["recorded_episodes"] == 8 and second["new_episodes"] == 5
    keys = [record_key(r) for r in _lines(path)]
    assert len(keys) == 8 and len(set(keys)) == 8                     # each episode exactly once
    third = evaluate(**kw)                                            # nothing left to do
    assert third["new_episodes"] == 0 and len(_lines(path)) == 8
    man = json.loads((tmp_path / "manifest.json").read_text())
    assert man["stage"] == "evaluate" and man["complete"] and man["recorded_episodes"] == 8
    with pytest.raises(ValueError, match="different settings"):
        evaluate(**{**kw, "policy_spec": "oracle"})


class _RaisingPolicy(RandomPolicy):
    def __init__(self, bad_seed):
        super().__init__(reachable_only=False)
        self.bad_seed = bad_seed
        self.calls = Counter()

    def reset(self, env_info):
        super().reset(env_info)
        self.calls[env_info["seed"]] += 1
        if env_info["seed"] == self.bad_seed:
            raise RuntimeError("injected simulator failure")


def test_crash_is_retried_once_then_recorded_as_sim_crash(tmp_path):
    bad = TEST_SEED_BASE + 1
    policy = _RaisingPolicy(bad)
    s = evaluate(policy, "rlbench", ["stack_blocks"], None, episodes=3, repeats=1, workers=0, out_dir=tmp_path,
                 progress=False, max_actions=3)
    recs = {r["seed"]: r for r in _lines(tmp_path / "episodes.jsonl")}
    assert len(recs) == 3 and s["sim_crashes"] == 1
    assert recs[bad]["failure_cause"] == "sim_crash" and recs[bad]["attempts"] == 2 and not recs[bad]["success"]
    assert "injected simulator failure" in recs[bad]["error"]
    assert policy.calls[bad] == 2                                     # tried, then retried once
    assert all(recs[k]["failure_cause"] != "sim_crash" for k in recs if k != bad)
    assert s["failures"]["stack_blocks/none"]["sim_crash"] == 1


def test_worker_process_death_in_pool(tmp_path, monkeypatch):
    """A worker that dies (as on a simulator segfault) is replaced; the other episodes are unaffected, the
    culprit is re-run alone and recorded as sim_crash; a raising episode is retried in the worker."""
    mod = tmp_path / "faulty_policy_mod.py"
    mod.write_text(textwrap.dedent("""
        import os
        from tgm.evaluate.policies import RandomPolicy

        class Faulty(RandomPolicy):
            def __init__(self, exit_seed, raise_seed):
                super().__init__(reachable_only=False)
                self.exit_seed, self.raise_seed = exit_seed, raise_seed

            def reset(self, env_info):
                super().reset(env_info)
                if env_info["seed"] == self.exit_seed:
                    os._exit(17)
                if env_info["seed"] == self.raise_seed:
                    raise RuntimeError("injected")
    """))
    monkeypatch.syspath_prepend(str(tmp_path))
    out = tmp_path / "run"
    s = evaluate("faulty_policy_mod:Faulty", "rlbench", ["stack_blocks"], None, episodes=3, repeats=1, workers=2,
                 out_dir=out, progress=False, max_actions=3,
                 policy_kwargs={"exit_seed": TEST_SEED_BASE + 1, "raise_seed": TEST_SEED_BASE + 2})
    recs = {r["seed"] - TEST_SEED_BASE: r for r in _lines(out / "episodes.jsonl")}
    assert sorted(recs) == [0, 1, 2] and s["complete"]
    assert recs[1]["failure_cause"] == "sim_crash" and "died" in recs[1]["error"]
    assert recs[2]["failure_cause"] == "sim_crash" and recs[2]["attempts"] == 2
    assert recs[0]["failure_cause"] != "sim_crash" and recs[0]["attempts"] == 1
    assert s["sim_crashes"] == 2


@pytest.mark.parametrize("method", ["forkserver", "spawn"])
def test_pool_workers_see_the_owners_environment_of_the_moment(tmp_path, monkeypatch, method):
    """A forkserver, once started, forks every later worker from itself: the workers still get the pool owner's
    environment as it is when the pool starts (here a value set after an earlier pool started the server)."""
    mod = tmp_path / "env_policy_mod.py"
    mod.write_text(textwrap.dedent("""
        import os
        from tgm.evaluate.policies import RandomPolicy

        class EnvReader(RandomPolicy):
            def reset(self, env_info):
                super().reset(env_info)
                if os.environ.get("TGM_TEST_MARK") != "second":
                    raise RuntimeError(f"worker saw TGM_TEST_MARK={os.environ.get('TGM_TEST_MARK')}")
    """))
    monkeypatch.syspath_prepend(str(tmp_path))
    kw = dict(suite="rlbench", tasks=["stack_blocks"], perturbations=None, episodes=1, repeats=1, workers=2,
              progress=False, max_actions=1, start_method=method, retries=0)
    monkeypatch.setenv("TGM_TEST_MARK", "first")
    evaluate("random", out_dir=tmp_path / "a", **kw)
    monkeypatch.setenv("TGM_TEST_MARK", "second")
    s = evaluate("env_policy_mod:EnvReader", out_dir=tmp_path / "b", **kw)
    assert s["sim_crashes"] == 0, _lines(tmp_path / "b" / "episodes.jsonl")[0].get("error")


def test_colosseum_episodes_override_applies_to_that_suite_only(tmp_path):
    from tgm.config import load_config
    from tgm.evaluate.suites import evaluate_from_config

    cfg = load_config("smoke", "full", ["eval.episodes=2", "eval.colosseum_episodes=1", "eval.repeats=1",
                                        "eval.workers=1", "eval.max_actions=2"])
    col = evaluate_from_config("random", cfg, "colosseum", tmp_path / "col", tasks=["stack_blocks"],
                               perturbations=["distractor"], progress=False)
    rl = evaluate_from_config("random", cfg, "rlbench", tmp_path / "rl", tasks=["stack_blocks"], progress=False)
    assert col["episodes"] == 1 and rl["episodes"] == 2


def test_wrong_object_names_the_other_meat_and_the_base_cup():
    from tgm.evaluate.rollout import is_wrong_object
    from tgm.sim.env import TgmEnv, seed_variation

    env = TgmEnv("meat_off_grill", image_size=32)
    try:
        seed = next(s for s in range(100) if seed_variation("meat_off_grill", s) == 1)   # the steak
        env.reset_state_only(seed)
        assert env.task.target == "steak"
        assert is_wrong_object(env.task, env.world, "chicken")
        assert not is_wrong_object(env.task, env.world, "steak")
    finally:
        env.close()
    env = TgmEnv("stack_cups", image_size=32)
    try:
        env.reset_state_only(0)
        assert is_wrong_object(env.task, env.world, env.task.base.name)
        assert not any(is_wrong_object(env.task, env.world, c.name) for c in env.task.cups)
    finally:
        env.close()
