"""The Lua scripts of the shared teacher queue (:mod:`oracle_service.teacher.redis`).

Each runs atomically in Redis on one clock, Redis's ``TIME`` (in ms), over the queue's keys
(``oracle:{tq}:...``, one hash tag: a Redis Cluster needs a script's keys in one slot). The
keys are passed in the order each script's comment gives; so are its arguments and its reply.

* :data:`OFFER`: one offer. It expires the stale in-flight entries, refuses a prompt already
  waiting or being asked (``duplicate``), refuses it when the queue is full and its least
  uncertain item is no less uncertain than the offer (``dropped``), and queues it: ``queued``,
  or ``evicted`` when it made room by evicting that item (the least uncertain, newest). Each
  outcome is counted.
* :data:`POP`: the next ask. It checks the pacing window (``wait`` and for how long), takes the
  most uncertain, oldest item (``empty`` when none), marks it being asked until its ask expires,
  and counts the start in the window, so two replicas never take the same item or pass the pace
  between them.
* :data:`STATS`: the view of ``GET /budget``: waiting, being asked, asks started in the
  window, and the counters.

A waiting item's member in ``prio`` is ``<15 digits>|<link>|<prompt_id>``: the digits are
:data:`SEQ_TOP` less a sequence number, so they fall as items arrive, and among equal scores
``ZPOPMAX`` takes the oldest while the lowest rank is the newest. Characters 17 onwards of a
member are the item's key in ``items`` and ``asking``.
"""

from __future__ import annotations

__all__ = ["OFFER", "POP", "SEQ_TOP", "STATS"]

#: Lua: ``now``, Redis's clock in ms, for the scripts below
NOW = "local t = redis.call('TIME') local now = t[1] * 1000 + math.floor(t[2] / 1000)\n"
SEQ_TOP = 999_999_999_999_999  # 15 digits, below 2^53: exact as a Lua number

# KEYS: prio, items, asking, seq, counts. ARGV: key, uncertainty, payload, capacity.
OFFER = (
    NOW
    + """
redis.call('ZREMRANGEBYSCORE', KEYS[3], '-inf', now)
if redis.call('HEXISTS', KEYS[2], ARGV[1]) == 1 or redis.call('ZSCORE', KEYS[3], ARGV[1]) then
  redis.call('HINCRBY', KEYS[5], 'duplicates', 1)
  return 'duplicate'
end
local u = tonumber(ARGV[2])
local outcome = 'queued'
if redis.call('HLEN', KEYS[2]) >= tonumber(ARGV[4]) then
  local worst = redis.call('ZRANGE', KEYS[1], 0, 0, 'WITHSCORES')
  if #worst == 0 or tonumber(worst[2]) >= u then
    redis.call('HINCRBY', KEYS[5], 'dropped', 1)
    return 'dropped'
  end
  redis.call('ZREM', KEYS[1], worst[1])
  redis.call('HDEL', KEYS[2], string.sub(worst[1], 17))
  redis.call('HINCRBY', KEYS[5], 'evicted', 1)
  outcome = 'evicted'
end
local seq = redis.call('INCR', KEYS[4])
local member = string.format('%015d', """
    + str(SEQ_TOP)
    + """ - seq) .. '|' .. ARGV[1]
redis.call('ZADD', KEYS[1], u, member)
redis.call('HSET', KEYS[2], ARGV[1], ARGV[3])
redis.call('HINCRBY', KEYS[5], 'queued', 1)
return outcome
"""
)

# KEYS: prio, items, asking, starts, counts, seq. ARGV: calls_per_window (0: no pace),
# window [ms], ask ttl [ms]. {'item', key, payload} | {'wait', ms} | {'empty'}.
POP = (
    NOW
    + """
redis.call('ZREMRANGEBYSCORE', KEYS[3], '-inf', now)
local limit, window = tonumber(ARGV[1]), tonumber(ARGV[2])
if limit > 0 then
  redis.call('ZREMRANGEBYSCORE', KEYS[4], '-inf', now - window)
  if redis.call('ZCARD', KEYS[4]) >= limit then
    local first = redis.call('ZRANGE', KEYS[4], 0, 0, 'WITHSCORES')
    return {'wait', tostring(tonumber(first[2]) + window - now)}
  end
end
local top = redis.call('ZPOPMAX', KEYS[1])
if #top == 0 then return {'empty'} end
local k = string.sub(top[1], 17)
local payload = redis.call('HGET', KEYS[2], k)
redis.call('HDEL', KEYS[2], k)
redis.call('ZADD', KEYS[3], now + tonumber(ARGV[3]), k)
redis.call('ZADD', KEYS[4], now, now .. ':' .. redis.call('INCR', KEYS[6]))
redis.call('PEXPIRE', KEYS[4], math.max(window, 1000))
redis.call('HINCRBY', KEYS[5], 'asked', 1)
return {'item', k, payload}
"""
)

# KEYS: items, asking, starts, counts. ARGV: window [ms].
STATS = (
    NOW
    + """
return {redis.call('HLEN', KEYS[1]), redis.call('ZCOUNT', KEYS[2], '(' .. now, '+inf'),
        redis.call('ZCOUNT', KEYS[3], '(' .. (now - tonumber(ARGV[1])), '+inf'),
        redis.call('HGETALL', KEYS[4])}
"""
)
