"""The feature vectors the surrogate classifier reads, computed for a whole batch at once.

Two feature sets, both for the highway (the surrogate passes on the roundabout):

* ``raw`` — the thesis's 50 features: presence, x, y, vx, vy of the first 10 rows of the
  observation, as the wire contract carries them (row 0 absolute, the others relative).
* ``scene`` — what :mod:`oracle_service.domain.scene` describes, as numbers: for the ego's lane and
  the lanes to its left and right, whether the lane exists, the nearest vehicle ahead (gap, relative
  speed, inverse time to collision, time headway) and the second one ahead, the nearest vehicle
  behind; the nearest vehicle in the ego's *path* (its lateral band now or one second ahead,
  which catches a car cutting in); the ego's speed, lane, offset from the lane centre and lateral
  speed; the last action, one-hot.

The module is the single definition shared by training (``surrogate/``) and serving (the
oracle's ``surrogate`` link): a model is only served when the names it was trained on equal
:data:`FEATURE_NAMES` of this version. It needs numpy, imported only when a surrogate is used,
so the service starts without it.

Conventions: gaps bumper to bumper in metres, speeds in m/s; "nobody there" is encoded as a gap of
:data:`FAR` metres with zero relative speed, so that every column is finite.
"""

from __future__ import annotations

from collections.abc import Sequence
from itertools import chain
from typing import TYPE_CHECKING, Any

import numpy as np

from oracle_service.contract.schemas import ACTION_NAMES, LANE_WIDTH, Observation
from oracle_service.domain.scene import (
    CORRIDOR_HALF_WIDTH,
    LANE_HORIZON,
    LATERAL_LOOKAHEAD,
    VEHICLE_LENGTH,
)

if TYPE_CHECKING:
    from numpy.typing import NDArray

FEATURE_VERSION = 1  # bump whenever a definition below changes
FEATURE_SETS = ("raw", "scene")
RAW_ROWS = 10  # the thesis's 10 x 5 observation
ROWS = 15  # the most rows a request may carry
FAR = 150.0  # [m] gap standing for "no vehicle observed"
MAX_HEADWAY = 10.0  # [s] time headways are capped here
MAX_SPEED = 40.0  # [m/s] "the lane allows any speed"

_chain = chain.from_iterable
_RAW_NAMES = tuple(f"v{i}_{f}" for i in range(RAW_ROWS) for f in ("presence", "x", "y", "vx", "vy"))
_LANES = (("left", -1), ("current", 0), ("right", 1))
_LANE_FIELDS = (
    "exists",
    "lead_gap",
    "lead_dv",
    "lead_inv_ttc",
    "lead_headway",
    "lead_drac",
    "lead2_gap",
    "lead2_dv",
    "speed",
    "follow_gap",
    "follow_dv",
    "follow_inv_ttc",
    "follow_headway",
    "follow_drac",
    "ahead",
)
_SCENE_NAMES = (
    "ego_speed",
    "ego_lane",
    "ego_offset",
    "ego_vy",
    "lanes_count",
    *(f"{lane}_{f}" for lane, _ in _LANES for f in _LANE_FIELDS),
    *(f"last_{name}" for name in (*ACTION_NAMES, "none")),
)
FEATURE_NAMES: dict[str, tuple[str, ...]] = {"raw": _RAW_NAMES, "scene": _SCENE_NAMES}
#: The column holding the ego's lane for the one-hot step, and the divisor that turns it into a
#: lane index (``v0_y`` is a lateral position in metres; ``ego_lane`` already is an index).
LANE_COLUMN: dict[str, tuple[str, float]] = {
    "raw": ("v0_y", LANE_WIDTH),
    "scene": ("ego_lane", 1.0),
}


_ACTION_INDEX: dict[str | None, int] = {name: j for j, name in enumerate(ACTION_NAMES)}


