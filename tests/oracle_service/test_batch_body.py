"""``read_batch`` (the batch route's fast reader) against ``validate_body(body, BatchRequest)``,
the contract's own way: on batches made of the contract test's 4,000 generated bodies (valid
ones, and ones that break each rule, many right at a lane's edge), both give the same
observations, or the same refusal (status, locations, messages). In process: no server."""

from __future__ import annotations

import json
import random
import sys
from typing import Any

import numpy as np
import pytest
from fastapi.exceptions import RequestValidationError

from oracle_service.contract.body import validate_body
from oracle_service.contract.schemas import BatchRequest
from oracle_service.domain.features import Batch
from oracle_service.errors import BatchTooLarge, BodyNotUTF8
from oracle_service.http import batch_body
from oracle_service.http.batch_body import read_batch
from tests.oracle_service.test_observation_contract import cases


def _outcome(read: Any, body: bytes) -> tuple[str, Any]:
    try:
        result = read(body)
    except RequestValidationError as exc:  # each error as the 422 body shows it
        return "422", [
            {
                **e,
                "input": repr(e["input"]),
                "ctx": {k: str(v) for k, v in e.get("ctx", {}).items()},
            }
            for e in exc.errors()
        ]
    except (BatchTooLarge, BodyNotUTF8) as exc:
        return type(exc).__name__, str(exc)
    items = result.items
    return "ok", [
        (o.model_dump_json(), repr(o), sorted(o.model_fields_set), type(o).__name__) for o in items
    ]


def _contract(body: bytes) -> Any:
    return validate_body(body, BatchRequest)


def _bodies() -> list[bytes]:
    """Every case alone, then batches of 2..40 consecutive cases (valid and broken mixed), a
    batch of only valid cases, written compactly and as json.dumps writes them."""
    texts = cases()
    bodies = [b'{"items": [%s]}' % t.encode() for t in texts]
    rng = random.Random(3)
    start = 0
    while start < len(texts):
        size = rng.randint(2, 40)
        bodies.append(b'{"items":[%s]}' % ",".join(texts[start : start + size]).encode())
        start += size
    return bodies


def test_the_fast_reader_answers_every_body_as_the_contract_does() -> None:
    bodies = _bodies()
    fast = 0
    for i, body in enumerate(bodies):
        expected = _outcome(_contract, body)
        assert _outcome(read_batch, body) == expected, f"body {i}: {body[:300]!r}"
        fast += batch_body._fast(body) is not None
    # The fast path is taken for the valid bodies (not every body sent the contract's way).
    valid = sum(_outcome(_contract, b)[0] == "ok" for b in bodies)
    assert fast == valid > 400


def test_the_rows_are_those_the_surrogate_would_stack() -> None:
    texts = cases()[:400]
    valid = [t for t in texts if _outcome(_contract, b'{"items":[%s]}' % t.encode())[0] == "ok"]
    body = b'{"items":[%s]}' % ",".join(valid).encode()
    read = read_batch(body)
    assert read.rows is not None
    stacked = Batch.of(read.items).rows
    assert read.rows.shape == stacked.shape == (len(valid), 15, 5)
    assert np.array_equal(read.rows, stacked)


@pytest.mark.parametrize(
    ("body", "status"),
    [
        (b'\xef\xbb\xbf{"items": [%s]}', "ok"),  # a BOM is skipped
        (b'{"items": [%s], "items": []}', "422"),  # last wins: an empty batch
        (b'{"items": [%s, %s]}', "ok"),
        (b'{"items": [%s]', "422"),  # not JSON
        (b'{"items": [%s], "x": 1}', "422"),
        (b'{"items": ["\xff"]}', "BodyNotUTF8"),
    ],
)
def test_the_body_rules_hold(body: bytes, status: str) -> None:
    one = json.dumps({"env": "highway", "kinematics": [[1.0, 0.0, 4.0, 25.0, 0.0]]}).encode()
    text = body.replace(b"%s", one)
    assert _outcome(read_batch, text)[0] == status
    assert _outcome(read_batch, text) == _outcome(_contract, text)


def test_a_batch_over_the_limit_is_413_before_any_item_is_read() -> None:
    one = json.dumps({"env": "highway", "kinematics": [[1.0, 0.0, 4.0, 25.0, 0.0]]})
    body = ('{"items": [' + ",".join([one] * 1025) + "]}").encode()
    with pytest.raises(BatchTooLarge):
        read_batch(body)


