"""Missions, their events and chat sessions in SQLite (WAL).

Every query lives here, none in the routes. One connection per store guarded by a lock: the calls are
sub-millisecond, and SQLite serialises writers anyway. WAL lets readers (GET /missions) proceed while a mission
writes events. ``open`` marks missions left ``queued``/``running`` by a previous process as ``interrupted``:
a restart keeps every mission and never pretends an unfinished flight finished.
"""

from __future__ import annotations

import json
import sqlite3
import threading
import time
import uuid
from pathlib import Path
from typing import Any

from pydantic import BaseModel, Field

ACTIVE = ("queued", "running")
FINAL = ("succeeded", "failed", "aborted", "interrupted")

_SCHEMA = """
CREATE TABLE IF NOT EXISTS missions (
    id TEXT PRIMARY KEY,
    created_at REAL NOT NULL,
    updated_at REAL NOT NULL,
    status TEXT NOT NULL,
    instruction TEXT NOT NULL,
    agent TEXT NOT NULL,
    drone_id TEXT NOT NULL,
    scenario TEXT,
    seed INTEGER,
    session_id TEXT,
    idempotency_key TEXT UNIQUE,
    request_json TEXT NOT NULL,
    plan_json TEXT,
    result_json TEXT,
    reply TEXT,
    error TEXT,
    usage_json TEXT
);
CREATE INDEX IF NOT EXISTS missions_created ON missions(created_at);
CREATE TABLE IF NOT EXISTS events (
    mission_id TEXT NOT NULL REFERENCES missions(id),
    seq INTEGER NOT NULL,
    t REAL NOT NULL,
    kind TEXT NOT NULL,
    data_json TEXT NOT NULL,
    PRIMARY KEY (mission_id, seq)
);
CREATE TABLE IF NOT EXISTS chat_sessions (
    id TEXT PRIMARY KEY,
    created_at REAL NOT NULL,
    updated_at REAL NOT NULL,
    agent TEXT NOT NULL,
    history_json TEXT NOT NULL
);
"""


class MissionRecord(BaseModel):
    id: str
    created_at: float
    updated_at: float
    status: str
    instruction: str
    agent: str
    drone_id: str
    scenario: str | None = None
    seed: int | None = None
    session_id: str | None = None
    idempotency_key: str | None = None
    request: dict[str, Any] = Field(default_factory=dict)
    plan: dict[str, Any] | None = None
    result: dict[str, Any] | None = None
    reply: str | None = None
    error: str | None = None
    usage: dict[str, Any] | None = None


class EventRecord(BaseModel):
    seq: int
    t: float
    kind: str
    data: dict[str, Any]


class ChatSessionRecord(BaseModel):
    id: str
    created_at: float
    updated_at: float
    agent: str
    history: list[Any]


class IdempotencyConflict(ValueError):
    """The key was used before for a different request body."""


def _loads(text: str | None) -> Any:
    return None if text is None else json.loads(text)