class Batch:
    """Observations stacked into arrays: ``rows`` [N, 15, 5] (zeros where a row is missing),
    ``lanes_count`` [N], ``last_action`` [N] (-1 for none)."""

    __slots__ = ("lanes_count", "last_action", "rows")

    def __init__(self, rows: NDArray[Any], lanes_count: NDArray[Any], last_action: NDArray[Any]):
        self.rows = rows
        self.lanes_count = lanes_count
        self.last_action = last_action

    def __len__(self) -> int:
        return int(self.rows.shape[0])

    @classmethod
    def of(cls, observations: Sequence[Observation], rows: NDArray[Any] | None = None) -> Batch:
        """The batch of ``observations``; ``rows``: their kinematics, already stacked as
        :meth:`from_records` stacks them (not stacked again)."""
        if rows is None:
            return cls.from_records(
                [o.kinematics for o in observations],
                [o.road_lanes for o in observations],
                [o.last_action for o in observations],
            )
        if rows.shape != (len(observations), ROWS, 5):
            raise ValueError(f"rows of shape {rows.shape} for {len(observations)} observations")
        index: dict[str | None, int] = _ACTION_INDEX
        return cls(
            rows,
            np.array([o.road_lanes for o in observations], dtype=np.int64),
            np.array([index.get(o.last_action, -1) for o in observations], dtype=np.int64),
        )

    @classmethod
    def from_records(
        cls,
        kinematics: Sequence[Sequence[Sequence[float]]],
        lanes_count: Sequence[int],
        last_action: Sequence[str | None],
    ) -> Batch:
        n = len(kinematics)
        rows = np.zeros((n, ROWS, 5), dtype=np.float64)
        counts = np.array([min(len(k), ROWS) for k in kinematics], dtype=np.intp)
        total = int(counts.sum())
        if total:  # every number of the batch converted at once, then each row put in place
            numbers = _chain(_chain(k[:ROWS] for k in kinematics))
            flat = np.fromiter(numbers, dtype=np.float64)
            if len(flat) != total * 5:  # only Observation's rows of five reach here
                raise ValueError("every kinematics row must have 5 numbers")
            flat = flat.reshape(total, 5)
            if total == n * ROWS:  # every observation has all its rows
                rows[:] = flat.reshape(n, ROWS, 5)
            else:
                item = np.repeat(np.arange(n), counts)
                row = np.arange(total) - np.repeat(np.cumsum(counts) - counts, counts)
                rows[item, row] = flat
        index = _ACTION_INDEX
        last = np.array([index.get(a, -1) if a else -1 for a in last_action], dtype=np.int64)
        return cls(rows, np.asarray(lanes_count, dtype=np.int64), last)


def features(batch: Batch, feature_set: str) -> NDArray[np.float64]:
    """The [N, len(FEATURE_NAMES[feature_set])] feature matrix of a batch."""
    if feature_set == "raw":
        return batch.rows[:, :RAW_ROWS, :].reshape(len(batch), RAW_ROWS * 5).copy()
    if feature_set == "scene":
        return _scene(batch)
    raise ValueError(f"unknown feature set {feature_set!r}; known: {', '.join(FEATURE_SETS)}")


def _lane_of(y: NDArray[Any], lanes: NDArray[Any]) -> NDArray[Any]:
    lane = np.floor(y / LANE_WIDTH + 0.5)
    return np.clip(lane, 0, (lanes - 1)[:, None] if lane.ndim == 2 else lanes - 1)


def _nearest(key: NDArray[Any], mask: NDArray[Any]) -> tuple[NDArray[Any], ...]:
    """Per row of the last axis: the column of the smallest ``key`` where ``mask`` and whether
    there is one, then the same for the second smallest."""
    masked = np.where(mask, key, np.inf)
    order = np.argsort(masked, axis=-1, kind="stable")[..., :2]
    picked = np.take_along_axis(masked, order, axis=-1)
    found = np.isfinite(picked)
    return order[..., 0], found[..., 0], order[..., 1], found[..., 1]


#: The lanes' shifts from the ego's, in the columns' order (_LANES), as a column for [3, N].
_SHIFTS = np.array([[float(shift)] for _, shift in _LANES])
_OWN = [shift for _, shift in _LANES].index(0)


