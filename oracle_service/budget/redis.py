"""The budget ledger in the shared store: one budget for every replica, exact under concurrency.

:class:`RedisBudgetLedger` satisfies :class:`~oracle_service.budget.protocol.Ledger` with the
rules of the embedded ledger (reserve a call's worst case before it goes out, settle what it
cost after, a timed-out call's worst case kept as uncertain spend, refusals counted, limits
from the environment applied when they changed), every step one Lua script that Redis runs
atomically: a check and its increment cannot interleave with another replica's (the race of
LiteLLM's #34732), and there is no per-replica counter to drift apart (#33325, #6288). Every
method awaits Redis through the store's asyncio client: none holds the event loop.

Keys (under :func:`~oracle_service.store.connection.key`):

* ``budget`` (hash): limits, the environment's limits last applied, spent and uncertain money
  in nano-USD (integers: sums stay exact), calls, refusals, token totals;
* ``budget:reservations`` (hash): reservation id → ``usd calls replica``, the replica named
  with a start nonce (:class:`~oracle_service.store.connection.RedisStore`), so that a process
  with the reused id of a dead one (PID 1 in a restarted container) never takes its
  reservations;
* ``replicas`` (sorted set): replica → when its heartbeat expires (Redis's clock). A script
  that finds a reservation whose replica is not alive there moves it to uncertain spend, as the
  embedded ledger does with a dead process's: the call may have been billed;
* ``budget:orphaned`` (hash): those reservations, so that a replica that was only cut off (not
  dead) and settles later replaces the worst case by what the call cost;
* ``budget:settled`` (sorted set): ids settled in the last hour, so that a settlement run twice
  (a retry after a dropped reply, a replay of the backlog) counts once.

Reservation ids are made by the replica, so that a reservation Redis applied before the
connection dropped (or before the caller was cancelled) is found, and released, rather than
lost. With Redis unreachable, or refusing writes (full memory, a read-only replica),
:meth:`~RedisBudgetLedger.reserve` raises :class:`~oracle_service.errors.StoreUnavailable` (the
LLM link passes: no call whose spend could not be recorded); a settlement is kept in memory and
replayed when Redis takes it again (meanwhile the reservation counts against the limit). A
settlement runs to its end even when its caller is cancelled (it is shielded).
"""

from __future__ import annotations

import asyncio
import math
import secrets
from collections.abc import Awaitable, Callable

from oracle_service.budget.protocol import NO_USAGE, UNSET, BudgetState, Reservation, Unset, Usage
from oracle_service.errors import StoreRefused, StoreUnavailable
from oracle_service.store.backlog import Backlog
from oracle_service.store.connection import Client, RedisStore, key

NANO = 1_000_000_000  # nano-USD per USD
SETTLED_KEEP_MS = 3_600_000  # a settlement's id is remembered this long (replays within it)

_PRELUDE = """
local function int(x) return string.format('%d', x) end
local function num(v)
  if v == false or v == nil or v == '' then return nil end
  return tonumber(v)
end
local function split(v)
  local f = {}
  for w in string.gmatch(v, '%S+') do f[#f + 1] = w end
  return f
end
local function now_ms()
  local t = redis.call('TIME')
  return tonumber(t[1]) * 1000 + math.floor(tonumber(t[2]) / 1000)
end
-- Renew the caller's heartbeat, forget expired replicas, move the reservations of replicas
-- not alive to uncertain spend; returns the reserved usd and calls that remain.
local function sweep(replica, ttl)
  local now = now_ms()
  if replica ~= '' then redis.call('ZADD', KEYS[3], now + ttl, replica) end
  redis.call('ZREMRANGEBYSCORE', KEYS[3], '-inf', '(' .. now)
  local all = redis.call('HGETALL', KEYS[2])
  local alive, ru, rc, lost_usd, lost_calls = {}, 0, 0, 0, 0
  for i = 1, #all, 2 do
    local f = split(all[i + 1])
    local r = f[3]
    if alive[r] == nil then alive[r] = redis.call('ZSCORE', KEYS[3], r) ~= false end
    if alive[r] then
      ru = ru + tonumber(f[1]); rc = rc + tonumber(f[2])
    else
      redis.call('HDEL', KEYS[2], all[i])
      redis.call('HSET', KEYS[4], all[i], f[1] .. ' ' .. f[2])
      lost_usd = lost_usd + tonumber(f[1]); lost_calls = lost_calls + tonumber(f[2])
    end
  end
  if lost_calls > 0 or lost_usd > 0 then
    redis.call('HINCRBY', KEYS[1], 'uncertain', int(lost_usd))
    redis.call('HINCRBY', KEYS[1], 'calls', int(lost_calls))
  end
  return ru, rc
end
"""