def test_numbers_the_contract_refuses_in_rows_go_the_contract_way() -> None:
    """NaN and infinities (which the JSON parser reads), and numbers out of range, are told
    what the contract tells them."""
    for bad in ("NaN", "Infinity", "-Infinity", "1e400", "100000.0001", "true", '"1"'):
        row = f"[1.0, {bad}, 4.0, 25.0, 0.0]"
        body = ('{"items": [{"env": "highway", "kinematics": [' + row + "]}]}").encode()
        expected = _outcome(_contract, body)
        assert expected[0] == "422", bad
        assert _outcome(read_batch, body) == expected, bad


def test_without_numpy_loaded_a_body_takes_the_contracts_way(
    monkeypatch: pytest.MonkeyPatch,
) -> None:
    """numpy is never imported on a request's path: until a model has loaded it, the reader is
    the contract's (the same items, no rows)."""
    one = json.dumps({"env": "highway", "kinematics": [[1.0, 0.0, 4.0, 25.0, 0.0]]})
    body = ('{"items": [' + one + "]}").encode()
    assert read_batch(body).rows is not None
    monkeypatch.delitem(sys.modules, "oracle_service.domain.features")
    read = read_batch(body)
    assert read.rows is None
    assert read.items == validate_body(body, BatchRequest).items


_BASE: dict[str, Any] = {
    "env": "highway",
    "lanes_count": 3,
    "ego_lane": 1,
    "vehicle_lanes": [1, 0, 2],
    "kinematics": [[1.0, 100.0, 4.0, 25.0, 0.0], [1.0, 20.0, -4.0, -2.0, 0.0], [0.0, 0, 0, 0, 0]],
}


def _broken(rule: str) -> dict[str, Any]:
    body = json.loads(json.dumps(_BASE))
    rows, lanes = body["kinematics"], body["vehicle_lanes"]
    if rule == "ego presence 0":
        rows[0][0] = 0.0
    elif rule == "presence 0.5":
        rows[1][0] = 0.5
    elif rule == "rows of 4 and 6":  # as many numbers as 2 rows of 5
        rows[1].append(0.0)
        rows[2].pop()
    elif rule == "16 rows":
        rows += [[0.0, 0, 0, 0, 0]] * 13
        lanes += [0] * 13
    elif rule == "no rows":
        rows.clear()
        body.pop("vehicle_lanes")
    elif rule == "a number over 1e5":
        rows[1][1] = 100000.5
    elif rule == "ego_lane beyond the road":
        body["ego_lane"], lanes[0] = 3, 3
    elif rule == "fewer lanes than rows":
        lanes.pop()
    elif rule == "lane -1 for a present row":
        lanes[1] = -1
    elif rule == "a lane beyond the road":
        lanes[1] = 3
    elif rule == "ego_lane against vehicle_lanes[0]":
        body["ego_lane"] = 2
    elif rule == "a vehicle in another lane than listed":
        rows[1][2] = 0.0  # lane 1, listed 0
    elif rule == "ego off its stated lane":
        body.pop("vehicle_lanes")
        rows[0][2] = 8.0
    elif rule == "a vehicle off the road":
        body.pop("vehicle_lanes")
        rows[1][2] = -7.0
    elif rule == "a roundabout without vehicle_lanes":
        body["env"], body["lanes_count"] = "roundabout", 3
        body.pop("vehicle_lanes")
    return body


@pytest.mark.parametrize(
    "rule",
    [
        "ego presence 0",
        "presence 0.5",
        "rows of 4 and 6",
        "16 rows",
        "no rows",
        "a number over 1e5",
        "ego_lane beyond the road",
        "fewer lanes than rows",
        "lane -1 for a present row",
        "a lane beyond the road",
        "ego_lane against vehicle_lanes[0]",
        "a vehicle in another lane than listed",
        "ego off its stated lane",
        "a vehicle off the road",
        "a roundabout without vehicle_lanes",
    ],
)
def test_each_rule_alone_is_refused_as_the_contract_refuses_it(rule: str) -> None:
    """Each rule broken alone, in an item between two valid ones: the fast reader doubts it
    and the contract's refusal follows (its location the middle item)."""
    good = json.dumps(_BASE)
    assert _outcome(read_batch, ('{"items": [' + good + "]}").encode())[0] == "ok"
    body = ('{"items": [' + ",".join([good, json.dumps(_broken(rule)), good]) + "]}").encode()
    assert batch_body._fast(body) is None
    expected = _outcome(_contract, body)
    assert expected[0] == "422" and all(e["loc"][:3] == ("body", "items", 1) for e in expected[1])
    assert _outcome(read_batch, body) == expected