class MissionStore:
    def __init__(self, path: Path | str) -> None:
        self.path = Path(path)
        if str(path) != ":memory:":
            self.path.parent.mkdir(parents=True, exist_ok=True)
        self._lock = threading.Lock()
        self._db = sqlite3.connect(str(path), check_same_thread=False, isolation_level=None, timeout=10.0)
        self._db.row_factory = sqlite3.Row
        self._db.execute("PRAGMA journal_mode=WAL")
        self._db.execute("PRAGMA synchronous=NORMAL")
        self._db.execute("PRAGMA foreign_keys=ON")
        self._db.executescript(_SCHEMA)

    @classmethod
    def open(cls, path: Path | str) -> tuple["MissionStore", int]:
        """Open the store and mark what a previous process left unfinished; returns (store, n_interrupted)."""
        store = cls(path)
        return store, store.mark_interrupted()

    def close(self) -> None:
        with self._lock:
            self._db.close()

    @property
    def journal_mode(self) -> str:
        with self._lock:
            return self._db.execute("PRAGMA journal_mode").fetchone()[0]

    # ---- missions -------------------------------------------------------------------------------------
    def create_mission(self, *, instruction: str, agent: str, drone_id: str, request: dict[str, Any],
                       scenario: str | None = None, seed: int | None = None, session_id: str | None = None,
                       idempotency_key: str | None = None) -> tuple[MissionRecord, bool]:
        """Insert a queued mission. With an idempotency key already used for the same request, return that
        mission instead (``created`` False); for a different request raise ``IdempotencyConflict``."""
        now = time.time()
        mission_id = "m-" + uuid.uuid4().hex[:12]
        req_json = json.dumps(request, sort_keys=True)
        with self._lock:
            if idempotency_key is not None:
                row = self._db.execute("SELECT * FROM missions WHERE idempotency_key = ?",
                                       (idempotency_key,)).fetchone()
                if row is not None:
                    if row["request_json"] != req_json:
                        raise IdempotencyConflict(
                            f"Idempotency-Key {idempotency_key!r} was used for a different request "
                            f"(mission {row['id']}); use a new key for a new mission")
                    return self._mission(row), False
            self._db.execute(
                "INSERT INTO missions (id, created_at, updated_at, status, instruction, agent, drone_id, scenario,"
                " seed, session_id, idempotency_key, request_json) VALUES (?,?,?,?,?,?,?,?,?,?,?,?)",
                (mission_id, now, now, "queued", instruction, agent, drone_id, scenario, seed, session_id,
                 idempotency_key, req_json))
            row = self._db.execute("SELECT * FROM missions WHERE id = ?", (mission_id,)).fetchone()
        return self._mission(row), True

    def get_mission(self, mission_id: str) -> MissionRecord | None:
        with self._lock:
            row = self._db.execute("SELECT * FROM missions WHERE id = ?", (mission_id,)).fetchone()
        return None if row is None else self._mission(row)

    def list_missions(self, *, limit: int = 50, offset: int = 0, status: str | None = None) -> list[MissionRecord]:
        sql, args = "SELECT * FROM missions", []
        if status is not None:
            sql += " WHERE status = ?"
            args.append(status)
        sql += " ORDER BY created_at DESC, id LIMIT ? OFFSET ?"
        args += [limit, offset]
        with self._lock:
            rows = self._db.execute(sql, args).fetchall()
        return [self._mission(r) for r in rows]

    def count_missions(self, *, status: str | None = None) -> int:
        """How many missions ``list_missions`` pages through with the same filter."""
        sql, args = "SELECT COUNT(*) FROM missions", []
        if status is not None:
            sql += " WHERE status = ?"
            args.append(status)
        with self._lock:
            return int(self._db.execute(sql, args).fetchone()[0])

    def update_mission(self, mission_id: str, *, status: str | None = None, plan: dict | None = None,
                       result: dict | None = None, reply: str | None = None, error: str | None = None,
                       usage: dict | None = None, only_if_active: bool = False) -> bool:
        """Set the given columns. ``only_if_active`` leaves a mission that already reached a final state alone
        (an abort that races a finishing flight keeps whichever came first). Returns whether a row changed."""
        cols: dict[str, Any] = {"updated_at": time.time()}
        if status is not None:
            cols["status"] = status
        for name, value in (("plan_json", plan), ("result_json", result), ("usage_json", usage)):
            if value is not None:
                cols[name] = json.dumps(value)
        if reply is not None:
            cols["reply"] = reply
        if error is not None:
            cols["error"] = error
        sql = "UPDATE missions SET " + ", ".join(f"{k} = ?" for k in cols) + " WHERE id = ?"
        args = [*cols.values(), mission_id]
        if only_if_active:
            sql += f" AND status IN ({','.join('?' * len(ACTIVE))})"
            args += list(ACTIVE)
        with self._lock:
            return self._db.execute(sql, args).rowcount > 0

    def mark_interrupted(self) -> int:
        """Missions a previous process left queued/running become 'interrupted' (with an event saying so)."""
        now = time.time()
        with self._lock:
            rows = self._db.execute(f"SELECT id FROM missions WHERE status IN ({','.join('?' * len(ACTIVE))})",
                                    ACTIVE).fetchall()
            for r in rows:
                self._db.execute("UPDATE missions SET status = 'interrupted', updated_at = ?, error = ? WHERE id = ?",
                                 (now, "the server stopped before the mission finished", r["id"]))
                self._add_event_locked(r["id"], "interrupted", {"reason": "server restart"}, now)
        return len(rows)

    # ---- events ---------------------------------------------------------------------------------------
    def add_event(self, mission_id: str, kind: str, data: dict[str, Any] | None = None) -> int:
        with self._lock:
            return self._add_event_locked(mission_id, kind, data or {}, time.time())

    def _add_event_locked(self, mission_id: str, kind: str, data: dict[str, Any], t: float) -> int:
        seq = self._db.execute("SELECT COALESCE(MAX(seq), 0) + 1 FROM events WHERE mission_id = ?",
                               (mission_id,)).fetchone()[0]
        self._db.execute("INSERT INTO events (mission_id, seq, t, kind, data_json) VALUES (?,?,?,?,?)",
                         (mission_id, seq, t, kind, json.dumps(data, default=str)))
        return int(seq)

    def events(self, mission_id: str, *, after: int = 0, limit: int = 10_000) -> list[EventRecord]:
        with self._lock:
            rows = self._db.execute("SELECT seq, t, kind, data_json FROM events WHERE mission_id = ? AND seq > ? "
                                    "ORDER BY seq LIMIT ?", (mission_id, after, limit)).fetchall()
        return [EventRecord(seq=r["seq"], t=r["t"], kind=r["kind"], data=json.loads(r["data_json"])) for r in rows]

    # ---- chat sessions --------------------------------------------------------------------------------
    def create_session(self, agent: str) -> ChatSessionRecord:
        now = time.time()
        sid = "s-" + uuid.uuid4().hex[:12]
        with self._lock:
            self._db.execute("INSERT INTO chat_sessions (id, created_at, updated_at, agent, history_json) "
                             "VALUES (?,?,?,?,?)", (sid, now, now, agent, "[]"))
        return ChatSessionRecord(id=sid, created_at=now, updated_at=now, agent=agent, history=[])

    def get_session(self, session_id: str) -> ChatSessionRecord | None:
        with self._lock:
            row = self._db.execute("SELECT * FROM chat_sessions WHERE id = ?", (session_id,)).fetchone()
        if row is None:
            return None
        return ChatSessionRecord(id=row["id"], created_at=row["created_at"], updated_at=row["updated_at"],
                                 agent=row["agent"], history=json.loads(row["history_json"]))

    def save_session_history(self, session_id: str, history: list[Any]) -> None:
        with self._lock:
            self._db.execute("UPDATE chat_sessions SET history_json = ?, updated_at = ? WHERE id = ?",
                             (json.dumps(history, default=str), time.time(), session_id))

    # ---- rows -> models -------------------------------------------------------------------------------
    @staticmethod
    def _mission(row: sqlite3.Row) -> MissionRecord:
        return MissionRecord(
            id=row["id"], created_at=row["created_at"], updated_at=row["updated_at"], status=row["status"],
            instruction=row["instruction"], agent=row["agent"], drone_id=row["drone_id"], scenario=row["scenario"],
            seed=row["seed"], session_id=row["session_id"], idempotency_key=row["idempotency_key"],
            request=json.loads(row["request_json"]), plan=_loads(row["plan_json"]),
            result=_loads(row["result_json"]), reply=row["reply"], error=row["error"],
            usage=_loads(row["usage_json"]))
