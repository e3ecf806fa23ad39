"""The light MLflow UI on a study's store: it answers, serves the study's runs, and (with Debian's chromium
installed) a real headless browser renders, at the URL ``start_ui`` prints, each variant's train run with its
headline success, and the study's page lists its stage runs."""

from __future__ import annotations

import json
import shutil
import re
import subprocess
import time
import urllib.request
from html.parser import HTMLParser

import pytest
from mlflow_helpers import fresh_store, template_db

from tgm.evaluate.records import RecordLog
from tgm.track import Tracker, start_ui, stop_ui
from tgm.track import contract as c
from tgm.track.mlflow_store import EXPERIMENT_KIND, EXPERIMENT_KIND_TAG
from tgm.track.stages import log_evaluate, log_train
from tgm.track.ui import VIEW_PARAM, VIEW_TAG_PREFIX, study_url

pytestmark = pytest.mark.integration
EXP = "ui-study"
TASKS = ("close_jar", "open_drawer")
EPISODES = 15
# successful episodes per task (of EPISODES): RLBench test, and COLOSSEUM (mo_color) for full only
WINS = {"full": (14, 12), "wo_ctm": (9, 7), "baseline": (5, 3)}
COLOSSEUM_WINS = (4, 2)


def _evaluation(folder, suite: str, setting: str, wins) -> str:
    """An evaluation folder as the evaluator writes it: one ``episodes.jsonl`` record per episode."""
    folder.mkdir(parents=True)
    log = RecordLog(folder / "episodes.jsonl")
    for task, w in zip(TASKS, wins):
        for e in range(EPISODES):
            log.append({"suite": suite, "task": task, "setting": setting, "repeat": 0, "episode": e,
                        "seed": 1000 + e, "split": c.TEST_SPLIT, "success": e < w})
    return folder


TRAIN_S = 270.0   # each training stage's interval: 4.5 minutes, an hour before the runs are logged


def _train_manifest(variant: str) -> dict:
    ended = time.time() - 3600
    return {"variant": variant, "replay_strategy": "conventional" if variant == "baseline" else "optimized",
            "device": "cpu", "steps": 100, "wall_time_s": 60.0, "samples_per_s": 40.0, "parameters": 812_345,
            "history": [{"step": s, "loss": 1.0 / (1 + s)} for s in range(0, 101, 50)], "success_curve": [],
            "stage_interval": [ended - TRAIN_S, ended]}


@pytest.fixture(scope="module")
def ui(tmp_path_factory):
    """A study logged as the ablation flow logs it: per variant a train run, its RLBench test evaluation
    (whose success_avg ``log_evaluate`` also puts on the train run), full's COLOSSEUM one, the study's
    success_avg/<variant>; then the real MLflow UI on it."""
    base = tmp_path_factory.mktemp("ui")
    uri = fresh_store(template_db(tmp_path_factory), base / "store")
    t = Tracker(uri, EXP)
    parent = t.start_parent(c.study_run_name("ui"))
    success = {}
    for v, wins in WINS.items():
        train = log_train(t, parent, _train_manifest(v), {"train": {"steps": 100}}, f"tk-{v}", "rk", register=False)
        res = log_evaluate(t, parent, _evaluation(base / f"eval-{v}", "rlbench", c.NO_PERTURBATION, wins), v,
                           "rlbench", f"ek-{v}", train)
        success[v] = res["success_avg"]
        if v == "full":   # not the headline suite: must not replace the train run's success
            log_evaluate(t, parent, _evaluation(base / "eval-full-col", "colosseum", "mo_color", COLOSSEUM_WINS),
                         v, "colosseum", "ek-full-col", train)
    t.log_metrics(parent, {c.study_success_metric(v): s for v, s in success.items()})
    t.end(parent)
    proc, url = start_ui(uri, port=None, experiment=EXP, parent_run_id="latest", log_file=base / "ui.log")
    try:
        yield t, url, base, parent
    finally:
        stop_ui(proc)
        assert proc.poll() is not None


def _train_runs(t: Tracker, parent: str) -> dict:
    return {r.data.tags["variant"]: r for r in t.find_runs(filter="tags.stage = 'train'", parent_id=parent)}


def test_ui_serves_the_study(ui):
    t, url, _, parent = ui
    key = f"tgm-{parent}"
    assert url.startswith("http://127.0.0.1:") and url.endswith(
        f"/#/experiments/{t.experiment_id}/runs?{VIEW_PARAM}={key}")
    tags = t.client.get_experiment(t.experiment_id).tags   # made as a model-training experiment: the UI opens its runs
    assert tags[EXPERIMENT_KIND_TAG] == EXPERIMENT_KIND == "custom_model_development"
    view = json.loads(tags[VIEW_TAG_PREFIX + key])
    assert view["name"] == "ablation/ui: success by variant" and f"metrics.`{c.SUCCESS_AVG}`" in view["state"]
    base = url.split("/#/")[0]
    body = json.dumps({"experiment_ids": [t.experiment_id], "max_results": 100}).encode()
    req = urllib.request.Request(f"{base}/ajax-api/2.0/mlflow/runs/search", data=body,
                                 headers={"Content-Type": "application/json"})
    with urllib.request.urlopen(req, timeout=30) as r:
        runs = json.load(r)["runs"]
    names = {r["info"]["run_name"] for r in runs}
    assert {c.train_run_name(v) for v in WINS} | {"ablation/ui"} <= names
    # every variant's train run carries its RLBench evaluation's success (not COLOSSEUM's), as do the study run
    evals = {r.data.tags["variant"]: r for r in t.find_runs(filter="tags.suite = 'rlbench'", parent_id=parent)}
    study = t.client.get_run(parent).data.metrics
    for v, train in _train_runs(t, parent).items():
        s = train.data.metrics[c.SUCCESS_AVG]
        assert s == evals[v].data.metrics[c.SUCCESS_AVG] == study[c.study_success_metric(v)]
        assert s == pytest.approx(100 * sum(WINS[v]) / (len(TASKS) * EPISODES))
        # the run's start and end are the training stage's (its manifest's interval)
        assert train.info.end_time - train.info.start_time == pytest.approx(TRAIN_S * 1000, abs=2)


