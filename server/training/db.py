"""The training database (SPEC §13): every attempt, through SQLAlchemy 2 with Alembic
migrations.  SQLite in the recordings folder by default; PostgreSQL (`--db
postgresql://...`) for a training centre.

Unreachable at start: DatabaseError, said plainly (the console does not start).
Lost mid-session: an attempt is kept in memory and in a spill file beside the
recordings (`training-pending.jsonl`) and written when the database is back (a
thread retries every RETRY_S); each attempt's `uid` makes a retry write it once.
"""

from __future__ import annotations

import json
import logging
import threading
from datetime import datetime
from pathlib import Path
from typing import Any

from alembic import command
from alembic.config import Config
from sqlalchemy import JSON, Boolean, DateTime, Float, Integer, String, create_engine, func, select
from sqlalchemy.engine import URL, Engine, make_url
from sqlalchemy.exc import ArgumentError, IntegrityError, SQLAlchemyError
from sqlalchemy.orm import DeclarativeBase, Mapped, Session, mapped_column

from server.errors import TrepError

log = logging.getLogger(__name__)

MIGRATIONS = Path(__file__).with_name("migrations")
RETRY_S = 1.0
CONNECT_TIMEOUT_S = 5
PENDING_FILE = "training-pending.jsonl"
COLUMNS = (
    "id",
    "task",
    "kind",
    "model",
    "operator",
    "started_at",
    "finished_at",
    "state",
    "completed",
    "total",
    "time_s",
    "recording",
)


class DatabaseError(TrepError):
    """The training database cannot be reached or used; the message says what to do."""


class Base(DeclarativeBase):
    pass


class Attempt(Base):
    __tablename__ = "attempts"

    id: Mapped[int] = mapped_column(Integer, primary_key=True, autoincrement=True)
    uid: Mapped[str] = mapped_column(String(32), unique=True)
    task: Mapped[str] = mapped_column(String(40), index=True)
    kind: Mapped[str] = mapped_column(String(20))
    model: Mapped[str] = mapped_column(String(20))
    operator: Mapped[str] = mapped_column(String(60), index=True)
    started_at: Mapped[datetime] = mapped_column(DateTime(timezone=True))
    finished_at: Mapped[datetime] = mapped_column(DateTime(timezone=True))
    state: Mapped[str] = mapped_column(String(10))
    completed: Mapped[bool] = mapped_column(Boolean)
    total: Mapped[float] = mapped_column(Float)
    time_s: Mapped[float] = mapped_column(Float)
    result: Mapped[dict[str, Any]] = mapped_column(JSON)
    recording: Mapped[str | None] = mapped_column(String(40), nullable=True)

    def as_dict(self) -> dict[str, Any]:
        out = {c: getattr(self, c) for c in COLUMNS}
        for k in ("started_at", "finished_at"):
            out[k] = _iso(out[k])
        out["result"] = self.result
        out["stored"] = True
        return out


def _iso(t: datetime | str) -> str:
    return t if isinstance(t, str) else t.isoformat(timespec="milliseconds")


def database_url(db: str | None, recordings: Path) -> URL:
    """The URL to use: --db's (postgresql:// through psycopg 3), or the default SQLite
    file in the recordings folder."""
    if db is None:
        return make_url(f"sqlite:///{(recordings / 'training.sqlite').resolve()}")
    try:
        url = make_url(db)
    except ArgumentError:
        raise DatabaseError(
            f"--db {db!r} is not a database URL; use postgresql://USER@HOST"
            "[:PORT]/NAME or sqlite:///FILE"
        ) from None
    if url.drivername in ("postgresql", "postgres"):
        url = url.set(drivername="postgresql+psycopg")
    if url.get_backend_name() not in ("sqlite", "postgresql"):
        raise DatabaseError(
            f"--db: {url.get_backend_name()} databases are not supported; "
            "use postgresql://... or sqlite:///FILE"
        )
    return url


