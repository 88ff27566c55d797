"""The coordinator's job book: every job's record (state, output, progress, error), persisted
atomically in one JSON file, so a coordinator that restarts finds its queued and running jobs.

States: queued -> running -> done | failed | cancelled (FINAL_STATES end a job).
"""

from __future__ import annotations

import threading
from pathlib import Path
from typing import Any

from coordinator.results import read_json, write_json

FINAL_STATES = ("done", "failed", "cancelled")


class JobNotFound(LookupError):
    """No job with this id in the coordinator's job book."""


class JobNotFinished(RuntimeError):
    """The job has no result yet (it is queued or running), or it failed or was cancelled."""


class JobBook:
    """Job records, persisted atomically in one JSON file, safe to use from several threads."""

    def __init__(self, path: Path):
        self.path = path
        self._lock = threading.Lock()
        self.jobs: dict[str, dict[str, Any]] = {}
        if path.exists():
            self.jobs = read_json(path)["jobs"]

    def _save(self) -> None:
        self.path.parent.mkdir(parents=True, exist_ok=True)
        write_json(self.path, {"jobs": self.jobs})

    def add(self, record: dict[str, Any]) -> None:
        with self._lock:
            self.jobs[record["job_id"]] = record
            self._save()

    def get(self, job_id: str) -> dict[str, Any]:
        with self._lock:
            if job_id not in self.jobs:
                raise JobNotFound(f"no job {job_id!r}")
            return dict(self.jobs[job_id])

    def update(self, job_id: str, persist: bool = True, **fields: Any) -> dict[str, Any]:
        with self._lock:
            self.jobs[job_id].update(fields)
            if persist:
                self._save()
            return dict(self.jobs[job_id])

    def unfinished(self) -> list[str]:
        with self._lock:
            pending = [j for j in self.jobs.values() if j["state"] not in FINAL_STATES]
            return [j["job_id"] for j in sorted(pending, key=lambda j: j["submitted"])]
