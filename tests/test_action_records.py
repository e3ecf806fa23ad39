"""Per-action episode records, the failure index, the reachability probe and the failure-analysis table."""

from __future__ import annotations

import numpy as np

from tgm.core.action import Action
from tgm.evaluate.actions import region_distance
from tgm.evaluate.keyframes import action_errors, pooled_summary, summary
from tgm.evaluate.policies import OraclePolicy, RandomPolicy
from tgm.evaluate.rollout import failure_index, run_episode
from tgm.sim.env import TgmEnv
from tgm.sim.world import down_quat
from tgm_reports.failures import failure_table, summarise
from tgm_reports.tables import to_markdown


def test_oracle_records_every_action_and_no_expert_reference():
    env = TgmEnv("stack_cups", image_size=32)
    rec = run_episode(env, OraclePolicy(), 500000, render=False)
    assert rec["success"] and rec["failed_at"] is None and rec["expert_plan_length"] is None
    assert len(rec["actions"]) == rec["n_actions"]
    first = rec["actions"][0]
    assert not first["ik_failed"] and first["reached"] and first["held"]        # the first grasp holds a cup
    assert np.linalg.norm(np.subtract(first["position"], first["reached_position"])) < 0.01
    assert all(a["region_dist_m"] == 0.0 for a in rec["actions"])              # the expert stays in the region
    lo, hi = rec["object_region"]
    assert lo[2] == -0.005 and hi[2] == 0.45                                  # stack_cups states its own region


def test_unreachable_target_is_probed_and_compared_with_the_expert():
    """A random policy whose first pose is outside the workspace: an IK failure at action 0, probed, with the
    expert's first keyframe beside it."""
    class Far:
        needs_observation = False

        def reset(self, info):
            pass

        def act(self, obs, instruction):
            return Action((0.2, 0.6, 0.1), (np.pi, 0.0, 0.0), True, False)

    env = TgmEnv("stack_cups", image_size=32)
    rec = run_episode(env, Far(), 500001, render=False, expert_reference=True)
    assert rec["failure_cause"] == "ik_failure" and rec["failed_at"] == 0
    a = rec["actions"][0]
    assert a["reachability"]["in_workspace"] is False and a["reachability"]["restarts"] is False
    assert a["region_dist_m"] > 0.2 and a["expert"]["position_error_m"] > 0.3
    assert rec["expert_plan_length"] >= 4           # the expert ends at success


def test_the_experts_plan_is_replayed_once_per_seed_then_read_from_the_cache(tmp_path, monkeypatch):
    from tgm.evaluate.actions import expert_plan

    monkeypatch.setenv("TGM_CACHE", str(tmp_path))
    env = TgmEnv("open_drawer", image_size=32)
    plan = expert_plan(env, 500001, 25)
    assert plan and len(list((tmp_path / "expert_plans").glob("*.json"))) == 1
    env.reset_state_only(500002)
    assert expert_plan(env, 500001, 25) == plan and env.seed == 500002     # read, not replayed
    assert expert_plan(env, 500001, 3) == plan[:3]                         # the cap is in the key: replayed
    assert len(list((tmp_path / "expert_plans").glob("*.json"))) == 2


def test_robust_probe_finds_what_one_local_solve_misses():
    """A top-down pose with the gripper turned past the last joint's reach from the current configuration: the
    controller's check rejects it, IK from random starts or the symmetric yaw reaches it."""
    env = TgmEnv("stack_cups", image_size=32)
    env.reset_state_only(500001)
    probe = env.world.reachability_probe((-0.0342, 0.0257, 0.2876), down_quat(-2.6401))
    assert probe["in_workspace"] and probe["restarts_symmetric_yaw"]
    assert probe["restarts"] or not probe["controller"]


def test_failure_index_by_cause():
    acts = [{"index": 0, "ik_failed": False, "held": [], "contacts": [0, 0]},
            {"index": 1, "ik_failed": False, "held": ["d"], "contacts": [2, 0], "dropped": []},
            {"index": 2, "ik_failed": False, "held": [], "contacts": [3, 0], "dropped": ["d"]},
            {"index": 3, "ik_failed": True, "held": [], "contacts": [3, 0]}]
    assert failure_index("ik_failure", acts) == 3
    assert failure_index("wrong_object", acts, is_wrong=lambda n: n == "d") == 1
    assert failure_index("dropped", acts) == 2
    assert failure_index("collision", acts) == 1
    assert failure_index("timeout", acts) == 3
    assert failure_index("timeout", []) is None


def test_region_distance_and_action_errors():
    box = (np.zeros(3), np.ones(3))
    assert region_distance((0.5, 0.5, 0.5), box) == 0.0
    assert abs(region_distance((1.3, 0.5, -0.4), box) - 0.5) < 1e-9
    t = np.array([[0, 0, 0, np.pi, 0, 0.3, 1, 0]], float)
    p = t.copy()
    p[0, 0] += 0.03
    p[0, 5] += np.pi                                   # the same grasp with the symmetric yaw
    e = action_errors(p, t)
    assert abs(e["translation_m"][0] - 0.03) < 1e-6
    assert abs(e["rotation_deg"][0] - 180) < 1e-3 and e["rotation_sym_deg"][0] < 1e-3
    s = summary(e, "val_")
    assert s["val_translation_cm_median"] == 3.0 and s["val_n"] == 1


