"""The embedded budget ledger: one SQLite file in the cache directory, atomic across processes.

:class:`BudgetLedger` satisfies :class:`~oracle_service.budget.protocol.Ledger` (the rules are
told there). Its methods are ``async`` and **complete inline**: each is one short transaction
on a local file, as the embedded stores have always run on the event loop.

The ledger is one SQLite file (``budget.sqlite3``) whose updates run in ``BEGIN IMMEDIATE``
transactions, so any number of oracle processes on one cache directory share one budget and
can never together reserve past it. A reservation remembers its owner: the start nonce of the
ledger that made it, alive while that process holds its lock in ``budget.owners/``
(:mod:`oracle_service.budget.owner`; a process id is reused, PID 1 in a container after every
restart). Reservations of owners that died (SIGKILL mid-call) become uncertain spend (the calls
may have been billed) when the ledger is next opened or read. A write refused by a full disk
raises :class:`~oracle_service.errors.StorageFull` (``PUT /budget`` answers 507; an LLM link
passes).
"""

from __future__ import annotations

import logging
import os
import sqlite3
import threading
import time
from contextlib import AbstractContextManager
from pathlib import Path

from oracle_service.budget.owner import Owner
from oracle_service.budget.protocol import NO_USAGE, UNSET, BudgetState, Reservation, Unset, Usage
from oracle_service.storage import immediate_transaction, needs_space

log = logging.getLogger(__name__)


_SCHEMA = """
CREATE TABLE IF NOT EXISTS ledger (
    id INTEGER PRIMARY KEY CHECK (id = 1),
    limit_usd REAL, limit_calls INTEGER,
    env_limit_usd REAL, env_limit_calls INTEGER,
    spent_usd REAL NOT NULL DEFAULT 0, uncertain_usd REAL NOT NULL DEFAULT 0,
    calls INTEGER NOT NULL DEFAULT 0, refused INTEGER NOT NULL DEFAULT 0,
    input_tokens INTEGER NOT NULL DEFAULT 0, output_tokens INTEGER NOT NULL DEFAULT 0,
    cache_write_tokens INTEGER NOT NULL DEFAULT 0, cache_read_tokens INTEGER NOT NULL DEFAULT 0
);
CREATE TABLE IF NOT EXISTS reservations (
    id INTEGER PRIMARY KEY AUTOINCREMENT,
    usd REAL NOT NULL, calls INTEGER NOT NULL, pid INTEGER NOT NULL, created REAL NOT NULL,
    owner TEXT
);
INSERT OR IGNORE INTO ledger (id) VALUES (1);
"""


def _alive(pid: int) -> bool:
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except PermissionError:
        return True
    return True