def test_a_lane_no_int64_holds_is_refused_as_the_contract_refuses_it() -> None:
    """A lane index past any int64 (Python ints are unbounded) is doubted, not turned into an
    array (an OverflowError, a 500, before): the contract's refusal names the lane."""
    item = json.loads(json.dumps(_BASE))
    item["vehicle_lanes"][1] = 10**30
    body = json.dumps({"items": [_BASE, item]}).encode()
    expected = _outcome(_contract, body)
    assert expected[0] == "422" and expected[1][0]["loc"][:3] == ("body", "items", 1)
    assert _outcome(read_batch, body) == expected


def test_numbers_are_read_to_the_floats_the_contract_reads() -> None:
    """Spellings of numbers at the parsers' edges (signed zeros, underflow, more digits than a
    double holds, exponents) and 2,000 random long decimals: the same floats, to the sign of a
    zero (compared by the observations' JSON and repr), whichever reader reads them."""
    rng = random.Random(5)
    spelled = [
        "-0", "-0.0", "0e5", "5e-400", "-5e-400", "1E2", "1e+2", "2.5E-3", "99999.99999999999999",
        "0.1000000000000000055511151231257827", "123456789012345678901234567890e-25",
        "4.9406564584124654e-324", "2.2250738585072011e-308", "-100000", "100000.0",
    ]  # fmt: skip
    for _ in range(2000):
        digits = "".join(rng.choice("0123456789") for _ in range(rng.randint(1, 25)))
        spelled.append(f"{rng.choice(['', '-'])}{rng.randint(0, 99999)}.{digits}")
        spelled.append(f"{rng.randint(1, 9)}.{digits}e{rng.randint(-30, 4)}")
    rows = [f"[0, {a}, {b}, {c}, {d}]" for a, b, c, d in zip(*[iter(spelled)] * 4, strict=False)]
    bodies = []
    for start in range(0, len(rows), 14):
        kinematics = ", ".join(["[1, 0, 4, 25, 0]", *rows[start : start + 14]])
        bodies.append(f'{{"env": "highway", "kinematics": [{kinematics}]}}')
    body = ('{"items": [' + ",".join(bodies) + "]}").encode()
    expected = _outcome(_contract, body)
    assert expected[0] == "ok"
    assert batch_body._fast(body) is not None
    assert _outcome(read_batch, body) == expected


@pytest.mark.parametrize(
    "item",
    [
        '{"env": "highway", "lanes_count": "x", "lanes_count": 4, "kinematics": [%s]}',
        '{"env": "highway", "lanes_count": 4, "lanes_count": "x", "kinematics": [%s]}',
        '{"env": "roundabout", "env": "highway", "kinematics": [%s]}',
        '{"env": "highway", "kinematics": [[0, 0, 0, 0, 0]], "kinematics": [%s]}',
        '{"env": "highway", "prompt": null, "kinematics": [%s]}',
        '{"env": "highway", "last_action": null, "lanes_count": null, "kinematics": [%s]}',
        '{"env": "highway", "lanes_count": 4.0, "kinematics": [%s]}',
        '{"env": "highway", "lanes_count": true, "kinematics": [%s]}',
        '{"env": "high\\u0077ay", "kinematics": [%s]}',
        '{\n  "env" : "highway" ,\n  "kinematics" : [ %s ]\n}',
    ],
)
def test_repeated_keys_nulls_and_spellings_are_read_as_the_contract_reads_them(item: str) -> None:
    """Last wins, for a refused value too; null only where the contract allows it; no float or
    boolean for an integer; escapes and whitespace anywhere JSON allows them."""
    body = ('{"items": [' + item.replace("%s", "[1.0, 0.0, 4.0, 25.0, 0.0]") + "]}").encode()
    assert _outcome(read_batch, body) == _outcome(_contract, body)