# ARGV: id, usd, calls, replica, ttl_ms
_RESERVE = """
local ru, rc = sweep(ARGV[4], tonumber(ARGV[5]))
if redis.call('HEXISTS', KEYS[2], ARGV[1]) == 1 then return 1 end
local b = redis.call('HMGET', KEYS[1], 'limit_usd', 'limit_calls', 'spent', 'uncertain', 'calls')
local lu, lc = num(b[1]), num(b[2])
local spent, uncertain, made = num(b[3]) or 0, num(b[4]) or 0, num(b[5]) or 0
local usd, calls = tonumber(ARGV[2]), tonumber(ARGV[3])
if (lu and spent + uncertain + ru + usd > lu) or (lc and made + rc + calls > lc) then
  redis.call('HINCRBY', KEYS[1], 'refused', 1)
  return 0
end
redis.call('HSET', KEYS[2], ARGV[1], ARGV[2] .. ' ' .. ARGV[3] .. ' ' .. ARGV[4])
return 1
"""

# ARGV: id, mode (settle|uncertain|charge|release), usd, calls, in, out, cache_write, cache_read
_SETTLE = """
local now = now_ms()
redis.call('ZREMRANGEBYSCORE', KEYS[5], '-inf', now - KEEP_MS)
if redis.call('ZSCORE', KEYS[5], ARGV[1]) then return 0 end
redis.call('ZADD', KEYS[5], now, ARGV[1])
local held = redis.call('HGET', KEYS[2], ARGV[1])
local worst = 0
if held then
  redis.call('HDEL', KEYS[2], ARGV[1])
  worst = tonumber(split(held)[1])
else
  local o = redis.call('HGET', KEYS[4], ARGV[1])
  if o then  -- counted as a dead replica's: take that back, then count what happened
    redis.call('HDEL', KEYS[4], ARGV[1])
    local f = split(o)
    worst = tonumber(f[1])
    redis.call('HINCRBY', KEYS[1], 'uncertain', int(-worst))
    redis.call('HINCRBY', KEYS[1], 'calls', int(-tonumber(f[2])))
  end
end
local mode = ARGV[2]
if mode == 'release' then return 1 end
if mode == 'uncertain' then
  redis.call('HINCRBY', KEYS[1], 'uncertain', int(math.max(worst, tonumber(ARGV[3]))))
else
  redis.call('HINCRBY', KEYS[1], 'spent', ARGV[3])
end
redis.call('HINCRBY', KEYS[1], 'calls', ARGV[4])
redis.call('HINCRBY', KEYS[1], 'input_tokens', ARGV[5])
redis.call('HINCRBY', KEYS[1], 'output_tokens', ARGV[6])
redis.call('HINCRBY', KEYS[1], 'cache_write_tokens', ARGV[7])
redis.call('HINCRBY', KEYS[1], 'cache_read_tokens', ARGV[8])
return 1
""".replace("KEEP_MS", str(SETTLED_KEEP_MS))

_FIELDS = (
    "limit_usd",
    "limit_calls",
    "spent",
    "uncertain",
    "calls",
    "refused",
    "input_tokens",
    "output_tokens",
    "cache_write_tokens",
    "cache_read_tokens",
)

# ARGV: replica, ttl_ms
_STATE = """
local ru, rc = sweep(ARGV[1], tonumber(ARGV[2]))
local b = redis.call('HMGET', KEYS[1], FIELDS)
for i = 1, #b do if b[i] == false then b[i] = '' end end
b[#b + 1] = int(ru); b[#b + 1] = int(rc)
return b
""".replace("FIELDS", ", ".join(f"'{name}'" for name in _FIELDS))

