"""The layering of .importlinter holds: no module imports from a layer above its own."""

import subprocess
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent


def test_layers_contract_is_kept():
    lint = Path(sys.executable).with_name("lint-imports")
    out = subprocess.run([str(lint), "--config", str(ROOT / ".importlinter"), "--no-cache"], cwd=ROOT,
                         capture_output=True, text=True, timeout=300)
    assert out.returncode == 0, out.stdout[-3000:] + out.stderr[-2000:]
    assert "2 kept, 0 broken" in out.stdout
    config = (ROOT / ".importlinter").read_text()
    assert "ignore_imports" not in config and "unmatched_ignore" not in config     # no exception is kept
    for root in ("tgm", "tgm_flows", "tgm_reports"):                                  # every root package is covered
        assert f"    {root}\n" in config, root


def test_core_imports_nothing_of_the_project():
    import ast

    for f in (ROOT / "tgm" / "core").rglob("*.py"):
        for node in ast.walk(ast.parse(f.read_text())):
            if isinstance(node, ast.ImportFrom) and node.module:
                assert not node.module.startswith("tgm.") or node.module.startswith("tgm.core"), (f, node.module)


def test_each_shared_definition_has_one_home():
    import re

    homes = {"SCENE_BOUNDS": r"^SCENE_BOUNDS\s*=", "wrap_angle": r"^def wrap_angle\b", "yaw_of": r"^def yaw_of\b",
             "Action": r"^class Action\b", "Episode": r"^class Episode\b"}
    for name, pattern in homes.items():
        found = [f for f in (ROOT / "tgm").rglob("*.py") if re.search(pattern, f.read_text(), re.M)]
        assert len(found) == 1, (name, found)


MAX_FILE_LINES, MAX_FUNCTION_LINES = 500, 80


def oversized_units() -> set[str]:
    """Files over ``MAX_FILE_LINES`` lines and functions over ``MAX_FUNCTION_LINES`` lines in flows/ and tgm/."""
    import ast

    found = set()
    for root in ("tgm", "flows"):
        for f in sorted((ROOT / root).rglob("*.py")):
            rel, text = f.relative_to(ROOT).as_posix(), f.read_text()
            if len(text.splitlines()) > MAX_FILE_LINES:
                found.add(rel)
            for node in ast.walk(ast.parse(text)):
                if isinstance(node, (ast.FunctionDef, ast.AsyncFunctionDef)) and \
                        node.end_lineno - node.lineno + 1 > MAX_FUNCTION_LINES:
                    found.add(f"{rel}:{node.name}")
    return found


def test_no_file_over_500_lines_and_no_function_over_80_lines():
    assert oversized_units() == set()
