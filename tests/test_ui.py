"""The light MLflow UI on a study's store: it answers, serves the study's runs, and (with Debian's chromium
installed) a real headless browser renders the variants' run names on the study page."""

from __future__ import annotations

import json
import shutil
import subprocess
import urllib.request

import pytest
from mlflow_helpers import fresh_store, template_db

from tgm.track import Tracker, start_ui, stop_ui

pytestmark = pytest.mark.integration
EXP = "ui-study"
VARIANTS = ("full", "wo_ctm", "baseline")


@pytest.fixture(scope="module")
def ui(tmp_path_factory):
    base = tmp_path_factory.mktemp("ui")
    uri = fresh_store(template_db(tmp_path_factory), base / "store")
    t = Tracker(uri, EXP)
    parent = t.start_parent("ablation-ui")
    for v in VARIANTS:
        rid = t.start_child(parent, "train", f"train/{v}", tags={"variant": v})
        t.log_metrics(rid, {"wall_time_s": 1.0})
        t.end(rid)
    t.end(parent)
    proc, url = start_ui(uri, port=None, experiment=EXP, parent_run_id="latest", log_file=base / "ui.log")
    try:
        yield t, url, base, parent
    finally:
        stop_ui(proc)
        assert proc.poll() is not None


def test_ui_serves_the_study(ui):
    t, url, _, parent = ui
    assert url.startswith("http://127.0.0.1:") and url.endswith(f"/#/experiments/{t.experiment_id}/runs/{parent}")
    base = url.split("/#/")[0]
    body = json.dumps({"experiment_ids": [t.experiment_id], "max_results": 100}).encode()
    req = urllib.request.Request(f"{base}/ajax-api/2.0/mlflow/runs/search", data=body,
                                 headers={"Content-Type": "application/json"})
    with urllib.request.urlopen(req, timeout=30) as r:
        runs = json.load(r)["runs"]
    names = {r["info"]["run_name"] for r in runs}
    assert {f"train/{v}" for v in VARIANTS} | {"ablation-ui"} <= names


def _chromium() -> str | None:
    return shutil.which("chromium") or shutil.which("chromium-browser") or shutil.which("google-chrome")


@pytest.mark.skipif(_chromium() is None, reason="no chromium (Debian: apt-get install -y chromium)")
def test_headless_browser_sees_run_names(ui):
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

    # the study's page lists every variant's run by name
    wanted = [f"train/{v}" for v in VARIANTS]
    dom = render(url, wanted)
    missing = [w for w in wanted if w not in dom]
    assert not missing, f"run names {missing} not in the rendered study page ({len(dom)} chars of DOM)"
    # the experiment's runs table shows the study run
    runs_table = url.rsplit("/", 1)[0]
    assert runs_table.endswith("/runs")
    assert "ablation-ui" in render(runs_table, ["ablation-ui"])
