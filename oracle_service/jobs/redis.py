"""``/label`` jobs in Redis (``ORACLE_STORE=redis://...``): the store every replica shares.

:class:`RedisJobStore` satisfies :class:`~oracle_service.jobs.protocol.JobStore`, so that
:class:`~oracle_service.jobs.runner.JobRunner` runs on either store, and holds besides the
**lease** that makes one replica at a time run a job (:meth:`RedisJobStore.acquire`,
:meth:`RedisJobStore.renew`, :meth:`RedisJobStore.release`), which the shared schedule
(:class:`~oracle_service.jobs.leases.LeasedJobs`) uses.

Keys (every name through :func:`~oracle_service.store.connection.key`; a job's keys share the hash
tag ``{<job id>}`` so that they live in one slot of a Redis Cluster, as its scripts need):

* ``oracle:jobs:running``: the set of ids of running jobs;
* ``oracle:jobs:created``: a sorted set of every job's id, by its creation time (the score), for
  the list of recent jobs (``GET /label``);
* ``oracle:job:{id}``: a hash: ``state``, ``total``, ``backend``, ``mode``, ``created``,
  ``finished``, ``error``, ``batch_id``, and the counters ``done`` and ``failed``;
* ``oracle:job:{id}:items``: a hash, index → the item's observation (JSON text);
* ``oracle:job:{id}:pending``: a sorted set of the indices not yet recorded (score: index);
* ``oracle:job:{id}:done``: a sorted set of the labeled items' results (score: index, member:
  ``{"index", "action", "label", "source"}`` as JSON), read in pages for the results;
* ``oracle:job:{id}:failed``: a hash, index → why the item got no answer;
* ``oracle:job:{id}:lease``: the id of the replica running the job, with an expiry.

An item's result is written by one Lua script that removes the item from ``pending`` first and
writes its result and counts it only if that removal happened: each item is recorded at most
once, whichever replicas (a replica that lost its lease without knowing yet, and its
successor) record it. A job is written items first and made visible (its hash, its id in the
running set) in one ``MULTI`` at the end, so a crash halfway through ``create`` leaves no job
that could run with items missing.

Every method awaits Redis through the replica's
:class:`~oracle_service.store.connection.RedisStore` (its asyncio client and its breaker): a
Redis that does not answer raises :class:`~oracle_service.errors.StoreUnavailable`, at once
while the breaker is open, and the jobs fail fast with the cache and the ledger; none holds the
event loop.
"""

from __future__ import annotations

import json
import time
import uuid
from collections.abc import AsyncIterator, Sequence
from typing import TYPE_CHECKING, TypeVar, cast

from oracle_service.jobs.protocol import Done, Failed, ItemResult, JobRecord, JobStatus
from oracle_service.store.connection import Client, Command, RedisStore, key

if TYPE_CHECKING:
    from redis.typing import EncodableT

T = TypeVar("T")

CHUNK = 1000  # items written per command when a job is created

# KEYS: pending, done, failed, job. ARGV: the number of done items, then index and result of
# each done item, then index and reason of each failed one.
_RECORD = """
local n_done = tonumber(ARGV[1])
local done, failed = 0, 0
local i = 2
for _ = 1, n_done do
  if redis.call('ZREM', KEYS[1], ARGV[i]) == 1 then
    redis.call('ZADD', KEYS[2], ARGV[i], ARGV[i + 1])
    done = done + 1
  end
  i = i + 2
end
while i < #ARGV do
  if redis.call('ZREM', KEYS[1], ARGV[i]) == 1 then
    redis.call('HSET', KEYS[3], ARGV[i], ARGV[i + 1])
    failed = failed + 1
  end
  i = i + 2
end
if done > 0 then redis.call('HINCRBY', KEYS[4], 'done', done) end
if failed > 0 then redis.call('HINCRBY', KEYS[4], 'failed', failed) end
return {done, failed}
"""

# KEYS: lease. ARGV: owner, ttl [ms]. 1 if the owner still held it (now extended), else 0.
_RENEW = """
if redis.call('GET', KEYS[1]) == ARGV[1] then
  return redis.call('PEXPIRE', KEYS[1], ARGV[2])
end
return 0
"""

# KEYS: lease. ARGV: owner.
_RELEASE = """
if redis.call('GET', KEYS[1]) == ARGV[1] then return redis.call('DEL', KEYS[1]) end
return 0
"""

# KEYS: job, running. ARGV: job id. 1 if a failed job was set running again.
_REOPEN = """
if redis.call('HGET', KEYS[1], 'state') ~= 'failed' then return 0 end
redis.call('HSET', KEYS[1], 'state', 'running')
redis.call('HDEL', KEYS[1], 'finished', 'error')
redis.call('SADD', KEYS[2], ARGV[1])
return 1
"""

_OPTIONAL = ("backend", "finished", "error", "batch_id")