# ARGV: set_usd (0|1), usd ('' = none), set_calls (0|1), calls ('' = none), reset (0|1)
_UPDATE = """
if ARGV[1] == '1' then redis.call('HSET', KEYS[1], 'limit_usd', ARGV[2]) end
if ARGV[3] == '1' then redis.call('HSET', KEYS[1], 'limit_calls', ARGV[4]) end
if ARGV[5] == '1' then
  for _, name in ipairs({'spent', 'uncertain', 'calls', 'refused', 'input_tokens',
                         'output_tokens', 'cache_write_tokens', 'cache_read_tokens'}) do
    redis.call('HSET', KEYS[1], name, 0)
  end
  redis.call('DEL', KEYS[4])  -- their uncertain spend is zeroed: a late settle counts afresh
end
return 1
"""

# ARGV: the environment's usd and calls ('' = none). They win when they changed since they
# were last applied; limits set with PUT /budget survive restarts with the same environment.
_APPLY = """
local b = redis.call('HMGET', KEYS[1], 'env_limit_usd', 'env_limit_calls')
if (b[1] or '') ~= ARGV[1] or (b[2] or '') ~= ARGV[2] then
  redis.call('HSET', KEYS[1], 'limit_usd', ARGV[1], 'limit_calls', ARGV[2],
             'env_limit_usd', ARGV[1], 'env_limit_calls', ARGV[2])
  return 1
end
return 0
"""


def nano(usd: float) -> int:
    """USD → nano-USD, rounded to the nearest."""
    return round(usd * NANO)


def nano_up(usd: float) -> int:
    """USD → nano-USD, rounded up (a worst case must not shrink); float noise is ignored."""
    return math.ceil(round(usd * NANO, 3))


def _limit(value: float | int | None, scale: int) -> str:
    return "" if value is None else str(round(value * scale))


