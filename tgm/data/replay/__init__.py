"""Replay store: a replay folder built from a demo store (``build``), its format (``format``), the samples'
observations (``observations``), reading it back (``reader``) and comparing two (``compare``)."""