class RedisJobStore:
    """Label jobs in the Redis database of ``store`` (the replica's one connection)."""

    def __init__(self, store: RedisStore) -> None:
        self.redis_store = store
        self.running_key = key("jobs", "running")
        self.created_key = key("jobs", "created")
        self._record = store.script(_RECORD)
        self._renew = store.script(_RENEW)
        self._release = store.script(_RELEASE)
        self._reopen = store.script(_REOPEN)

    async def _do(self, what: str, command: Command[T]) -> T:
        return await self.redis_store.arun(what, command)

    @staticmethod
    def _key(job_id: str, *part: str) -> str:
        return key("job", "{" + job_id + "}", *part)

    # ------------------------------------------------------------------ jobs

    async def create(self, items: Sequence[str], backend: str | None, mode: str) -> str:
        """Store a job of ``items`` (validated observations as JSON text); its id."""
        job_id = uuid.uuid4().hex
        items_key, pending_key = self._key(job_id, "items"), self._key(job_id, "pending")
        for start in range(0, len(items), CHUNK):
            chunk = range(start, min(start + CHUNK, len(items)))

            async def write(c: Client, chunk: range = chunk) -> None:
                async with c.pipeline(transaction=False) as pipe:
                    pipe.hset(items_key, mapping={str(i): items[i] for i in chunk})
                    pipe.zadd(pending_key, {str(i): i for i in chunk})
                    await pipe.execute()

            await self._do("writing a label job", write)
        created = time.time()
        fields: dict[EncodableT, EncodableT] = {
            "state": "running",
            "total": len(items),
            "mode": mode,
            "created": repr(created),
            "done": 0,
            "failed": 0,
        }
        if backend is not None:
            fields["backend"] = backend

        async def publish(c: Client) -> None:
            async with c.pipeline(transaction=True) as pipe:
                pipe.hset(self._key(job_id), mapping=fields)
                pipe.sadd(self.running_key, job_id)
                pipe.zadd(self.created_key, {job_id: created})
                await pipe.execute()

        await self._do("writing a label job", publish)
        return job_id

    async def running(self) -> list[str]:
        ids = await self._do("listing label jobs", lambda c: c.smembers(self.running_key))
        return sorted(_text(i) for i in ids)

    async def recent(self, limit: int) -> list[str]:
        """The ids of the ``limit`` jobs created last, newest first, and of every running job
        (one created before the index of creation times existed included)."""

        async def read(c: Client) -> tuple[list[str], set[str]]:
            async with c.pipeline(transaction=False) as pipe:
                pipe.zrevrange(self.created_key, 0, limit - 1)
                pipe.smembers(self.running_key)
                newest, running = await pipe.execute()
            return [_text(i) for i in newest], {_text(i) for i in running}

        newest, running = await self._do("listing label jobs", read)
        return newest + sorted(running.difference(newest))

    async def _fields(self, job_id: str) -> dict[str, str]:
        raw = await self._do("reading a label job", lambda c: c.hgetall(self._key(job_id)))
        return {_text(k): _text(v) for k, v in raw.items()}

    async def job(self, job_id: str) -> JobRecord | None:
        raw = await self._fields(job_id)
        return _record_of(job_id, raw) if raw else None

    async def status(self, job_id: str) -> JobStatus | None:
        raw = await self._fields(job_id)  # one HGETALL: the counters match the state
        if not raw:
            return None
        job = _record_of(job_id, raw)
        return JobStatus(
            job_id=job_id,
            state=job["state"],
            total=job["total"],
            done=int(raw.get("done", 0)),
            failed=int(raw.get("failed", 0)),
            backend=job["backend"],
            mode=job["mode"],
            created=job["created"],
            finished=job["finished"],
            error=job["error"],
        )

    async def pending(self, job_id: str, after: int = -1, limit: int = -1) -> list[tuple[int, str]]:
        """``(index, observation JSON)`` of pending items past index ``after``, in order; at
        most ``limit`` of them (all when negative)."""
        start, num = (0, limit) if limit >= 0 else (None, None)
        members = await self._do(
            "reading a label job's items",
            lambda c: c.zrangebyscore(
                self._key(job_id, "pending"), f"({after}", "+inf", start=start, num=num
            ),
        )
        indices = [_text(m) for m in cast("list[bytes | str]", members)]
        if not indices:
            return []
        observations = await self._do(
            "reading a label job's items", lambda c: c.hmget(self._key(job_id, "items"), indices)
        )
        return [
            (int(i), _text(text))
            for i, text in zip(indices, observations, strict=True)
            if text is not None  # pragma: no branch - create writes items before the job
        ]

    async def record(
        self, job_id: str, done: Sequence[Done] = (), failed: Sequence[Failed] = ()
    ) -> None:
        """Write the results of many items at once (one script: atomic); an item already
        written keeps its first result."""
        if not done and not failed:
            return
        args: list[EncodableT] = [len(done)]
        for idx, action, label, source in done:
            result = ItemResult(index=idx, action=action, label=label, source=source)
            args += [idx, json.dumps(result, separators=(",", ":"))]
        for idx, detail in failed:
            args += [idx, detail[:500]]
        keys: list[str] = [
            self._key(job_id, "pending"),
            self._key(job_id, "done"),
            self._key(job_id, "failed"),
            self._key(job_id),
        ]
        await self._do(
            "recording label results", lambda c: self._record(keys=keys, args=args, client=c)
        )

    async def set_batch(self, job_id: str, batch_id: str) -> None:
        await self._do(
            "recording a label job's batch",
            lambda c: c.hset(self._key(job_id), "batch_id", batch_id),
        )

    async def finish(self, job_id: str, state: str, error: str | None = None) -> None:
        finished = repr(time.time())

        async def write(c: Client) -> None:
            async with c.pipeline(transaction=True) as pipe:
                pipe.hset(self._key(job_id), mapping={"state": state, "finished": finished})
                if error is None:
                    pipe.hdel(self._key(job_id), "error")
                else:
                    pipe.hset(self._key(job_id), "error", error)
                if state != "running":
                    pipe.srem(self.running_key, job_id)
                await pipe.execute()

        await self._do("ending a label job", write)

    async def check_room(self, job_id: str) -> None:
        """Redis has no disk to fill here: a full memory refuses the writes themselves."""

    async def reopen(self, job_id: str) -> bool:
        """Set a failed job running again (its done items stay done); False if not failed."""
        keys: list[str] = [self._key(job_id), self.running_key]
        reopened = await self._do(
            "reopening a label job",
            lambda c: self._reopen(keys=keys, args=[job_id], client=c),
        )
        return bool(reopened)

    async def results(self, job_id: str) -> AsyncIterator[ItemResult]:
        """Labeled items in index order, read in pages (a job may be large)."""
        done_key, after = self._key(job_id, "done"), -1
        while True:
            members = await self._do("reading label results", _page_of(done_key, after))
            page = [_text(m) for m in members]
            if not page:
                return
            for member in page:
                record: ItemResult = json.loads(member)
                yield record
            after = int(json.loads(page[-1])["index"])

    async def aclose(self) -> None:
        """Nothing to close: the connection is the replica's store's (closed with it)."""

    # ------------------------------------------------------------------ leases

    async def acquire(self, job_id: str, owner: str, ttl_ms: int) -> bool:
        """Take the job's lease for ``owner`` if nobody holds it (or its holder let it
        expire); whether it was taken. ``owner`` is one task of one replica: a lease it holds
        already is not taken twice."""
        lease = self._key(job_id, "lease")
        taken = await self._do(
            "taking a job lease", lambda c: c.set(lease, owner, nx=True, px=ttl_ms)
        )
        return bool(taken)

    async def renew(self, job_id: str, owner: str, ttl_ms: int) -> bool:
        """Extend ``owner``'s lease; False if it expired or someone else holds it now."""
        keys: list[str] = [self._key(job_id, "lease")]
        held = await self._do(
            "renewing a job lease",
            lambda c: self._renew(keys=keys, args=[owner, ttl_ms], client=c),
        )
        return bool(held)

    async def release(self, job_id: str, owner: str) -> None:
        """Give the lease up (only if ``owner`` still holds it)."""
        keys: list[str] = [self._key(job_id, "lease")]
        await self._do(
            "giving a job lease back", lambda c: self._release(keys=keys, args=[owner], client=c)
        )

    async def holder(self, job_id: str) -> str | None:
        """Who holds the job's lease now (None: nobody)."""
        value = await self._do("reading a job lease", lambda c: c.get(self._key(job_id, "lease")))
        return None if value is None else _text(value)


def _record_of(job_id: str, raw: dict[str, str]) -> JobRecord:
    finished = raw.get("finished") or None
    return JobRecord(
        id=job_id,
        state=raw["state"],
        total=int(raw["total"]),
        backend=raw.get("backend") or None,
        mode=raw["mode"],
        created=float(raw["created"]),
        finished=float(finished) if finished is not None else None,
        error=raw.get("error") or None,
        batch_id=raw.get("batch_id") or None,
    )


def _page_of(done_key: str, after: int) -> Command[list[bytes | str]]:
    """The command that reads up to 1000 labeled items past index ``after``."""

    async def page(c: Client) -> list[bytes | str]:
        members = await c.zrangebyscore(done_key, f"({after}", "+inf", start=0, num=1000)
        return cast("list[bytes | str]", members)

    return page


def _text(value: bytes | str) -> str:
    """A reply as text (the store's client decodes them; bytes only from another client)."""
    return value.decode() if isinstance(value, bytes) else value