class RedisBudgetLedger:
    """Limits in calls and USD, shared through the store by every replica (a
    :class:`~oracle_service.budget.protocol.Ledger`)."""

    def __init__(
        self, store: RedisStore, limit_usd: float | None = None, limit_calls: int | None = None
    ) -> None:
        """Nothing is sent yet: the environment's limits are applied before the first
        reservation or read, once Redis answers (a replica starts while Redis is away)."""
        self.store = store
        self.where = f"the budget ledger in {store.where}"
        self.keys = [
            key("budget"),
            key("budget", "reservations"),
            key("replicas"),
            key("budget", "orphaned"),
            key("budget", "settled"),
        ]
        self._reserve = store.script(_PRELUDE + _RESERVE)
        self._settle = store.script(_PRELUDE + _SETTLE)
        self._state = store.script(_PRELUDE + _STATE)
        self._update = store.script(_UPDATE)
        self._apply = store.script(_APPLY)
        self._env = [_limit(limit_usd, NANO), _limit(limit_calls, 1)]
        self._env_applied = False
        self.backlog = Backlog(store, "budget ledger")
        self._writing: set[asyncio.Future[None]] = set()  # settlements under way (shielded)
        store.start_heartbeat()

    def _ttl(self) -> str:
        return str(int(self.store.heartbeat_s * 1000))

    async def _apply_configured_limits(self) -> None:
        if self._env_applied:
            return
        await self.store.arun(
            "applying the configured limits",
            lambda c: self._apply(keys=self.keys, args=self._env, client=c),
        )
        self._env_applied = True

    async def reserve(self, usd: float, calls: int = 1) -> Reservation | None:
        """Reserve a call's worst case; None (and the refusal counted) when it does not fit.
        Raises StoreUnavailable when Redis does not answer or refuses to write (full memory, a
        read-only replica): then no call may go out."""
        if usd < 0 or calls < 0:
            raise ValueError(f"cannot reserve negative amounts ({usd} USD, {calls} calls)")
        await self._apply_configured_limits()
        rid = secrets.token_hex(12)
        worst = nano_up(usd)
        args = [rid, str(worst), str(calls), self.store.replica, self._ttl()]
        try:
            made = await self.store.arun(
                "a reservation", lambda c: self._reserve(keys=self.keys, args=args, client=c)
            )
        except StoreRefused:
            raise  # refused at its first write: nothing to release
        except (StoreUnavailable, asyncio.CancelledError):
            # Redis may have applied it before the connection dropped (or the caller stopped
            # waiting): release it, now or when Redis is back.
            self.backlog.add(f"release of {rid}", self._command(rid, "release"))
            raise
        if not made:
            return None
        return Reservation(id=rid, usd=worst / NANO, calls=calls)

    def _command(
        self, rid: str, mode: str, usd: int = 0, calls: int = 0, usage: Usage = NO_USAGE
    ) -> Callable[[Client], Awaitable[object]]:
        args = [
            rid,
            mode,
            str(usd),
            str(calls),
            str(usage.input_tokens),
            str(usage.output_tokens),
            str(usage.cache_write_tokens),
            str(usage.cache_read_tokens),
        ]
        return lambda c: self._settle(keys=self.keys, args=args, client=c)

    async def _write(self, what: str, command: Callable[[Client], Awaitable[object]]) -> None:
        """Run ``command`` now, or keep it for when Redis is back: a settlement is never lost
        while this process lives, and never raises into the LLM link; shielded, it runs to its
        end when the caller is cancelled (a call cancelled mid-request settles as it stops)."""

        async def write() -> None:
            if len(self.backlog):  # keep the order: nothing overtakes what waits
                self.backlog.add(what, command)
                return
            try:
                await self.store.arun(what, command)
            except StoreUnavailable:
                self.backlog.add(what, command)

        writing = asyncio.ensure_future(write())
        self._writing.add(writing)
        writing.add_done_callback(self._writing.discard)
        await asyncio.shield(writing)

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
        calls = reservation.calls if calls is None else calls
        rid = str(reservation.id)
        if uncertain:
            command = self._command(rid, "uncertain", nano_up(reservation.usd), calls, usage)
        else:
            command = self._command(rid, "settle", nano(usd), calls, usage)
        await self._write(f"settlement of {rid}", command)

    async def charge(self, usd: float, usage: Usage = NO_USAGE, calls: int = 1) -> None:
        """Record spend that happened without a live reservation."""
        rid = secrets.token_hex(12)
        await self._write(f"charge {rid}", self._command(rid, "charge", nano(usd), calls, usage))

    async def release(self, reservation: Reservation) -> None:
        """Give a reservation back unused (the request was never sent)."""
        rid = str(reservation.id)
        await self._write(f"release of {rid}", self._command(rid, "release"))

    async def state(self) -> BudgetState:
        """The ledger as every replica sees it (raises StoreUnavailable when Redis is away)."""
        await self._apply_configured_limits()
        args = [self.store.replica, self._ttl()]
        row = await self.store.arun(
            "reading the budget", lambda c: self._state(keys=self.keys, args=args, client=c)
        )
        values = [v.decode() if isinstance(v, bytes) else str(v) for v in row]
        field = dict(zip((*_FIELDS, "reserved_usd", "reserved_calls"), values, strict=True))

        def count(name: str) -> int:
            return int(field[name] or 0)

        return BudgetState(
            limit_usd=count("limit_usd") / NANO if field["limit_usd"] else None,
            limit_calls=count("limit_calls") if field["limit_calls"] else None,
            spent_usd=count("spent") / NANO,
            reserved_usd=count("reserved_usd") / NANO,
            uncertain_usd=count("uncertain") / NANO,
            calls=count("calls"),
            reserved_calls=count("reserved_calls"),
            refused=count("refused"),
            usage=Usage(
                count("input_tokens"),
                count("output_tokens"),
                count("cache_write_tokens"),
                count("cache_read_tokens"),
            ),
        )

    async def update(
        self,
        limit_usd: float | Unset | None = UNSET,
        limit_calls: int | Unset | None = UNSET,
        reset: bool = False,
    ) -> BudgetState:
        """Change the limits (None = unlimited) and/or zero the spend and counters, for every
        replica at once."""
        await self._apply_configured_limits()
        args = [
            "0" if isinstance(limit_usd, Unset) else "1",
            "" if isinstance(limit_usd, Unset) else _limit(limit_usd, NANO),
            "0" if isinstance(limit_calls, Unset) else "1",
            "" if isinstance(limit_calls, Unset) else _limit(limit_calls, 1),
            "1" if reset else "0",
        ]
        await self.store.arun(
            "changing the budget", lambda c: self._update(keys=self.keys, args=args, client=c)
        )
        return await self.state()

    async def aclose(self) -> None:
        """Replay what waits (a few seconds at most); the store is closed by its owner."""
        if self._writing:
            await asyncio.gather(*self._writing, return_exceptions=True)
        await self.backlog.aclose()
