"""Lines of the oracle's distillation log for tests: a record as the oracle writes it, and every
kind of line that is not one (issue 27).

:func:`log_line` spells the record out field by field, as ``oracle_service.distill.LogRecord``
serialises it, rather than calling the writer, so that the tests pin the format the readers
must read (and the writer's own test checks that it writes exactly this).
"""

from __future__ import annotations

import json
import time
from typing import Any

from oracle_service.contract.schemas import ACTION_NAMES, Observation

TEACHER = "claude:test"


def log_line(
    body: dict[str, Any], action: int, model: str = TEACHER, ts: float | None = None
) -> dict[str, Any]:
    """The log record of the oracle's answer ``action`` to the request ``body``, decoded: the
    observation as the oracle read it (its optional fields ``null`` where not sent)."""
    observation = Observation.model_validate(body)
    return {
        "ts": time.time() if ts is None else float(ts),
        "prompt_id": "sha256:x",
        "model": model,
        "variant": observation.prompt,
        "observation": observation.model_dump(mode="json"),
        "action": action,
        "label": ACTION_NAMES[action],
        "rationale": None,
        "usage": {
            "input_tokens": 900,
            "output_tokens": 40,
            "cache_write_tokens": 0,
            "cache_read_tokens": 800,
        },
        "cost_usd": 0.001,
    }


def _json(record: dict[str, Any]) -> bytes:
    return json.dumps(record).encode()


GOOD = log_line({"env": "highway", "kinematics": [[1, 100, 4, 25, 0], [1, 30, 0, -5, 0]]}, 4)
DEEP = 200_000
BROKEN_OBSERVATION = "a valid action, kinematics of bad rows"

#: Every kind of line that is no record of the log, without its newline.
BAD_LINES: dict[str, bytes] = {
    "invalid UTF-8": b'{"a":"\xc3\x28"}',
    "nested 200,000 deep": b"[" * DEEP + b"]" * DEEP,
    "an object nested 200,000 deep": b'{"a":' * DEEP + b"1" + b"}" * DEEP,
    "a record whose rationale nests deep": _json(GOOD).replace(
        b'"rationale": null', b'"rationale": ' + b"[" * DEEP + b"]" * DEEP
    ),
    "not JSON": b"not json at all",
    "an empty line": b"",
    "not an object": b"[1, 2, 3]",
    "a number": b"42",
    "a field missing": _json({k: v for k, v in GOOD.items() if k != "model"}),
    "an unknown field": _json({**GOOD, "extra": 1}),
    "an action out of range": _json({**GOOD, "action": 7}),
    "an action as a string": _json({**GOOD, "action": "4"}),
    "a label that is not the action's": _json({**GOOD, "label": "IDLE"}),
    "a valid action, no kinematics": _json({**GOOD, "observation": {"env": "highway"}}),
    BROKEN_OBSERVATION: _json(
        {**GOOD, "observation": {"env": "highway", "kinematics": [[1, 100, 4]]}}
    ),
    "a valid action, lanes_count 0": _json(
        {**GOOD, "observation": {**GOOD["observation"], "lanes_count": 0}}
    ),
    "a valid action, an observation that is a string": _json({**GOOD, "observation": "broken"}),
    "a NaN": _json({**GOOD, "cost_usd": float("nan")}),
}