class BudgetLedger:
    """Limits in calls and USD, shared through one SQLite file (a
    :class:`~oracle_service.budget.protocol.Ledger`; every method completes inline)."""

    FILENAME = "budget.sqlite3"
    OWNERS = "budget.owners"  # the live ledgers' lock files

    def __init__(
        self,
        directory: Path,
        limit_usd: float | None = None,
        limit_calls: int | None = None,
    ) -> None:
        directory = Path(directory)
        directory.mkdir(parents=True, exist_ok=True)
        self.where = "the budget ledger in the cache directory"
        self.path = directory / self.FILENAME
        self._lock = threading.Lock()  # one connection, used from the event loop and threads
        self._db = sqlite3.connect(
            self.path, timeout=30.0, isolation_level=None, check_same_thread=False
        )
        with needs_space("the budget ledger", directory):
            self._db.execute("PRAGMA journal_mode=WAL")
            self._db.execute("PRAGMA synchronous=FULL")  # money: survive power loss, not crashes
            self._db.executescript(_SCHEMA)
            columns = {row[1] for row in self._db.execute("PRAGMA table_info(reservations)")}
            if "owner" not in columns:  # a ledger written before reservations named owners
                self._db.execute("ALTER TABLE reservations ADD COLUMN owner TEXT")
            self._owner = Owner(directory / self.OWNERS)
        self._apply_configured_limits(limit_usd, limit_calls)
        self._release_orphans(sweep=True)

    def _transaction(self) -> AbstractContextManager[sqlite3.Connection]:
        """One ``BEGIN IMMEDIATE`` transaction; a full disk raises StorageFull, nothing kept."""
        return immediate_transaction(self._db, self._lock, "the budget ledger", self.path.parent)

    def _apply_configured_limits(self, limit_usd: float | None, limit_calls: int | None) -> None:
        """The environment's limits win when they changed since they were last applied; limits
        set through ``PUT /budget`` survive restarts with the same environment."""
        with self._transaction() as db:
            env_usd, env_calls = db.execute(
                "SELECT env_limit_usd, env_limit_calls FROM ledger WHERE id = 1"
            ).fetchone()
            if (env_usd, env_calls) != (limit_usd, limit_calls):
                db.execute(
                    "UPDATE ledger SET limit_usd = ?, limit_calls = ?, env_limit_usd = ?, "
                    "env_limit_calls = ? WHERE id = 1",
                    (limit_usd, limit_calls, limit_usd, limit_calls),
                )

    def _release_orphans(self, sweep: bool = False) -> int:
        """Reservations of processes that died become uncertain spend, like a timed-out call:
        the request may have reached the provider and been billed before the process died
        (a SIGKILL test found such calls counted as free when they were simply dropped).
        ``sweep`` also removes the lock files of dead owners that left nothing reserved."""
        with self._transaction() as db:
            rows = db.execute("SELECT id, pid, owner, usd, calls FROM reservations").fetchall()
            alive: dict[str, bool] = {}

            def orphaned(pid: int, owner: str | None) -> bool:
                if owner is None:  # made before reservations named owners: by its pid, as then
                    return pid == os.getpid() or not _alive(pid)
                if owner not in alive:
                    alive[owner] = self._owner.alive(owner)
                return not alive[owner]

            dead = [r for r in rows if orphaned(r[1], r[2])]
            db.executemany("DELETE FROM reservations WHERE id = ?", [(r[0],) for r in dead])
            if dead:
                db.execute(
                    "UPDATE ledger SET uncertain_usd = uncertain_usd + ?, calls = calls + ?",
                    (sum(r[3] for r in dead), sum(r[4] for r in dead)),
                )
            # Still inside the transaction: no other ledger is looking at these owners now.
            for owner in {r[2] for r in dead if r[2] is not None}:
                self._owner.forget(owner)
            if sweep:
                self._owner.sweep()
        if dead:
            log.warning(
                "%d reservation(s) of processes that died are now uncertain spend", len(dead)
            )
        return len(dead)

    async def reserve(self, usd: float, calls: int = 1) -> Reservation | None:
        """Reserve a call's worst case; None (and the refusal counted) when it does not fit."""
        if usd < 0 or calls < 0:
            raise ValueError(f"cannot reserve negative amounts ({usd} USD, {calls} calls)")
        with self._transaction() as db:
            limit_usd, limit_calls, spent, uncertain, made = db.execute(
                "SELECT limit_usd, limit_calls, spent_usd, uncertain_usd, calls FROM ledger"
            ).fetchone()
            reserved_usd, reserved_calls = db.execute(
                "SELECT COALESCE(SUM(usd), 0), COALESCE(SUM(calls), 0) FROM reservations"
            ).fetchone()
            over_usd = limit_usd is not None and spent + uncertain + reserved_usd + usd > limit_usd
            over_calls = limit_calls is not None and made + reserved_calls + calls > limit_calls
            if over_usd or over_calls:
                db.execute("UPDATE ledger SET refused = refused + 1")
                return None
            cursor = db.execute(
                "INSERT INTO reservations (usd, calls, pid, created, owner) VALUES (?, ?, ?, ?, ?)",
                (usd, calls, os.getpid(), time.time(), self._owner.nonce),
            )
            return Reservation(id=int(cursor.lastrowid or 0), usd=usd, calls=calls)

    async def settle(
        self,
        reservation: Reservation,
        usd: float,
        usage: Usage = NO_USAGE,
        calls: int | None = None,
        uncertain: bool = False,
    ) -> None:
        """Replace the reservation by what the call really cost (or, ``uncertain``, its worst
        case as uncertain spend). ``calls`` defaults to the reserved count."""
        self._settle(reservation, usd, usage, calls, uncertain)

    def _settle(
        self,
        reservation: Reservation,
        usd: float,
        usage: Usage,
        calls: int | None = None,
        uncertain: bool = False,
    ) -> None:
        calls = reservation.calls if calls is None else calls
        with self._transaction() as db:
            db.execute("DELETE FROM reservations WHERE id = ?", (reservation.id,))
            db.execute(
                "UPDATE ledger SET spent_usd = spent_usd + ?, uncertain_usd = uncertain_usd + ?, "
                "calls = calls + ?, input_tokens = input_tokens + ?, "
                "output_tokens = output_tokens + ?, cache_write_tokens = cache_write_tokens + ?, "
                "cache_read_tokens = cache_read_tokens + ?",
                (
                    0.0 if uncertain else usd,
                    reservation.usd if uncertain else 0.0,
                    calls,
                    usage.input_tokens,
                    usage.output_tokens,
                    usage.cache_write_tokens,
                    usage.cache_read_tokens,
                ),
            )

    async def charge(self, usd: float, usage: Usage = NO_USAGE, calls: int = 1) -> None:
        """Record spend that happened without a live reservation (a Message Batch submitted
        before a restart, whose reservation went with the process that made it)."""
        self._settle(Reservation(id=-1, usd=0.0, calls=calls), usd, usage)

    async def release(self, reservation: Reservation) -> None:
        """Give a reservation back unused (the request was never sent)."""
        with self._transaction() as db:
            db.execute("DELETE FROM reservations WHERE id = ?", (reservation.id,))

    async def state(self) -> BudgetState:
        return self._state()

    def _state(self) -> BudgetState:
        self._release_orphans()
        with self._lock:
            row = self._db.execute(
                "SELECT limit_usd, limit_calls, spent_usd, uncertain_usd, calls, refused, "
                "input_tokens, output_tokens, cache_write_tokens, cache_read_tokens FROM ledger"
            ).fetchone()
            reserved_usd, reserved_calls = self._db.execute(
                "SELECT COALESCE(SUM(usd), 0), COALESCE(SUM(calls), 0) FROM reservations"
            ).fetchone()
        return BudgetState(
            limit_usd=row[0],
            limit_calls=row[1],
            spent_usd=row[2],
            uncertain_usd=row[3],
            calls=row[4],
            refused=row[5],
            reserved_usd=reserved_usd,
            reserved_calls=reserved_calls,
            usage=Usage(row[6], row[7], row[8], row[9]),
        )

    async def update(
        self,
        limit_usd: float | Unset | None = UNSET,
        limit_calls: int | Unset | None = UNSET,
        reset: bool = False,
    ) -> BudgetState:
        """Change the limits (None = unlimited) and/or zero the spend and counters."""
        with self._transaction() as db:
            if not isinstance(limit_usd, Unset):
                db.execute("UPDATE ledger SET limit_usd = ?", (limit_usd,))
            if not isinstance(limit_calls, Unset):
                db.execute("UPDATE ledger SET limit_calls = ?", (limit_calls,))
            if reset:
                db.execute(
                    "UPDATE ledger SET spent_usd = 0, uncertain_usd = 0, calls = 0, refused = 0, "
                    "input_tokens = 0, output_tokens = 0, cache_write_tokens = 0, "
                    "cache_read_tokens = 0"
                )
        return self._state()

    async def aclose(self) -> None:
        """Close the file; reservations still held are a dead owner's from now on."""
        self.close()

    def close(self) -> None:
        """:meth:`aclose` outside an event loop."""
        with self._lock:
            self._db.close()
        self._owner.close()
