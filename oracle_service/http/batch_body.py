"""A ``POST /recommend/batch`` body read the fast way: the same answer as
``validate_body(body, BatchRequest)`` (:mod:`oracle_service.contract.body`), for a fraction of
its CPU.

Strict validation of a batch spends most of its time on each observation's kinematics: every
number is checked against its constraints one at a time, and the Python validators of
:class:`~oracle_service.contract.schemas.Observation` walk every row again (the presence of each,
each row's lane). :func:`read_batch` decodes the body instead with msgspec into a *light* copy
of the contract (:class:`_LightObservation`): every field as ``Observation`` declares it (types,
strictness, lengths and ranges: 1 to 15 rows of five numbers each, every number within
``MAX_ABS_VALUE``; no string for a number, no boolean for one; a repeated key last-wins, as in
the contract's reader), none of its validators. A row is read as one object the garbage
collector does not track (:class:`_Row`, five numbers, no more, no fewer), and the rows of the
batch go at once into the ``[N, 15, 5]`` array the surrogate's features read
(:class:`~oracle_service.domain.features.Batch`).

Before that light read, :func:`_read_raw` tries a faster one of the same numbers: each
observation's ``kinematics`` is kept as its raw JSON (``msgspec.Raw``, the JSON already checked
by the decoder), the other fields are decoded as the light copy decodes them. The kinematics
of the whole batch are then read at once, in C: their *skeleton* (the bytes left once the
characters a JSON number is spelled with, and whitespace, are taken out) must be that of 1 to
15 rows of five values (``[[,,,,],[,,,,]]``: only numbers consist of those characters alone),
and the numbers, the brackets taken out, are decoded by msgspec as one ``list[float]``: the
same parser, for the same type, as the light read's, so the same floats, to the bit (ints and
``-0`` included). Anything else (a string, ``true``, ``null``, an object, a row of another
width, no rows, more than 15) makes it give the batch up to the light read, whose answer is
today's, refusals included. Its numbers are unbounded (the range is checked below, on the
array, as the light read's would refuse them). It then checks what it left out over the whole
batch at once, on that array:

* every number finite and within ``MAX_ABS_VALUE`` (again, on the array);
* presences 0 or 1, the ego's 1 (``Observation._check_rows``);
* the lanes (``Observation._check_lanes``): a roundabout's ``ego_lane`` and ``vehicle_lanes``,
  ``ego_lane`` below the road's lanes, one lane per row that is a lane of the road (-1 only for
  padding), ``ego_lane`` equal to ``vehicle_lanes[0]``, and on the highway every present vehicle
  where its lane says (the floating-point operations of ``_highway_lanes_agree``, in its order).

A body that passes all of them is valid: its observations are a
:class:`~oracle_service.domain.stacked.Stacked` (the arrays, and each observation built as
validation builds it, the light copy's values, which are the contract's: the same types, values
and fields set, only when something reads it; a batch the surrogate answers builds none).
Any doubt, whatever it is, sends the body through ``validate_body`` with the contract's
own model: a refused body is told exactly what it was told before, status, locations and
messages (tests/oracle_service/test_batch_body.py holds the two paths to the same answer on the
contract's recorded bodies, and on numbers, repeated keys and spellings at the parsers' edges;
tests/oracle_service/test_batch_body_raw.py holds the raw read to the light one's numbers, bit for
bit, on the benchmark's bodies and on random and edge ones).
The fast path needs numpy, and takes it only where it is loaded already (a surrogate's model
loads it); until then every body takes the contract's way.
"""

from __future__ import annotations

import sys
from collections.abc import Sequence
from dataclasses import dataclass
from itertools import chain
from struct import pack_into as _pack_into
from typing import TYPE_CHECKING, Annotated, Any

import msgspec
from msgspec import UNSET, Meta, Struct, UnsetType

from oracle_service.contract.body import validate_body
from oracle_service.contract.schemas import (
    ACTION_NAMES,
    DEFAULT_LANES,
    LANE_TOLERANCE,
    LANE_WIDTH,
    MAX_ABS_VALUE,
    MAX_BATCH,
    MAX_LANES,
    MAX_ROWS,
    ROW_WIDTH,
    ActionName,
    BatchRequest,
    EnvName,
    Observation,
    PromptVariant,
)

if TYPE_CHECKING:
    from numpy.typing import NDArray

_BOM = b"\xef\xbb\xbf"
_flat = chain.from_iterable
#: A lane index the fast reader takes (the contract's own checks bound it by the road's lanes;
#: a larger one, which no int64 array holds, goes the contract's way).
_LANE_BOUND = 2**31

