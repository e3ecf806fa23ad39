"""The episode record log of an evaluation: ``episodes.jsonl``, one complete JSON record per line."""

from __future__ import annotations

import json
import os
from pathlib import Path

from tgm.evaluate.plan import EvaluationError


class RecordLog:
    """Append-only JSON lines; every line is one complete record (flushed and fsynced per episode)."""

    def __init__(self, path: str | Path):
        self.path = Path(path)

    def load(self, repair: bool = True) -> list[dict]:
        """Complete records in the file. An incomplete last line (an interrupted write) is dropped from the
        file when ``repair`` (so appends start on a fresh line)."""
        if not self.path.exists():
            return []
        data = self.path.read_bytes()
        records, good_end = [], 0
        pos = 0
        while pos < len(data):
            nl = data.find(b"\n", pos)
            if nl < 0:
                break          # no newline: an interrupted write
            line = data[pos:nl].strip()
            if line:
                try:
                    records.append(json.loads(line))
                except json.JSONDecodeError:
                    if data.find(b"\n", nl + 1) >= 0:
                        raise EvaluationError(f"{self.path}: corrupt line at byte {pos} (not the last line)")
                    break
            pos = nl + 1
            good_end = pos
        if repair and good_end < len(data):
            with open(self.path, "r+b") as f:
                f.truncate(good_end)
        return records

    def append(self, record: dict) -> None:
        from tgm.core.io import _json_default

        line = json.dumps(record, sort_keys=True, default=_json_default) + "\n"
        with open(self.path, "a", encoding="utf-8") as f:
            f.write(line)
            f.flush()
            os.fsync(f.fileno())
