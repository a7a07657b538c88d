"""The training database (SPEC §13) on SQLite and on a real PostgreSQL server: the
migrations build the schema the code declares, from an empty database; attempts are
listed, filtered and ranked; lost mid-session, an attempt is kept and written once it
is back; unreachable at start, a clear error."""

from __future__ import annotations

import json
import subprocess
import sys
import time
from datetime import UTC, datetime, timedelta

import pytest
from alembic.autogenerate import compare_metadata
from alembic.migration import MigrationContext
from sqlalchemy import inspect

from server.tools.launch import free_port
from server.training.db import Base, DatabaseError, TrainingDB, database_url


def _row(uid: str, operator: str, total: float, task: str = "reach-basics", minutes: int = 0):
    t = (datetime(2026, 12, 1, tzinfo=UTC) + timedelta(minutes=minutes)).isoformat()
    return {"uid": uid, "task": task, "kind": "reach", "model": "trep", "operator": operator,
            "started_at": t, "finished_at": t, "state": "done", "completed": True,
            "total": total, "time_s": 5.0, "result": {"total": total, "time_s": 5.0},
            "recording": f"20261201-000000-{uid[-4:]:0>4}"}  # fmt: skip


@pytest.fixture(params=["sqlite", "postgresql"])
def db(request, tmp_path):
    if request.param == "sqlite":
        url = database_url(None, tmp_path)
    else:
        pg = request.getfixturevalue("postgres")
        url = database_url(pg.url, tmp_path)
    d = TrainingDB(url, tmp_path / "pending.jsonl").open()
    yield d
    with d.engine.begin() as conn:  # (the PostgreSQL server is the module's: left empty)
        Base.metadata.drop_all(conn)
        conn.exec_driver_sql("DROP TABLE IF EXISTS alembic_version")
    d.close()


def test_the_migrations_build_the_declared_schema_from_an_empty_database(db):
    with db.engine.connect() as conn:
        assert compare_metadata(MigrationContext.configure(conn), Base.metadata) == []
        names = inspect(conn).get_table_names()
    assert set(names) >= {"attempts", "alembic_version"}
    db.open()  # a second start finds it at head and changes nothing


def test_attempts_are_listed_filtered_ranked_and_written_once(db):
    for i, (op, total) in enumerate([("ann", 50.0), ("bob", 70.0), ("ann", 80.0), ("cy", 70.0)]):
        assert db.record(_row(f"u{i:04}", op, total, minutes=i))
    db.record(_row("u9999", "dee", 10.0, task="damp-by-hand", minutes=9))
    assert db.record(_row("u0000", "ann", 50.0))  # the same uid again: not a second row
    every = db.attempts()
    assert len(every) == 5 and every[0]["operator"] == "dee"  # newest first
    assert all(a["stored"] for a in every)
    assert [a["total"] for a in db.attempts(operator="ann")] == [80.0, 50.0]
    assert len(db.attempts(task="damp-by-hand")) == 1
    board = db.leaderboard("reach-basics")
    assert [(b["rank"], b["operator"], b["best"], b["attempts"]) for b in board] == [
        (1, "ann", 80.0, 2), (2, "bob", 70.0, 1), (3, "cy", 70.0, 1)]  # fmt: skip
    assert db.attempt(board[0]["attempt"])["total"] == 80.0
    assert db.attempt(10_000) is None


def test_a_database_lost_mid_session_keeps_the_attempt_and_writes_it_when_back(postgres, tmp_path):
    spill = tmp_path / "pending.jsonl"
    db = TrainingDB(database_url(postgres.url, tmp_path), spill).open()
    try:
        assert db.record(_row("a0001", "ann", 60.0))
        postgres.stop()
        assert not db.record(_row("a0002", "ann", 75.0))  # kept, not lost
        assert db.error and [r["uid"] for r in db.pending()] == ["a0002"]
        assert json.loads(spill.read_text().splitlines()[0])["uid"] == "a0002"
        with pytest.raises(DatabaseError, match=r"unreachable.*kept and written when it is back"):
            db.leaderboard("reach-basics")
        postgres.start()
        t_end = time.monotonic() + 20.0
        while db.pending():
            assert time.monotonic() < t_end, f"not written back: {db.error}"
            time.sleep(0.2)
        assert sorted(a["total"] for a in db.attempts()) == [60.0, 75.0]
        assert not spill.exists() and db.error is None
    finally:
        with db.engine.begin() as conn:
            Base.metadata.drop_all(conn)
            conn.exec_driver_sql("DROP TABLE IF EXISTS alembic_version")
        db.close()


def test_attempts_kept_when_the_server_stopped_are_written_at_the_next_start(tmp_path):
    url = database_url(None, tmp_path)
    spill = tmp_path / "pending.jsonl"
    spill.write_text(json.dumps(_row("k0001", "ann", 42.0)) + "\n")
    db = TrainingDB(url, spill).open()
    t_end = time.monotonic() + 10.0
    while db.pending():
        assert time.monotonic() < t_end
        time.sleep(0.1)
    assert [a["total"] for a in db.attempts()] == [42.0] and not spill.exists()
    db.close()


def test_an_unreachable_database_at_start_is_a_clear_error(tmp_path):
    port = free_port()  # nobody listens there
    with pytest.raises(DatabaseError) as err:
        TrainingDB(database_url(f"postgresql://trep:secret@127.0.0.1:{port}/x", tmp_path),
                   tmp_path / "p.jsonl").open()  # fmt: skip
    msg = str(err.value)
    assert "unreachable" in msg and "Start it" in msg and "secret" not in msg
    for bad in ("not a url", "mysql://h/db"):
        with pytest.raises(DatabaseError, match="--db"):
            database_url(bad, tmp_path)
    out = subprocess.run(
        [sys.executable, "-m", "server.cli", "serve", "--db", f"postgresql://127.0.0.1:{port}/x",
         "--recordings", str(tmp_path / "rec"), "--port", str(free_port())],
        capture_output=True, text=True, timeout=120,
    )  # fmt: skip
    assert out.returncode == 2 and "unreachable" in out.stderr, out.stderr[-2000:]
