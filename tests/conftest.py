"""Session-wide test fixtures."""

from __future__ import annotations

import pytest


@pytest.fixture(scope="session", autouse=True)
def _shared_prefect_server():
    """Stops this worker's shared Prefect server (tests/cli_helpers.py) at the session's end, if a test started it;
    nothing is started here, so a worker that runs no CLI study never pays for one."""
    yield
    from cli_helpers import stop_shared_prefect

    stop_shared_prefect()
