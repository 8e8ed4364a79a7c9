"""Recovery records in SQLite: they survive supervisor restarts.

One row per recovery; the record (timeline, events, escalation) is its JSON. On start,
records a previous supervisor left active are marked `interrupted`.
"""

from __future__ import annotations

import sqlite3
import threading
import time
from pathlib import Path

from schemas import RecoveryState
from schemas.rest import RecoveryRecord

ACTIVE = tuple(s.value for s in RecoveryState if not s.terminal)


class RecoveryStore:
    def __init__(self, path: Path):
        path.parent.mkdir(parents=True, exist_ok=True)
        self._db = sqlite3.connect(path, check_same_thread=False, isolation_level=None)
        self._db.execute("PRAGMA journal_mode=WAL")
        self._db.execute(
            "CREATE TABLE IF NOT EXISTS recoveries ("
            " id TEXT PRIMARY KEY, robot_id TEXT NOT NULL, state TEXT NOT NULL,"
            " created_ns INTEGER NOT NULL, doc TEXT NOT NULL)"
        )
        self._lock = threading.Lock()

    def mark_interrupted(self) -> list[str]:
        """Active records of a previous run: interrupted (the robot was left holding)."""
        out = []
        for rec in self.active():  # all of them, however many records came after
            rec.state = RecoveryState.INTERRUPTED
            rec.reason = "supervisor restarted during the recovery; the robot holds"
            rec.updated_ns = time.time_ns()
            self.save(rec)
            out.append(rec.id)
        return out

    def save(self, rec: RecoveryRecord) -> None:
        with self._lock:
            self._db.execute(
                "INSERT INTO recoveries (id, robot_id, state, created_ns, doc) VALUES (?,?,?,?,?)"
                " ON CONFLICT(id) DO UPDATE SET state=excluded.state, doc=excluded.doc",
                (rec.id, rec.robot_id, rec.state.value, rec.created_ns, rec.model_dump_json()),
            )

    def get(self, rid: str) -> RecoveryRecord | None:
        with self._lock:
            row = self._db.execute("SELECT doc FROM recoveries WHERE id=?", (rid,)).fetchone()
        return RecoveryRecord.model_validate_json(row[0]) if row else None

    def list(self, robot_id: str | None = None, limit: int = 100) -> list[RecoveryRecord]:
        q = "SELECT doc FROM recoveries"
        args: tuple = ()
        if robot_id:
            q += " WHERE robot_id=?"
            args = (robot_id,)
        q += " ORDER BY created_ns DESC LIMIT ?"
        with self._lock:
            rows = self._db.execute(q, (*args, limit)).fetchall()
        return [RecoveryRecord.model_validate_json(r[0]) for r in rows]

    def active(self, robot_id: str | None = None) -> list[RecoveryRecord]:
        """Records still pending, running or escalated, newest first, by the state column."""
        q = f"SELECT doc FROM recoveries WHERE state IN ({','.join('?' * len(ACTIVE))})"
        args: tuple = ACTIVE
        if robot_id:
            q += " AND robot_id=?"
            args = (*ACTIVE, robot_id)
        with self._lock:
            rows = self._db.execute(q + " ORDER BY created_ns DESC", args).fetchall()
        return [RecoveryRecord.model_validate_json(r[0]) for r in rows]

    def active_for(self, robot_id: str) -> RecoveryRecord | None:
        found = self.active(robot_id)
        return found[0] if found else None

    def close(self) -> None:
        with self._lock:
            self._db.close()