_new = Observation.__new__
_set = object.__setattr__


@dataclass(frozen=True, slots=True)
class ReadBatch:
    """A valid batch: its observations; where the fast path read it, a
    :class:`~oracle_service.domain.stacked.Stacked` (its arrays, each observation built as
    validation builds it when first read), else the contract's list of them."""

    items: Sequence[Observation]

    @property
    def rows(self) -> NDArray[Any] | None:
        """The kinematics stacked as ``features.Batch.rows`` stacks them ([N, 15, 5], zeros
        past an item's rows), where the fast path read the body."""
        items = self.items
        return None if isinstance(items, list) else items.rows  # type: ignore[attr-defined]


def read_batch(body: bytes) -> ReadBatch:
    """``body`` as a :class:`~oracle_service.contract.schemas.BatchRequest`'s items; what
    ``validate_body(body, BatchRequest)`` answers, refusals included (see the module)."""
    fast = _fast(body[3:] if body.startswith(_BOM) else body)
    if fast is not None:
        return ReadBatch(fast)
    return ReadBatch(validate_body(body, BatchRequest).items)


_Number = Annotated[float, Meta(ge=-MAX_ABS_VALUE, le=MAX_ABS_VALUE)]
_Lane = Annotated[int, Meta(ge=-_LANE_BOUND, le=_LANE_BOUND)]


class _Row(Struct, array_like=True, forbid_unknown_fields=True, gc=False):
    """A kinematics row, ``list[float]`` of five as the contract declares it (five numbers, no
    more, no fewer, each within its range), read as one object that the garbage collector
    does not track (a list per row made a third of the read's CPU, in collections)."""

    presence: _Number
    x: _Number
    y: _Number
    vx: _Number
    vy: _Number


class _LightObservation(Struct, forbid_unknown_fields=True, gc=False):
    """``Observation`` as msgspec types: every field as it declares it (its rows' lengths and
    numbers' range included) but none of its validators; a field the body leaves out is
    ``UNSET``, so that the fields set are known."""

    env: EnvName
    kinematics: Annotated[list[_Row], Meta(min_length=1, max_length=MAX_ROWS)]
    lanes_count: Annotated[int, Meta(ge=1, le=MAX_LANES)] | UnsetType | None = UNSET
    ego_lane: Annotated[int, Meta(ge=0, lt=MAX_LANES)] | UnsetType | None = UNSET
    vehicle_lanes: Annotated[list[_Lane], Meta(max_length=MAX_ROWS)] | UnsetType | None = UNSET
    last_action: ActionName | UnsetType | None = UNSET
    prompt: PromptVariant | UnsetType = UNSET


class _LightBatch(Struct, forbid_unknown_fields=True, gc=False):
    items: Annotated[list[_LightObservation], Meta(min_length=1, max_length=MAX_BATCH)]


class _RawObservation(Struct, forbid_unknown_fields=True, gc=False):
    """``_LightObservation`` with its kinematics left as their JSON (:func:`_read_raw`)."""

    env: EnvName
    kinematics: msgspec.Raw
    lanes_count: Annotated[int, Meta(ge=1, le=MAX_LANES)] | UnsetType | None = UNSET
    ego_lane: Annotated[int, Meta(ge=0, lt=MAX_LANES)] | UnsetType | None = UNSET
    vehicle_lanes: Annotated[list[_Lane], Meta(max_length=MAX_ROWS)] | UnsetType | None = UNSET
    last_action: ActionName | UnsetType | None = UNSET
    prompt: PromptVariant | UnsetType = UNSET


class _RawBatch(Struct, forbid_unknown_fields=True, gc=False):
    items: Annotated[list[_RawObservation], Meta(min_length=1, max_length=MAX_BATCH)]


if (
    list(_LightObservation.__struct_fields__) != list(Observation.model_fields)
    or list(_RawObservation.__struct_fields__) != list(Observation.model_fields)
    or list(_LightBatch.__struct_fields__) != list(BatchRequest.model_fields)
    or list(_RawBatch.__struct_fields__) != list(BatchRequest.model_fields)
    or len(_Row.__struct_fields__) != ROW_WIDTH
):  # pragma: no cover - a contract edit
    raise ImportError("the batch body's light types no longer mirror the contract")
