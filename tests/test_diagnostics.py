import json

import numpy as np

from tgm.train.diagnostics import (
    HEALTHY,
    INSUFFICIENT,
    SCENARIO_A,
    SCENARIO_B,
    SCENARIO_C,
    DiagnosticsConfig,
    curve_stats,
    diagnose,
    diagnosis_table,
)

RNG = np.random.default_rng(0)


def noisy(v, s=0.03):
    return np.clip(np.asarray(v, float) + RNG.normal(0, s, len(v)), 0, 1).tolist()


# Scenario A: pick-and-place reaches 100% then declines and stabilises at 60-70% (paper, "training degradation")
DEGRADE = noisy(np.concatenate([np.linspace(0.2, 1.0, 6), [1.0, 1.0], np.linspace(1.0, 0.65, 5), [0.65] * 7]))
# a task that is learned and stays learned
HEALTHY_CURVE = noisy(np.concatenate([np.linspace(0.1, 0.95, 8), [0.95] * 12]))
# noisy but not declining (a dip that recovers)
DIP = noisy(np.concatenate([np.linspace(0.1, 0.9, 6), [0.6, 0.55, 0.7], [0.9] * 11]))


def test_scenario_a_persistent_decline():
    r = diagnose({"pick_and_place": DEGRADE})["pick_and_place"]
    assert r.scenario == SCENARIO_A
    ev = r.evidence["train"]
    assert ev["peak"] > 0.9 and ev["final"] < 0.75 and ev["decline"] >= 0.2
    assert "clean" in r.remedy


def test_scenario_b_variations_at_zero():
    variations = {0: HEALTHY_CURVE, 1: HEALTHY_CURVE, 2: [0.0] * 20, 3: noisy([0.9] * 20)}
    overall = np.mean([np.asarray(v) for v in variations.values()], axis=0)
    r = diagnose({"empty_dishwasher": overall}, {"empty_dishwasher": variations})["empty_dishwasher"]
    assert r.scenario == SCENARIO_B
    assert r.evidence["variations_at_zero"] == ["2"]
    assert r.evidence["variations_final"]["2"] == 0.0


def test_all_variations_at_zero_is_not_b():
    # training deadlock of every variation is not "steady overall with some at zero"
    r = diagnose({"wipe_desk": [0.0] * 20}, {"wipe_desk": {0: [0.0] * 20, 1: [0.0] * 20}})["wipe_desk"]
    assert r.scenario != SCENARIO_B


def test_scenario_c_generalisation_gap():
    r = diagnose({"stack_cups": HEALTHY_CURVE}, test_success={"stack_cups": 0.4})["stack_cups"]
    assert r.scenario == SCENARIO_C
    assert r.evidence["gap"] > 0.4 and r.evidence["test"] == 0.4


def test_healthy_and_precedence_and_table():
    res = diagnose({"ok": HEALTHY_CURVE, "dip": DIP, "a": DEGRADE, "short": [0.5, 0.6]},
                   test_success={"ok": 0.9, "dip": 0.85, "a": 0.1})
    assert res["ok"].scenario == HEALTHY
    assert res["dip"].scenario == HEALTHY            # a recovered dip is not a persistent decline
    assert res["a"].scenario == SCENARIO_A           # A takes precedence over a test gap
    assert res["short"].scenario == INSUFFICIENT
    rows = diagnosis_table(res)
    assert {r["task"] for r in rows} == {"ok", "dip", "a", "short"}
    json.dumps([d.to_dict() for d in res.values()])
    json.dumps(rows)


def test_steps_values_curves_and_thresholds():
    steps = [0, 100, 200, 300, 400, 500]
    vals = [0.2, 0.9, 1.0, 0.7, 0.6, 0.6]
    assert diagnose({"t": (steps, vals)})["t"].scenario == SCENARIO_A
    assert diagnose({"t": dict(zip(steps, vals))})["t"].scenario == SCENARIO_A
    lenient = DiagnosticsConfig(decline=0.6)
    assert diagnose({"t": (steps, vals)}, cfg=lenient)["t"].scenario == HEALTHY
    st = curve_stats((steps, vals), DiagnosticsConfig(smooth=1))
    assert st["peak"] == 1.0 and st["peak_step"] == 200