def test_pooled_summary_joins_the_samples_of_several_runs(tmp_path):
    import json

    def row(task, cm):
        return {"task": task, "translation_m": cm / 100, "rotation_deg": 1.0, "rotation_sym_deg": 1.0, "gripper_ok": True}
    for i, rows in enumerate(([row("a", 1), row("b", 9)], [row("a", 3)])):
        (tmp_path / f"k{i}.json").write_text(json.dumps({"samples": rows}))
    s = pooled_summary([tmp_path / "k0.json", tmp_path / "k1.json"])
    assert s["all"]["n"] == 3 and s["all"]["translation_cm_median"] == 3.0
    assert s["tasks"]["a"]["translation_cm_median"] == 2.0 and s["tasks"]["b"]["n"] == 1


def test_failure_table_counts_causes_from_records():
    env = TgmEnv("stack_cups", image_size=32)
    recs = [run_episode(env, RandomPolicy(seed=1), s, render=False, max_actions=3) for s in (500000, 500001)]
    recs.append(run_episode(env, OraclePolicy(), 500002, render=False))
    s = summarise(recs)
    assert s["episodes"] == 3 and s["success"] == 1
    assert sum(s[c] for c in ("ik_failure", "wrong_object", "dropped", "collision", "timeout")) == 2
    md = to_markdown(failure_table({"random+oracle": recs}))
    assert "stack_cups" in md and "random+oracle" in md


def test_controller_samples_ik_like_rlbench():
    """A pose the local IK misses but sampled IK reaches is executed (joint-space motion); one outside the
    workspace still fails; the symmetric grasp is the hand's half turn about its own axis."""
    from tgm.core.action import symmetric_grasp_euler
    from tgm.core.geometry import euler_to_quat, quat_angle

    e = (np.pi, 0.0, -2.6401)
    assert abs(symmetric_grasp_euler(e)[2] - (-2.6401 + np.pi)) < 1e-6
    env = TgmEnv("stack_cups", image_size=32)
    env.reset_state_only(500001)
    w = env.world
    a = Action((-0.0342, 0.0257, 0.2876), e, True, False)
    assert not w.reachable(a.position, a.quaternion)
    r = w.execute(a)
    assert not r.ik_failed and r.reached
    p, q = w.robot.grasp_pose()
    assert np.linalg.norm(p - a.position) < 0.01
    assert min(quat_angle(q, a.quaternion), quat_angle(q, euler_to_quat(symmetric_grasp_euler(e)))) < 0.05
    assert w.execute(Action((0.2, 0.6, 0.1), (np.pi, 0, 0), True, False)).ik_failed


def test_counterfactual_instructions_name_the_other_objects_and_variations():
    """The probe of whether a policy reads its instruction: the colour word of each other (not held, uniquely
    coloured) object, and every other variation's instruction, each predicted on the same observation."""
    import torch

    from tgm.config import ModelConfig
    from tgm.evaluate.keyframes import (colour_counterfactuals, counterfactual_summary, predict_samples,
                                        validation_keyframes, with_embeddings)
    from tgm.model.policy import TGMPolicyNet

    torch.manual_seed(0)

    class Tiny:   # what the probe needs of a CheckpointPolicy: the network and instruction features
        net = TGMPolicyNet(ModelConfig(widths=[8, 16, 32], render={"image_size": 16, "stage2_image_size": 16},
                                       text_dim=8, text_tokens=0))

        @staticmethod
        def embed(text):
            return np.random.default_rng(abs(hash(text)) % 2 ** 32).standard_normal((1, 8)).astype(np.float32)

    samples = with_embeddings(validation_keyframes(["stack_cups", "open_drawer"], 1, {"image_size": 32}, 512),
                              Tiny.embed)
    assert samples and all(s["objects"] for s in samples if s["task"] == "stack_cups")
    rows = colour_counterfactuals(Tiny, samples, predict_samples(Tiny.net, samples))
    for i, s in enumerate(samples):
        mine = [r for r in rows if r["sample"] == i]
        if s["task"] == "open_drawer":     # the two other drawers' instructions, no object
            assert len(mine) == 2 and all(r["object"] is None for r in mine)
            continue
        named = next(o["color"] for o in s["objects"] if o["named"])
        want = {o["name"] for o in s["objects"] if not (o["named"] or o["held"]) and o["color"] != named
                and sum(p["color"] == o["color"] for p in s["objects"]) == 1}
        assert {r["object"] for r in mine} == want
        for r in mine:
            color = next(o["color"] for o in s["objects"] if o["name"] == r["object"])
            assert f" {color} " in f" {r['instruction']} " and named not in r["instruction"].split()
            assert r["moved_cm"] >= 0 and "to_object_cm" in r
    assert any(r["object"] for r in rows)
    summary = counterfactual_summary(rows)
    assert sum(c.get("variation", {}).get("pairs", 0) for k, c in summary.items() if k.startswith("open_drawer")) == \
        sum(r["object"] is None for r in rows)


def test_the_failure_analysis_reads_gzipped_records_as_plain_ones(tmp_path, capsys):
    """``tgm_reports.failures --records R.jsonl.gz``: the committed records of docs/results/records are gzipped."""
    import gzip
    import json

    from tgm_reports.failures import main

    recs = [{"task": "stack_cups", "seed": 1, "success": True, "failure_cause": None, "actions": []},
            {"task": "stack_cups", "seed": 2, "success": False, "failure_cause": "timeout", "failed_at": 24,
             "actions": []}]
    text = "".join(json.dumps(r) + "\n" for r in recs)
    (tmp_path / "e.jsonl").write_text(text)
    (tmp_path / "e.jsonl.gz").write_bytes(gzip.compress(text.encode()))
    out = []
    for name in ("e.jsonl", "e.jsonl.gz"):
        main(["--records", str(tmp_path / name), "--variant", "v", "--json"])
        out.append(json.loads(capsys.readouterr().out))
    assert out[0] == out[1] and out[0]["v"]["stack_cups"]["success"] == 1
