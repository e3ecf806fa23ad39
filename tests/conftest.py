"""Longest test files first: under ``--dist loadfile`` a file runs whole on one worker, and a long file that
starts last sets the suite's wall (test_reliability, alphabetically late, ran alone for its last ~10 minutes;
measured in docs/decisions.md, "Tests run on pytest-xdist")."""

from __future__ import annotations

LONGEST_FIRST = ("test_reliability.py", "test_flows.py", "test_learning.py", "test_mlflow_server.py",
                 "test_deploy.py", "test_train.py", "test_reports.py", "test_evaluate.py", "test_distributed.py")


def pytest_collection_modifyitems(session, config, items):
    rank = {name: i for i, name in enumerate(LONGEST_FIRST)}
    items.sort(key=lambda item: rank.get(item.path.name, len(rank)))   # stable: the rest keep their order