def test_scenario_c_fires_from_validation_curves_with_three_checks():
    # three checks (the least a preset runs): training seeds learned, validation seeds well below
    r = diagnose({"stack_cups": [0.5, 1.0, 1.0]}, validation_curves={"stack_cups": [0.0, 0.0, 0.0]})["stack_cups"]
    assert r.scenario == SCENARIO_C and r.evidence["held_out"] == "val" and r.evidence["gap"] == 1.0
    assert r.evidence["validation"]["points"] == 3
    same = diagnose({"stack_cups": [0.5, 1.0, 1.0]}, validation_curves={"stack_cups": [0.5, 1.0, 1.0]})
    assert same["stack_cups"].scenario == HEALTHY
    given = diagnose({"t": [0.5, 1.0, 1.0]}, test_success={"t": 0.9}, validation_curves={"t": [0.0] * 3})["t"]
    assert given.scenario == HEALTHY and given.evidence["test"] == 0.9       # an explicit held-out rate wins


def test_the_training_manifest_diagnosis_reads_validation_success():
    from tgm.train.diagnostics import diagnosis_rows
    from tgm.train.closed_loop import _diagnosis

    def check(step, train, val):
        return {"step": step, "success": {"tasks": {"meat_off_grill": train}, "variations": {},
                                          "val": {"tasks": {"meat_off_grill": val}, "variations": {}}}}

    curve = [check(800, 1.0, 0.0), check(1600, 1.0, 0.0), check(2400, 1.0, 0.0)]
    d = _diagnosis(curve)
    assert d["meat_off_grill"]["scenario"] == SCENARIO_C
    rows = diagnosis_rows(d)
    assert rows == diagnosis_rows(diagnose({"meat_off_grill": [1.0] * 3},
                                           validation_curves={"meat_off_grill": [0.0] * 3}))
    assert rows[0]["scenario"] == "C" and rows[0]["held_out"] == 0.0 and rows[0]["held_out_split"] == "val"
    json.dumps(rows)
    # a check on validation seeds only: its curve is diagnosed, no gap to a held-out success
    only_val = [{"step": s, "success": {"tasks": {}, "val": {"tasks": {"t": 1.0}}}} for s in (1, 2, 3)]
    assert _diagnosis(only_val)["t"]["scenario"] == HEALTHY


def test_every_preset_runs_enough_success_checks_for_a_diagnosis():
    from tgm.config import PRESETS, load_config

    for preset in set(PRESETS) - {"tests"}:   # tests: the integration tests' 4 steps, no closed-loop check
        tc = load_config(preset, "full").train
        assert tc.success_check_every > 0, preset
        assert tc.steps // tc.success_check_every >= DiagnosticsConfig().min_points, preset


def test_the_checks_training_episodes_are_the_demos_seeds_with_their_own_variation():
    """Another naming of a seed's scene (demos.name_each) carries another variation: the check runs the seed as
    the environment builds it, so the seed keeps its own."""
    from tgm.sim.env import seed_variation
    from tgm.train.closed_loop import training_episodes

    samples = [{"task": "stack_cups", "episode": "stack_cups_seed0000003_named1.npz", "variation": 9},
               {"task": "stack_cups", "episode": "stack_cups_seed0000003.npz", "variation": 48},
               {"task": "stack_cups", "episode": "stack_cups_seed0000003_named2.npz", "variation": 7},
               {"task": "stack_cups", "episode": "stack_cups_seed0000001_named1.npz", "variation": 5}]
    want = [{"seed": s, "variation": seed_variation("stack_cups", s)} for s in (1, 3)]
    assert training_episodes(samples) == {"stack_cups": want} and want[1]["variation"] not in (9, 7)