def _scene(batch: Batch) -> NDArray[np.float64]:
    """The ``scene`` features: the three lanes' at once, each array [3, N, ...] by lane (the
    same operations, element by element, as a lane at a time: the same numbers)."""
    rows = batch.rows
    n = len(batch)
    lanes = batch.lanes_count
    ego = rows[:, 0, :]
    ego_y, ego_vx, ego_vy = ego[:, 2], ego[:, 3], ego[:, 4]
    ego_speed = np.hypot(ego_vx, ego_vy)
    ego_lane = _lane_of(ego_y, lanes)
    ar = np.arange(n)

    other = rows[:, 1:, :]
    present = other[:, :, 0] == 1.0
    dx, dy, dvx, dvy = other[:, :, 1], other[:, :, 2], other[:, :, 3], other[:, :, 4]
    speed = np.hypot(ego_vx[:, None] + dvx, ego_vy[:, None] + dvy)
    ahead = dx >= 0.0
    gap_all = np.abs(dx) - VEHICLE_LENGTH
    # Every vehicle's lateral sweep over the next second: it is "in" a lane's corridor when the
    # sweep meets the lane's band (so a car cutting in counts in the lane it is entering).
    y_now = ego_y[:, None] + dy
    y_next = y_now + (ego_vy[:, None] + dvy) * LATERAL_LOOKAHEAD
    low, high = np.minimum(y_now, y_next), np.maximum(y_now, y_next)

    def gaps(col: NDArray[Any], found: NDArray[Any], leading: bool) -> list[NDArray[Any]]:
        gap = gap_all[ar, col]
        rel = dvx[ar, col]
        closing = -rel if leading else rel
        behind_speed = ego_speed if leading else speed[ar, col]
        room = np.maximum(gap, 0.5)
        inv_ttc = np.maximum(closing, 0.0) / room
        drac = np.maximum(closing, 0.0) ** 2 / (2.0 * room)  # deceleration to avoid a crash
        headway = np.minimum(np.maximum(gap, 0.0) / np.maximum(behind_speed, 0.1), MAX_HEADWAY)
        return [
            np.where(found, gap, FAR),
            np.where(found, rel, 0.0),
            np.where(found, inv_ttc, 0.0),
            np.where(found, headway, MAX_HEADWAY),
            np.where(found, drac, 0.0),
        ]

    columns: list[NDArray[Any]] = [
        ego_speed,
        ego_lane,
        ego_y - ego_lane * LANE_WIDTH,
        ego_vy,
        lanes,
    ]
    ego_next = ego_y + ego_vy * LATERAL_LOOKAHEAD
    target = ego_lane + _SHIFTS  # [3, N]
    exists = (target >= 0) & (target < lanes)
    # A lane's band is its centre; the ego's own path is its band now and a second ahead.
    band_low = target * LANE_WIDTH
    band_high = band_low.copy()
    band_low[_OWN], band_high[_OWN] = np.minimum(ego_y, ego_next), np.maximum(ego_y, ego_next)
    meets = (high >= band_low[:, :, None] - CORRIDOR_HALF_WIDTH) & (
        low <= band_high[:, :, None] + CORRIDOR_HALF_WIDTH
    )
    inside = present & meets & exists[:, :, None]
    leading = inside & ahead
    lead_col, lead_found, lead2_col, lead2_found = _nearest(dx, leading)
    follow_col, follow_found, _, _ = _nearest(-dx, inside & ~ahead)
    lead = gaps(lead_col, lead_found, leading=True)
    lead2 = gaps(lead2_col, lead2_found, leading=True)
    follow = gaps(follow_col, follow_found, leading=False)
    # The speed the lane allows over the horizon: each vehicle ahead, plus the gap to it
    # spread over LANE_HORIZON seconds; the slowest of them sets it.
    allowed = np.where(leading, speed + np.maximum(gap_all, 0.0) / LANE_HORIZON, np.inf).min(
        axis=-1
    )
    allowed = np.minimum(allowed, MAX_SPEED)
    counted = leading.sum(axis=-1).astype(np.float64)
    exists_f = exists.astype(np.float64)
    for j in range(len(_LANES)):
        columns += [exists_f[j], *(c[j] for c in lead), lead2[0][j], lead2[1][j]]
        columns += [allowed[j], *(c[j] for c in follow)]
        columns.append(counted[j])

    last = np.zeros((n, len(ACTION_NAMES) + 1))
    last[ar, np.where(batch.last_action >= 0, batch.last_action, len(ACTION_NAMES))] = 1.0
    return np.column_stack([*columns, last]).astype(np.float64)
