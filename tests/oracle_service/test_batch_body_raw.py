"""The batch reader's raw way (``batch_body._read_raw``: each observation's kinematics kept as
their JSON, the numbers of the whole batch decoded at once) against the exact decode it gives a
batch up to (``batch_body._read_light``), on the surrogate benchmark's first batch and on
random and edge bodies (numbers spelled every way JSON allows, whitespace inside the arrays,
rows of other shapes, values that are not numbers): where the light read takes a body, the raw
one takes it too, with the same items and, to the bit, the same numbers; where only the raw one
does, a number is out of range and the batch goes the contract's way; and ``read_batch``
answers every body, refusals included, as the contract does. In process: no server."""

from __future__ import annotations

import json
import random
from typing import Any

import msgspec
import numpy as np
import pytest

from oracle_service.contract.schemas import MAX_ABS_VALUE
from oracle_service.http import batch_body
from oracle_service.http.batch_body import read_batch
from tests.oracle_service.test_batch_body import _contract, _outcome
from tests.surrogate.test_batch_stacked import random_body

#: Spellings of numbers at the parsers' edges: (spelling, whether the contract takes it).
EDGES = [
    ("-0", True), ("-0.0", True), ("0", True), ("0e5", True), ("-0e-5", True), ("1E2", True),
    ("1e+2", True), ("2.5E-3", True), ("25", True), ("-100000", True), ("100000.0", True),
    ("5e-400", True), ("-5e-400", True), ("4.9406564584124654e-324", True),
    ("2.2250738585072011e-308", True), ("0.1000000000000000055511151231257827", True),
    ("123456789012345678901234567890e-25", True), ("99999.99999999999999", True),
    ("100000.00000000000001", True), ("1e308", False), ("1e400", False), ("-1e400", False),
    ("100000.0001", False), ("123456789012345678901234567890", False),
]  # fmt: skip

#: Kinematics, or a part of them, that are not 1 to 15 rows of five numbers; "R" is a valid
#: row's text.
ANOMALIES = [
    "[]", "[[]]", "[R, []]", "[[1, 2, 3, 4]]", "[[1, 2, 3, 4, 5, 6]]", "[R, [1, 2, 3, 4, 5, 6]]",
    "[[1, 2, 3, 4], [5, 6, 7, 8, 9, 0]]", "[[1, [2], 3, 4, 5]]", "[[[1, 2, 3, 4, 5]]]",
    "[1, 2, 3, 4, 5]", "[R, 6]", "[6, R]", "[[1, true, 3, 4, 5]]", "[[1, null, 3, 4, 5]]",
    '[[1, "2", 3, 4, 5]]', '[[1, "", 3, 4, 5]]', '[["[;]", 0, 0, 0, 0]]', '[R, ";"]',
    '[[1, {"a": 1}, 3, 4, 5]]', "[[1, [], 3, 4, 5]]", "null", "true", "1", '"[[1,2,3,4,5]]"',
    '{"rows": [R]}', "[R, R, R, R, R, R, R, R, R, R, R, R, R, R, R, R]", "[[1, 2, 3, 4, 5,]]",
    "[[1, 2, 3, 4, NaN]]", "[[1, 2, 3, 4, Infinity]]", "[[1, 2, 3, 4, 01]]", "[[1, 2, 3, 4, +1]]",
    "[[1, 2, 3, 4, .5]]", "[[1, 2, 3, 4, 5.]]", "[[1, 2, 3, 4, 5e]]", "[[1, 2, 3, 4, -]]",
    "[[1, 2, 3, 4, 5 6]]", "[[1, 2, 3, 4, 0x5]]", "[[1,, 3, 4, 5]]", "[[1 2, 3, 4, 5, 6]]",
]  # fmt: skip

_WHITESPACE = ["", "", " ", "\n", "\t", "\r\n", "  \n  "]


def _spell(rng: random.Random, value: float) -> str:
    """``value`` spelled one of the ways JSON allows, each read as the same float."""
    way = rng.random()
    if way < 0.4:
        return repr(value)
    if way < 0.6:
        return f"{value:.17e}".replace("e", rng.choice(["e", "E"]))
    if way < 0.7 and value.is_integer() and value != 0.0:
        return str(int(value))
    if way < 0.8:
        return f"{value:.25g}"
    return json.dumps(value)


def _kinematics(rng: random.Random, rows: list[list[float]]) -> str:
    """``rows`` as JSON text, numbers spelled at random and whitespace anywhere JSON allows
    it, sometimes an edge spelling instead of a number (which may make the item invalid)."""

    def space() -> str:
        return rng.choice(_WHITESPACE)

    def number(value: float) -> str:
        if rng.random() < 0.03:
            return rng.choice(EDGES)[0]
        return _spell(rng, float(value))

    texts = ["[" + ",".join(space() + number(v) + space() for v in row) + "]" for row in rows]
    return "[" + space() + ("," + space()).join(texts) + space() + "]"


def _item(rng: random.Random, anomaly: bool) -> str:
    body = random_body(rng)
    rows = body.pop("kinematics")
    text = _kinematics(rng, rows)
    if anomaly:
        row = "[" + ", ".join(repr(float(v)) for v in rows[-1]) + "]"
        text = rng.choice(ANOMALIES).replace("R", row)
    # The fields in any order (the kinematics first, last or between), as a client may write.
    fields = [f"{json.dumps(k)}: {json.dumps(v)}" for k, v in body.items()]
    fields.append('"kinematics":' + text)
    rng.shuffle(fields)
    return "{" + ", ".join(fields) + "}"


