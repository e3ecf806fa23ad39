"""Two runs of the test suite side by side, from their JUnit XML files (``pytest --junitxml``): tests in each,
the summed test seconds, the same over the tests both runs have, and the test files whose common tests changed
most. Prints ONE JSON line.

    python benchmarks/junit_compare.py OLD.xml NEW.xml [--wall-old S --wall-new S]
"""

from __future__ import annotations

import argparse
import json
import xml.etree.ElementTree as ET


def test_seconds(path: str) -> dict[tuple[str, str], float]:
    """{(classname, name): seconds} of every test case in a JUnit XML file."""
    return {(tc.get("classname"), tc.get("name")): float(tc.get("time") or 0)
            for tc in ET.parse(path).getroot().iter("testcase")}


def compare(old: dict, new: dict, top: int = 8) -> dict:
    common = set(old) & set(new)
    by_file: dict[str, list[float]] = {}
    for k in common:
        f = by_file.setdefault(k[0].rsplit(".", 1)[0] if k[0].count(".") > 1 else k[0], [0.0, 0.0])  # module
        f[0] += old[k]
        f[1] += new[k]
    return {"old_tests": len(old), "new_tests": len(new), "common_tests": len(common),
            "old_sum_s": round(sum(old.values()), 1), "new_sum_s": round(sum(new.values()), 1),
            "common_old_s": round(sum(old[k] for k in common), 1),
            "common_new_s": round(sum(new[k] for k in common), 1),
            "only_new_s": round(sum(v for k, v in new.items() if k not in old), 1),
            "largest_changes_s": [[f, round(n - o, 1)] for f, (o, n) in
                                  sorted(by_file.items(), key=lambda kv: kv[1][0] - kv[1][1])[:top]]}


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("old")
    ap.add_argument("new")
    ap.add_argument("--wall-old", type=float, default=None, help="the old run's wall seconds, to print beside")
    ap.add_argument("--wall-new", type=float, default=None)
    a = ap.parse_args(argv)
    out = {"benchmark": "junit_compare", **compare(test_seconds(a.old), test_seconds(a.new))}
    if a.wall_old and a.wall_new:
        out.update(wall_old_s=a.wall_old, wall_new_s=a.wall_new, wall_ratio=round(a.wall_new / a.wall_old, 3))
    print(json.dumps(out))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
