"""Tracking calls that failed during a study: recorded in the stage folder (``tracking_error.json``) so that the
stage's result is never lost, and replayed onto the same study run by a later ``tgm report`` (:func:`sync`)."""

from __future__ import annotations

import inspect
import json
import time
from dataclasses import dataclass, field
from pathlib import Path

from tgm.track import stages
from tgm.track.contract import TRAIN_SEED_TAG

ERROR_FILE = "tracking_error.json"
SYNCED_FILE = "tracking_synced.json"
# the only calls a record may name (a record is data read from a folder: it never names code to run)
CALLS = {"log_demos": stages.log_demos, "log_replay": stages.log_replay, "log_train": stages.log_train,
         "log_evaluate": stages.log_evaluate, "log_report": stages.log_report}
STAGE_CALLS = ("log_demos", "log_replay", "log_train", "log_evaluate")   # those whose child runs carry a content key


@dataclass(frozen=True, kw_only=True)
class TrackingCall:
    """One tracking call of a study onto its study run, by name: ``call`` (a name of :data:`CALLS`) with
    ``kwargs``, every argument after (tracker, parent) by its name, so a record read back never depends on
    argument positions."""
    call: str
    kwargs: dict = field(default_factory=dict)

    def __post_init__(self):
        if self.call not in CALLS:
            raise ValueError(f"{self.call!r} is not a tracking call of a study; valid: {sorted(CALLS)}")
        sig = inspect.signature(CALLS[self.call])
        stray = set(self.kwargs) - set(list(sig.parameters)[2:])
        if stray:
            raise TypeError(f"{self.call} takes no argument(s) {sorted(stray)}")

    def __call__(self, tracker, parent: str):
        return CALLS[self.call](tracker, parent, **self.kwargs)

    @property
    def key(self) -> str | None:
        """The content key of the stage whose child runs the call makes (None: the report's artifacts)."""
        return self.kwargs.get("content_key") if self.call in STAGE_CALLS else None


def record_failure(folder: str | Path, *, label: str, error: str, experiment: str, parent: str,
                   call: TrackingCall | None) -> Path:
    """Append one failed call to ``folder/tracking_error.json``; a call that is not a :class:`TrackingCall`
    (None) is recorded for the reader (``replayable: false``) and left to the next ``tgm ablate``."""
    path = Path(folder) / ERROR_FILE
    kwargs = _scrub(json.loads(json.dumps(call.kwargs, default=str))) if call else {}   # no secret on disk
    _write(path, _read(path) + [{"label": label, "error": error, "time": time.time(), "experiment": experiment,
                    "parent": parent, "call": call.call if call else None, "replayable": call is not None,
                    "kwargs": kwargs}])
    return path


def clear(folder: str | Path, label: str) -> None:
    """A later study logged ``label`` from this folder: its old failure record no longer stands."""
    path = Path(folder) / ERROR_FILE
    if path.exists():
        _write(path, [r for r in _read(path) if r.get("label") != label])


def pending(work: str | Path, experiment: str) -> list[tuple[Path, dict]]:
    """Every replayable failure of ``experiment``'s studies under the work folder ``work``, in stage order."""
    order = {n: i for i, n in enumerate(CALLS)}
    found = [(p, r) for p in sorted(Path(work).glob(f"*/*/{ERROR_FILE}")) for r in _read(p)
             if r.get("experiment") == experiment and r.get("replayable")]
    return sorted(found, key=lambda pr: (order[pr[1]["call"]], pr[1]["time"]))


def sync(work: str | Path, tracker, log=print) -> list[str]:
    """Replay every pending failure of ``tracker``'s experiment onto its study run. Runs a failed call had
    created in part (same parent, stage and content key) are deleted first, so nothing is logged twice. A
    record that fails again is kept for the next try. Returns the labels synced."""
    done = []
    for path, rec in pending(work, tracker.experiment_name):
        parent = rec["parent"]
        try:
            call = TrackingCall(call=rec["call"], kwargs=dict(rec["kwargs"]))
            if call.key is not None:   # a stage's child runs (artifacts, like the report's, are overwritten instead)
                partial = tracker.find_runs(filter=f"tags.stage = '{call.call.removeprefix('log_')}' and "
                                                   f"tags.content_key = '{call.key}'", parent_id=parent)
                for run in partial:
                    tracker.client.delete_run(run.info.run_id)
            if call.call == "log_evaluate" and call.kwargs.get("train_run") is None:   # synced just now, perhaps
                call.kwargs["train_run"] = _train_run(tracker, parent, call.kwargs["variant"],
                                                      call.kwargs.get("train_seed", 0))
            call(tracker, parent)
        except Exception as e:  # noqa: BLE001 - kept for the next sync, never lost
            log(f"{rec['label']}: still not logged ({type(e).__name__}: {str(e)[:200]}); kept in {path}")
            continue
        _move_synced(path, rec)
        done.append(rec["label"])
        log(f"{rec['label']}: logged onto study run {parent} from {path}")
    return done


def _train_run(tracker, parent: str, variant: str, seed: int) -> str | None:
    runs = tracker.find_runs(filter=f"tags.stage = 'train' and tags.variant = '{variant}' and "
                                    f"tags.{TRAIN_SEED_TAG} = '{int(seed)}'", parent_id=parent)
    return runs[0].info.run_id if runs else None


def _move_synced(path: Path, rec: dict) -> None:
    synced = path.with_name(SYNCED_FILE)
    _write(synced, _read(synced) + [{**rec, "synced": time.time()}])
    _write(path, [r for r in _read(path) if r != rec])


def _write(path: Path, records: list[dict]) -> None:
    """The record file holds ``records``; none: no file."""
    from tgm.core.io import atomic_write_json

    if records:
        atomic_write_json(path, {"failures": records})
    else:
        path.unlink(missing_ok=True)


def _scrub(obj):
    """Secret-named entries and secret-looking strings (URI userinfo, tokens) redacted, at every depth."""
    from tgm.track.secrets import REDACTED, is_secret_key, redact_value

    if isinstance(obj, dict):
        return {k: REDACTED if is_secret_key(k) else _scrub(v) for k, v in obj.items()}
    if isinstance(obj, list):
        return [_scrub(v) for v in obj]
    return redact_value(obj) if isinstance(obj, str) else obj


def _read(path: Path) -> list[dict]:
    try:
        data = json.loads(path.read_text())
    except (OSError, ValueError):
        return []
    return data.get("failures", []) if isinstance(data, dict) else []


__all__ = ["CALLS", "ERROR_FILE", "TrackingCall", "clear", "pending", "record_failure", "sync"]