def _random_bodies(count: int, seed: int) -> list[bytes]:
    """``count`` batches of 1 to 24 items; most items valid, one batch in three with an item
    whose kinematics are an anomaly."""
    rng = random.Random(seed)
    bodies = []
    for _ in range(count):
        size = rng.randint(1, 24)
        broken = rng.randrange(size) if rng.random() < 0.35 else -1
        items = [_item(rng, k == broken) for k in range(size)]
        bodies.append(('{"items":[' + ",".join(items) + "]}").encode())
    return bodies


def _benchmark_bodies() -> list[bytes]:
    """The surrogate benchmark's first batch of 256 (its bodies' prefix: the same driving)."""
    from benchmarks._util import observations

    items = observations(256, seed=17, last_action=None)
    return [json.dumps({"items": items}, separators=(",", ":")).encode()]


def _fields(items: Any) -> list[dict[str, Any]]:
    return [
        {k: v for k, v in msgspec.structs.asdict(item).items() if k != "kinematics"}
        for item in items
    ]


def _compare(body: bytes) -> str:
    """The raw read of ``body`` against the light one (the module docstring); which of them
    took it: "both", "raw" (a number out of range) or "neither"."""
    raw = batch_body._read_raw(body)
    light = batch_body._read_light(body)
    assert _outcome(read_batch, body) == _outcome(_contract, body)
    if light is not None:
        assert raw is not None, "the raw read gave up a body the light read takes"
        assert raw[1] == light[1]
        assert raw[2].dtype == light[2].dtype == np.float64
        assert raw[2].tobytes() == light[2].tobytes()  # bit for bit, zeros' signs included
        assert _fields(raw[0]) == _fields(light[0])
        return "both"
    if raw is not None:
        assert not bool((np.abs(raw[2]) <= MAX_ABS_VALUE).all())
        assert batch_body._fast(body) is None  # the contract's way
        return "raw"
    return "neither"


@pytest.fixture(autouse=True)
def _numpy_loaded() -> None:
    import oracle_service.domain.features  # noqa: F401 - the reader's fast way needs numpy


@pytest.mark.slow  # highway-env drives 256 steps
def test_the_benchmarks_batch_is_read_the_raw_way_to_the_same_numbers() -> None:
    (body,) = _benchmark_bodies()
    assert _compare(body) == "both"
    raw = batch_body._read_raw(body)
    assert raw is not None and len(raw[0]) == 256


def test_random_and_edge_bodies_read_the_raw_way_as_the_light_way() -> None:
    taken = {"both": 0, "raw": 0, "neither": 0}
    for i, body in enumerate(_random_bodies(500, seed=11)):
        try:
            taken[_compare(body)] += 1
        except AssertionError as exc:
            raise AssertionError(f"body {i}: {body[:400]!r}") from exc
    # Each way is taken, often: valid batches, ranges, anomalies.
    assert taken["both"] > 30 and taken["raw"] > 30 and taken["neither"] > 200, taken


@pytest.mark.parametrize("spelling", [s for s, _ in EDGES])
def test_each_edge_spelling_is_read_as_the_light_way_reads_it(spelling: str) -> None:
    """Each number at the parsers' edges, as every field of a row: the raw read takes it as the
    light read does (in range) or leaves it to the range check (out of it), and read_batch
    answers as the contract does."""
    valid = dict(EDGES)[spelling]
    for column in range(5):
        row = ["1.0", "0.0", "4.0", "25.0", "0.0"]
        row[column] = spelling
        item = '{"env": "highway", "kinematics": [[R], [0, 0, 0, 0, 0]]}'
        item = item.replace("R", ", ".join(row))
        body = ('{"items": [' + item + "]}").encode()
        taken = _compare(body)
        assert (taken == "both") if valid else (taken in ("raw", "neither")), (column, taken)


@pytest.mark.parametrize("anomaly", ANOMALIES)
def test_each_anomaly_is_given_up_to_the_light_read(anomaly: str) -> None:
    """No anomaly is read the raw way; the answer, a refusal, is the contract's."""
    row = "[1.0, 0.0, 4.0, 25.0, 0.0]"
    good = '{"env": "highway", "kinematics": [%s]}'.replace("%s", row)
    bad = '{"env": "highway", "kinematics": %s}'.replace("%s", anomaly.replace("R", row))
    body = ('{"items": [' + ",".join([good, bad, good]) + "]}").encode()
    assert batch_body._read_raw(body) is None
    assert _compare(body) == "neither"
    assert _outcome(read_batch, body)[0] != "ok"


def test_whitespace_inside_the_arrays_and_repeated_keys_are_read_as_before() -> None:
    row = "[ 1.0 ,\n0.0,\t4.0 ,25.0\r\n, -0.0 ]"
    items = [
        '{"env": "highway", "kinematics": [\n  %s\n]}',
        '{"env": "highway", "kinematics": [[0, 0, 0, 0, 0]], "kinematics": [%s, %s]}',
        '{"kinematics": [%s], "env": "highway", "lanes_count": 4, "lanes_count": 3}',
    ]
    items = [item.replace("%s", row) for item in items]
    body = ('{"items": [' + ",".join(items) + "]}").encode()
    assert _compare(body) == "both"
    raw = batch_body._read_raw(body)
    assert raw is not None and raw[1] == [1, 2, 1]
