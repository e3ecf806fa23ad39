"""The built wheel is self-contained: installed outside the repository it has the presets and variants, names
itself tgm-vla, and keeps its state under the user data folder (or TGM_HOME), never in the install tree."""

from __future__ import annotations

import json
import os
import shutil
import subprocess
import sys
import zipfile
from pathlib import Path

import pytest

pytestmark = pytest.mark.integration
ROOT = Path(__file__).resolve().parent.parent


@pytest.fixture(scope="module")
def wheel(tmp_path_factory):
    out = tmp_path_factory.mktemp("dist")
    src = tmp_path_factory.mktemp("src") / "tgm-src"
    # build from a copy of the tracked files (no .venv, no .tgm state, no egg-info of the editable install)
    files = subprocess.run(["git", "ls-files"], cwd=ROOT, capture_output=True, text=True, check=True).stdout.split()
    for f in files:
        if (ROOT / f).is_file():
            (src / f).parent.mkdir(parents=True, exist_ok=True)
            shutil.copy2(ROOT / f, src / f)
    subprocess.run([sys.executable, "-m", "pip", "wheel", "-q", "--no-deps", "--no-build-isolation", "-w", str(out),
                    str(src)], check=True, capture_output=True, text=True, timeout=600)
    (whl,) = out.glob("tgm_vla-*.whl")
    return whl


def test_the_wheel_ships_presets_and_variants(wheel):
    names = set(zipfile.ZipFile(wheel).namelist())
    assert {"tgm_ablations/presets/smoke.yaml", "tgm_ablations/presets/quick.yaml",
            "tgm_ablations/variants/full.yaml", "tgm_ablations/variants/wo_ctm.yaml",
            "tgm_flows/ablation.py", "tgm_reports/compile.py"} <= names
    for folder, name in (("tgm", "tgm"), ("flows", "tgm_flows"), ("reports", "tgm_reports")):
        for f in (ROOT / folder).rglob("*.py"):         # pyproject lists the packages: none may be left out
            assert f"{name}/{f.relative_to(ROOT / folder).as_posix()}" in names, f
    meta = next(n for n in names if n.endswith(".dist-info/METADATA"))
    text = zipfile.ZipFile(wheel).read(meta).decode()
    assert "Name: tgm-vla" in text and "Requires-Dist: psutil" in text and "Requires-Dist: gymnasium" in text
    assert "Provides-Extra: ray" not in text


def test_installed_outside_the_repository_it_loads_presets_and_keeps_state_in_the_user_data_folder(wheel, tmp_path):
    target = tmp_path / "site"
    subprocess.run([sys.executable, "-m", "pip", "install", "-q", "--no-deps", "--target", str(target), str(wheel)],
                   check=True, capture_output=True, text=True, timeout=600)
    env = {k: v for k, v in os.environ.items() if k not in ("TGM_HOME", "XDG_DATA_HOME")}
    env.update(PYTHONPATH=str(target), XDG_DATA_HOME=str(tmp_path / "data"))
    code = ("import json, tgm; from tgm.config import load_config; from tgm.core.io import state_dir; "
            "c = load_config('smoke', 'wo_ctm'); "
            "print(json.dumps({'file': tgm.__file__, 'state': str(state_dir()), 'tasks': c.demos.tasks}))")
    r = subprocess.run([sys.executable, "-c", code], cwd=tmp_path, env=env, capture_output=True, text=True,
                       timeout=300)
    assert r.returncode == 0, r.stderr[-3000:]
    out = json.loads(r.stdout.strip().splitlines()[-1])
    assert out["file"].startswith(str(target))               # the installed copy, not the checkout
    assert out["state"] == str((tmp_path / "data" / "tgm").resolve()) and out["tasks"]
    env["TGM_HOME"] = str(tmp_path / "home")
    r = subprocess.run([sys.executable, "-c", code], cwd=tmp_path, env=env, capture_output=True, text=True,
                       timeout=300)
    assert json.loads(r.stdout.strip().splitlines()[-1])["state"] == str((tmp_path / "home" / ".tgm").resolve())