_decode = msgspec.json.Decoder(_LightBatch).decode
_decode_raw = msgspec.json.Decoder(_RawBatch).decode
_decode_numbers = msgspec.json.Decoder(list[float]).decode
#: What a JSON number is spelled with, and JSON's whitespace: taken out of the kinematics,
#: they leave their skeleton (the brackets, and a comma between two values).
_NUMBER_BYTES = b"0123456789+-.eE \t\n\r"
#: The skeleton of each number of rows of ``ROW_WIDTH`` values that ``kinematics`` may hold.
_SKELETONS = {
    b"[" + b",".join([b"[" + b"," * (ROW_WIDTH - 1) + b"]"] * rows) + b"]": rows
    for rows in range(1, MAX_ROWS + 1)
}
#: The batch's kinematics are joined by this byte (no skeleton holds it); it becomes a comma
#: between their numbers.
_APART = b";"
_COMMA = bytes.maketrans(_APART, b",")
_asdict = msgspec.structs.asdict
_astuple = msgspec.structs.astuple
#: What the decoder raises for a body it doubts (UnicodeDecodeError is a ValueError).
_DOUBTS = (msgspec.DecodeError, msgspec.ValidationError, ValueError)
_DEFAULTS = {
    name: field.get_default(call_default_factory=True)
    for name, field in Observation.model_fields.items()
    if not field.is_required()
}
_ACTION_INDEX = {name: j for j, name in enumerate(ACTION_NAMES)}


#: A batch's items as read, each observation's number of rows, and their rows' numbers, flat.
_Read = tuple[Sequence[Any], list[int], "NDArray[Any]"]


def _read_light(body: bytes) -> _Read | None:
    """The body as the light copy of the contract reads it (every number a Python float in a
    row struct, then copied into the array), or None where it doubts it."""
    import numpy as np

    try:
        items = _decode(body).items
    except _DOUBTS:
        return None
    kinematics = [item.kinematics for item in items]
    sizes = [len(k) for k in kinematics]
    count = sum(sizes) * ROW_WIDTH
    return items, sizes, np.fromiter(_flat(map(_astuple, _flat(kinematics))), np.float64, count)


def _read_raw(body: bytes) -> _Read | None:
    """What :func:`_read_light` reads, bit for bit, with every number of the batch decoded at
    once (the module docstring), but for numbers out of range, which it leaves to the checks
    on the array; None for anything else that is not rows of numbers."""
    import numpy as np

    try:
        items = _decode_raw(body).items
    except _DOUBTS:
        return None
    joined = _APART.join([item.kinematics for item in items])
    skeletons = joined.translate(None, _NUMBER_BYTES).split(_APART)
    sizes = list(map(_SKELETONS.get, skeletons))
    if len(sizes) != len(items) or None in sizes:
        return None
    try:
        numbers = _decode_numbers(b"[" + joined.translate(_COMMA, b"[]") + b"]")
    except _DOUBTS:
        return None
    rows: list[int] = sizes  # type: ignore[assignment]  # no None (checked)
    count = sum(rows) * ROW_WIDTH
    if len(numbers) != count:
        return None
    # The floats packed as C doubles (their bits), then viewed as the array: a third of what
    # numpy takes to read them from the list one by one.
    packed = bytearray(count * 8)  # writable, as the light read's array is
    _pack_into(f"{count}d", packed, 0, *numbers)
    return items, rows, np.frombuffer(packed, dtype=np.float64)


def _fast(body: bytes) -> Any:
    """The body's observations stacked (a ``Stacked``), or None where anything is in doubt."""
    # Only where numpy is loaded already (a surrogate's model loads it): never imported here,
    # on a request's path or its thread (see oracle_service.links.surrogate on such imports).
    if "oracle_service.domain.features" not in sys.modules:
        return None
    import numpy as np

    from oracle_service.domain.stacked import Stacked

    read = _read_raw(body) or _read_light(body)
    if read is None:
        return None
    items, sizes, flat = read
    n = len(items)
    total = sum(sizes)
    if total == n * MAX_ROWS:  # every item has all its rows
        rows = flat.reshape(n, MAX_ROWS, ROW_WIDTH)
    else:  # zeros past each item's rows
        counts = np.array(sizes, dtype=np.intp)
        rows = np.zeros((n, MAX_ROWS, ROW_WIDTH), dtype=np.float64)
        row = np.arange(total) - np.repeat(np.cumsum(counts) - counts, counts)
        rows[np.repeat(np.arange(n), counts), row] = flat.reshape(total, ROW_WIDTH)
    envs: list[str] = [item.env for item in items]
    lanes = [
        DEFAULT_LANES[env] if (count := item.lanes_count) is None or count is UNSET else count
        for item, env in zip(items, envs, strict=True)
    ]
    stated = [None if (e := item.ego_lane) is UNSET else e for item in items]
    listed = [None if (v := item.vehicle_lanes) is UNSET else v for item in items]
    ego_lane = _agrees(rows, envs, lanes, stated, listed, sizes)
    if ego_lane is None:
        return None
    index = _ACTION_INDEX
    last = [-1 if (a := item.last_action) is None or a is UNSET else index[a] for item in items]

    def make(k: int) -> Observation:
        """The ``k``-th observation as validation builds it (the light copy's values, which are
        the contract's, its kinematics the rows' numbers: the same floats)."""
        values = _asdict(items[k])  # the fields in Observation's order (checked above)
        values["kinematics"] = rows[k, : sizes[k]].tolist()
        if UNSET in values.values():
            fields_set = {name for name, value in values.items() if value is not UNSET}
            for name in values.keys() - fields_set:
                values[name] = _DEFAULTS[name]
        else:
            fields_set = set(values)
        observation = _new(Observation)
        _set(observation, "__dict__", values)
        _set(observation, "__pydantic_fields_set__", fields_set)
        _set(observation, "__pydantic_extra__", None)
        _set(observation, "__pydantic_private__", None)
        return observation

    return Stacked(
        rows,
        np.array(lanes, dtype=np.int64),
        np.array(last, dtype=np.int64),
        ego_lane,
        envs,
        make=make,
    )


