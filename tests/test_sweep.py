"""A sweep's specification (``StudySpec.sweep``): one validated study per value, every point in one experiment,
its x and tags, and no credential in the points' flow parameters. The sweep run itself: tests/test_flows.py."""

from __future__ import annotations

import pytest

from tgm_flows.spec import AblationParameterError, StudySpec


def test_a_sweep_plans_one_study_per_value_with_its_override_and_tags():
    spec = StudySpec.of(preset="tests", variants=["full", "baseline"], sweep="train.steps=6,3,12")
    assert spec.experiment_name == "tgm-tests-sweep"
    assert [p.sweep_value for p in spec.points] == ["6", "3", "12"]          # the order given
    for p in spec.points:
        assert p.points == [] and p.experiment_name == "tgm-tests-sweep"
        assert {c.train.steps for c in p.configs.values()} == {int(p.sweep_value)}
        tags = p.sweep_tags()
        batch = p.configs["full"].train.batch_size
        assert tags == {"sweep.key": "train.steps", "sweep.value": p.sweep_value,
                        "sweep.x": str(int(p.sweep_value) * batch), "sweep.x_label": "training samples (steps x batch)"}
    demos = StudySpec.of(preset="tests", sweep="demos.episodes_per_task=1,2").points[1]
    assert demos.sweep_tags()["sweep.x"] == "2.0" and demos.sweep_tags()["sweep.x_label"] == "demos per task"
    assert spec.sweep_tags() == {} and StudySpec.of(preset="tests").points == []


@pytest.mark.parametrize("sweep, msg", [
    ("train.steps", "two values or more"), ("train.steps=4", "two values or more"), ("steps=1,2", "section.key"),
    ("train.steps=a,b", "must be numbers"), ("train.steps=2,2.0", "repeats a value"),
    ("train.stepz=1,2", "stepz"), ("replay.clean=0,1", "not a number of the config")])
def test_a_bad_sweep_is_refused_before_any_work(sweep, msg):
    with pytest.raises(AblationParameterError, match=msg):
        StudySpec.of(preset="tests", sweep=sweep)


def test_a_sweep_key_set_twice_or_a_stray_point_is_refused():
    with pytest.raises(AblationParameterError, match="both set train.steps"):
        StudySpec.of(preset="tests", sweep="train.steps=1,2", overrides=["train.steps=5"])
    with pytest.raises(AblationParameterError, match="not a point"):
        StudySpec.of(preset="tests", sweep="train.steps=1,2", sweep_value="3", overrides=["train.steps=3"])
    bad = StudySpec.of(preset="tests", variants=["full", "baseline"], sweep="train.steps=1,2").points[0]
    with pytest.raises(AblationParameterError, match="differs between the variants"):
        StudySpec.of(bad.model_dump(), variant_overrides={"baseline": ["train.steps=9"]})


def test_the_points_of_a_hidden_sweep_hold_references_not_secrets():
    uri = "http://user:s3cret@127.0.0.1:5999"
    spec = StudySpec.of(preset="tests", sweep="train.steps=1,2", tracking_uri=uri)
    hidden = spec.hidden()
    for p in hidden.points:
        assert "s3cret" not in p.hidden().model_dump_json() and p.uri() == uri