def _chromium() -> str | None:
    return shutil.which("chromium") or shutil.which("chromium-browser") or shutil.which("google-chrome")


class _Rows(HTMLParser):
    """The text of each ag-grid row of a dumped runs table, by ``row-id`` (the run id): the pinned run-name
    column and the other columns are separate row elements with the same id."""

    VOID = {"area", "base", "br", "col", "embed", "hr", "img", "input", "link", "meta", "source", "track", "wbr"}

    def __init__(self):
        super().__init__()
        self.rows: dict[str, list[str]] = {}
        self._stack: list[str | None] = []

    def handle_starttag(self, tag, attrs):
        if tag in self.VOID:               # no end tag follows
            return
        row = dict(attrs).get("row-id")
        self._stack.append(row or (self._stack[-1] if self._stack else None))

    def handle_endtag(self, tag):
        if self._stack:
            self._stack.pop()

    def handle_data(self, data):
        if self._stack and self._stack[-1] and data.strip():
            self.rows.setdefault(self._stack[-1], []).append(data.strip())


def _text(dom: str) -> str:
    """The visible text of a dumped page, without its scripts and styles."""
    class Text(HTMLParser):
        parts: list[str] = []
        skip = 0

        def handle_starttag(self, tag, attrs):
            self.skip += tag in ("script", "style")

        def handle_endtag(self, tag):
            self.skip -= tag in ("script", "style") and self.skip > 0

        def handle_data(self, data):
            if not self.skip:
                self.parts.append(data)

    parser = Text()
    parser.parts = []
    parser.feed(dom)
    return " ".join(parser.parts)


def _shown(value: float) -> str:
    """A metric as MLflow's runs table shows it: JavaScript's shortest round-trip form (Python's repr, no '.0')."""
    text = repr(float(value))
    return text[:-2] if text.endswith(".0") else text


@pytest.mark.skipif(_chromium() is None, reason="no chromium (Debian: apt-get install -y chromium)")
def test_headless_browser_sees_each_variant_and_its_success(ui):
    t, url, base, parent = ui

    def render(page: str, wanted: list[str]) -> str:
        cmd = [_chromium(), "--headless", "--no-sandbox", "--disable-gpu", "--disable-dev-shm-usage",
               "--disable-background-networking", "--disable-component-update", "--disable-sync",
               "--no-first-run", f"--user-data-dir={base / 'chromium-profile'}", "--window-size=1600,1200",
               "--virtual-time-budget=20000", "--dump-dom", page]
        dom = ""
        for _ in range(3):                  # the JS app may need another try on a cold, slow machine
            dom = subprocess.run(cmd, capture_output=True, text=True, timeout=180).stdout
            if all(w in dom for w in wanted):
                break
        return dom

    # the printed URL: the runs table's saved view, one row per variant with its run name and success
    train = _train_runs(t, parent)
    shown = {v: (c.train_run_name(v), _shown(r.data.metrics[c.SUCCESS_AVG])) for v, r in train.items()}
    dom = render(url, [w for pair in shown.values() for w in pair])
    assert "success by variant" in dom and f"metrics.`{c.SUCCESS_AVG}`" in dom   # the view, its success column
    parser = _Rows()
    parser.feed(dom)
    for v, (name, value) in shown.items():
        row = parser.rows.get(train[v].info.run_id, [])
        assert name in row and value in row, f"{v}: {name} / {value} not in its row {row} ({len(dom)} chars)"
    assert not any("evaluate/" in w for row in parser.rows.values() for w in row)   # train runs only
    # a train run's page shows the training's own duration (its manifest's interval), not the moment of logging
    run = train["full"]
    dom = render(f"{url.split('/#/')[0]}/#/experiments/{t.experiment_id}/runs/{run.info.run_id}", ["Duration"])
    text = " ".join(_text(dom).split())
    found = re.search(r"Duration\s*([0-9.]+)\s*(ms|s|min|h)\b", text)
    assert found, f"no duration on the run's page ({len(dom)} chars of DOM): {text[:1500]}"
    seconds = float(found[1]) * {"ms": 1e-3, "s": 1.0, "min": 60.0, "h": 3600.0}[found[2]]
    assert abs(seconds - TRAIN_S) <= 0.1 * TRAIN_S, (found[0], TRAIN_S)
    # the study's page lists every stage run by name
    wanted = [c.train_run_name(v) for v in WINS] + [c.evaluate_run_name(v, "rlbench", "none") for v in WINS]
    dom = render(study_url(url.split("/#/")[0], t.experiment_id, parent), wanted)
    missing = [w for w in wanted if w not in dom]
    assert not missing, f"run names {missing} not in the rendered study page ({len(dom)} chars of DOM)"