def _agrees(
    rows: NDArray[Any],
    envs: list[str],
    lanes: list[int],
    stated: list[int | None],
    listed: list[list[int] | None],
    sizes: list[int],
) -> NDArray[Any] | None:
    """Whether every check the light model left out passes for every item (module docstring):
    the ego's lane as each item states it (``vehicle_lanes[0]``, else ``ego_lane``, else -1)
    where they do, else None."""
    import numpy as np

    if not bool((np.abs(rows) <= MAX_ABS_VALUE).all()):  # NaN and infinities fail too
        return None
    presence = rows[:, :, 0]
    if not bool(((presence == 0.0) | (presence == 1.0)).all() and (presence[:, 0] == 1.0).all()):
        return None
    n = len(envs)
    highway = np.array([env == "highway" for env in envs])
    if not highway.all() and any(
        stated[k] is None or listed[k] is None for k in np.flatnonzero(~highway).tolist()
    ):
        return None  # a roundabout needs both
    count = np.array(lanes, dtype=np.int64)
    has_list = np.array([v is not None for v in listed])
    stated_lane = np.array([-1 if e is None else e for e in stated], dtype=np.int64)
    has_stated = stated_lane >= 0  # ego_lane's constraint: None or 0..9
    if (has_stated & (stated_lane >= count)).any():
        return None
    if has_list.all():
        lists: list[list[int]] = listed  # type: ignore[assignment]  # no None (all listed)
    else:
        lists = [v if v is not None else [] for v in listed]
    listed_sizes = [len(v) for v in lists]
    if (has_list & (np.array(listed_sizes) != np.array(sizes))).any():
        return None
    if min(listed_sizes) == max(listed_sizes) == MAX_ROWS:
        vehicle = np.array(lists, dtype=np.int64)
    else:  # zeros past each list's end (and for an item without one)
        filled = [v + [0] * (MAX_ROWS - len(v)) for v in lists]
        vehicle = np.fromiter(_flat(filled), dtype=np.int64, count=n * MAX_ROWS)
        vehicle = vehicle.reshape(n, MAX_ROWS)
    ego_lane = np.where(has_list, vehicle[:, 0], stated_lane)  # -1 where neither says
    if (has_list & has_stated & (vehicle[:, 0] != stated_lane)).any():
        return None
    # Each listed lane a lane of the road; -1 (unknown) only for a padding row. Rows past an
    # item's own are zeros in both arrays, which pass.
    present = presence == 1.0
    if not bool(
        ((vehicle >= -1) & (vehicle < count[:, None]) & ~((vehicle == -1) & present)).all()
    ):
        return None
    if not highway.any():
        return ego_lane
    # Observation._highway_lanes_agree, its operations in its order, on the highway items.
    half = LANE_WIDTH / 2 + LANE_TOLERANCE
    top = (count - 1) * LANE_WIDTH + half
    ego_y = rows[:, 0, 2]
    own = (-half <= ego_y) & (ego_y <= top)
    off = ego_y - ego_lane * LANE_WIDTH
    own &= (ego_lane < 0) | ((-half <= off) & (off <= half))
    y = ego_y[:, None] + rows[:, 1:, 2]
    lane_off = y - vehicle[:, 1:] * LANE_WIDTH
    ok = np.where(
        has_list[:, None],
        (-half <= lane_off) & (lane_off <= half),
        (-half <= y) & (y <= top[:, None]),
    )
    others = (ok | ~present[:, 1:]).all(axis=1)
    return ego_lane if bool((own & others | ~highway).all()) else None