class TrainingDB:
    """open → record()… / attempts() / leaderboard() → close()."""

    def __init__(self, url: URL, spill: Path) -> None:
        self.url = url
        self.where = url.render_as_string(hide_password=True)
        self.spill = spill
        self._lock = threading.Lock()
        self._pending: list[dict[str, Any]] = []
        self._stop = threading.Event()
        self._retry: threading.Thread | None = None
        self.error: str | None = None
        args: dict[str, Any] = {}
        if url.get_backend_name() == "sqlite":
            args["check_same_thread"] = False
        else:
            args["connect_timeout"] = CONNECT_TIMEOUT_S
        self.engine: Engine = create_engine(url, pool_pre_ping=True, connect_args=args)

    def open(self) -> TrainingDB:
        """Migrate to the newest schema; DatabaseError if the database is unreachable."""
        try:
            if self.url.get_backend_name() == "sqlite" and self.url.database:
                Path(self.url.database).parent.mkdir(parents=True, exist_ok=True)
            with self.engine.begin() as conn:
                cfg = Config()
                cfg.set_main_option("script_location", str(MIGRATIONS))
                cfg.attributes["connection"] = conn
                command.upgrade(cfg, "head")
        except (SQLAlchemyError, OSError) as exc:
            self.engine.dispose()
            raise DatabaseError(
                f"the training database {self.where} is unreachable: {_why(exc)}. Start it "
                "(or check --db), or leave --db out to use the SQLite file in the "
                "recordings folder"
            ) from None
        self._load_spill()
        if self._pending:
            self._start_retry()
        return self

    def close(self) -> None:
        self._stop.set()
        if self._retry is not None:
            self._retry.join(2.0)
        self.engine.dispose()

    # -- writing --------------------------------------------------------------------------

    def record(self, row: dict[str, Any]) -> bool:
        """Write one attempt (a dict of Attempt's columns); True if it is in the
        database now, False if it is kept to be written when the database is back."""
        try:
            self._insert(row)
            self.error = None
            return True
        except SQLAlchemyError as exc:
            self.error = _why(exc)
            log.error(
                "training database %s lost (%s): attempt %s kept, written when it is back",
                self.where,
                self.error,
                row["uid"],
            )
            with self._lock:
                self._pending.append(row)
                self._write_spill()
            self._start_retry()
            return False

    def _insert(self, row: dict[str, Any]) -> None:
        values = dict(row)
        for k in ("started_at", "finished_at"):
            if isinstance(values[k], str):
                values[k] = datetime.fromisoformat(values[k])
        with Session(self.engine) as s:
            if s.scalar(select(Attempt.id).where(Attempt.uid == values["uid"])) is not None:
                return  # written by an earlier try whose answer was lost
            s.add(Attempt(**values))
            try:
                s.commit()
            except IntegrityError:  # (another console wrote the same uid meanwhile)
                s.rollback()

    def pending(self) -> list[dict[str, Any]]:
        with self._lock:
            return list(self._pending)

    def _start_retry(self) -> None:
        if self._retry is not None and self._retry.is_alive():
            return
        self._retry = threading.Thread(target=self._retry_run, name="trep-db-retry", daemon=True)
        self._retry.start()

    def _retry_run(self) -> None:
        while not self._stop.wait(RETRY_S):
            with self._lock:
                todo = list(self._pending)
            if not todo:
                return
            try:
                for row in todo:
                    self._insert(row)
                    with self._lock:
                        self._pending.remove(row)
                        self._write_spill()
            except SQLAlchemyError as exc:
                self.error = _why(exc)
                continue
            self.error = None
            log.info(
                "training database %s is back: %d kept attempt(s) written", self.where, len(todo)
            )

    def _write_spill(self) -> None:
        try:
            if self._pending:
                tmp = self.spill.with_suffix(".tmp")
                tmp.write_text("".join(json.dumps(r, default=_iso) + "\n" for r in self._pending))
                tmp.replace(self.spill)
            else:
                self.spill.unlink(missing_ok=True)
        except OSError as exc:
            log.error("cannot keep the unwritten attempts in %s: %s", self.spill, exc)

    def _load_spill(self) -> None:
        try:
            lines = self.spill.read_text().splitlines()
        except FileNotFoundError:
            return
        except OSError as exc:
            log.error("cannot read the kept attempts in %s: %s", self.spill, exc)
            return
        for line in lines:
            try:
                self._pending.append(json.loads(line))
            except ValueError:
                log.error("%s: a torn line left out", self.spill)
        log.info("%d attempt(s) kept from an earlier session: writing them", len(self._pending))

    # -- reading --------------------------------------------------------------------------

    def attempts(
        self, task: str | None = None, operator: str | None = None, limit: int = 1000
    ) -> list[dict[str, Any]]:
        """Newest first; those not written yet (the database lost) are included,
        `stored` false."""
        q = select(Attempt).order_by(Attempt.finished_at.desc(), Attempt.id.desc()).limit(limit)
        if task is not None:
            q = q.where(Attempt.task == task)
        if operator is not None:
            q = q.where(Attempt.operator == operator)
        kept = [
            {**{c: r.get(c) for c in COLUMNS}, "result": r["result"], "stored": False, "id": None}
            for r in self.pending()
            if (task is None or r["task"] == task)
            and (operator is None or r["operator"] == operator)
        ]
        with self._read() as s:
            return kept + [a.as_dict() for a in s.scalars(q)]

    def attempt(self, attempt_id: int) -> dict[str, Any] | None:
        with self._read() as s:
            a = s.get(Attempt, attempt_id)
            return a.as_dict() if a is not None else None

    def leaderboard(self, task: str, limit: int = 20) -> list[dict[str, Any]]:
        """Each operator's best attempt at a task (highest total, then the earliest)."""
        best = (
            select(
                Attempt.operator,
                func.max(Attempt.total).label("best"),
                func.count(Attempt.id).label("n"),
            )
            .where(Attempt.task == task)
            .group_by(Attempt.operator)
            .order_by(func.max(Attempt.total).desc(), Attempt.operator)
            .limit(limit)
        )
        out = []
        with self._read() as s:
            for rank, (op, top, n) in enumerate(s.execute(best).all(), 1):
                a = s.scalars(
                    select(Attempt)
                    .where(Attempt.task == task, Attempt.operator == op, Attempt.total == top)
                    .order_by(Attempt.finished_at)
                    .limit(1)
                ).one()
                out.append(
                    {
                        "rank": rank,
                        "operator": op,
                        "best": top,
                        "attempts": n,
                        "time_s": a.time_s,
                        "completed": a.completed,
                        "attempt": a.id,
                        "recording": a.recording,
                        "finished_at": _iso(a.finished_at),
                    }
                )
        return out

    def _read(self) -> _Reading:
        return _Reading(self)


class _Reading:
    """A session for reading; a lost database is DatabaseError (503 to a client)."""

    def __init__(self, db: TrainingDB) -> None:
        self.db = db
        self.s: Session | None = None

    def __enter__(self) -> Session:
        self.s = Session(self.db.engine)
        return self.s

    def __exit__(self, et, exc, tb) -> bool:
        assert self.s is not None
        self.s.close()
        if isinstance(exc, SQLAlchemyError):
            self.db.error = _why(exc)
            raise DatabaseError(
                f"the training database {self.db.where} is unreachable "
                f"({self.db.error}); attempts are kept and written when it "
                "is back"
            ) from None
        return False


def _why(exc: BaseException) -> str:
    """The driver's first line, not SQLAlchemy's whole story."""
    orig = getattr(exc, "orig", None)
    text = str(orig if orig is not None else exc).strip().splitlines()
    return text[0] if text else type(exc).__name__
