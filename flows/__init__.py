"""Prefect flows: thin orchestration over the stage functions in ``tgm/`` (caching, retries, fan-out, lineage)."""
