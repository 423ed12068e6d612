"""The v1 wire contract of the reward oracle (docs/design.md, "The wire contract (v1)").

Every request model here is strict: unknown fields are refused, numbers must be finite, lanes
must agree with each other and with the lateral positions, and a request body is validated with
``strict=True`` (``oracle_service.routers._route.read_body``): no string or boolean where a
number is expected, no number where a string is (an integer where a float is expected is
fine). A request that breaks one of these rules is answered with 422 and a message naming the
field and the reason.

Trainers import this module (and only this module) from ``oracle_service``; it depends on
pydantic and ``oracle_service.errors`` (which imports nothing) alone.
"""

from __future__ import annotations

import math
from enum import IntEnum
from typing import Annotated, Any, Literal, get_args

from pydantic import BaseModel, ConfigDict, Field, field_validator, model_validator

from oracle_service.errors import BatchTooLarge

LANE_WIDTH = 4.0  # [m] highway-env's AbstractLane.DEFAULT_WIDTH
MAX_ROWS = 15  # rows of a kinematics observation (ego first)
ROW_WIDTH = 5  # presence, x, y, vx, vy
MAX_ABS_VALUE = 1.0e5  # [m] or [m/s]; anything larger is not a highway-env observation
MAX_LANES = 10
MAX_BATCH = 1024
DEFAULT_LANES = {"highway": 4, "roundabout": 2}
# A vehicle may sit this far beyond the edge of its lane's 4 m band before its stated lane is
# called inconsistent (vehicles straddle the line while they change lanes).
LANE_TOLERANCE = 0.5  # [m]


class Action(IntEnum):
    """highway-env's DiscreteMetaAction indices."""

    LANE_LEFT = 0
    IDLE = 1
    LANE_RIGHT = 2
    FASTER = 3
    SLOWER = 4


ActionName = Literal["LANE_LEFT", "IDLE", "LANE_RIGHT", "FASTER", "SLOWER"]
EnvName = Literal["highway", "roundabout"]
PromptVariant = Literal["full", "no_verification", "minimal"]
LinkName = Literal["cache", "surrogate", "claude", "openai", "heuristic"]
Source = LinkName

# The one list of each name set; every other module (and the trainers' CLIs) takes it from here.
ACTION_NAMES: tuple[ActionName, ...] = get_args(ActionName)  # in index order
ENV_NAMES: tuple[EnvName, ...] = get_args(EnvName)
PROMPT_VARIANTS: tuple[PromptVariant, ...] = get_args(PromptVariant)
LINK_NAMES: tuple[LinkName, ...] = get_args(LinkName)
if ACTION_NAMES != tuple(a.name for a in Action):  # pragma: no cover - a broken edit
    raise ImportError(f"ActionName {ACTION_NAMES} disagrees with Action {list(Action)}")


def lane_of_y(y: float) -> int:
    """The highway lane whose centre line is nearest to the absolute lateral position ``y``."""
    return math.floor(y / LANE_WIDTH + 0.5)


_PRESENCE = frozenset((0.0, 1.0))

Row = Annotated[
    list[Annotated[float, Field(allow_inf_nan=False, ge=-MAX_ABS_VALUE, le=MAX_ABS_VALUE)]],
    Field(min_length=ROW_WIDTH, max_length=ROW_WIDTH),
]


class Observation(BaseModel):
    """One highway-env Kinematics observation and the context the prompt needs.

    ``kinematics`` is what highway-env's ``Kinematics`` observer returns with
    ``features=["presence", "x", "y", "vx", "vy"]``, ``normalize=False``, ``absolute=False``:
    row 0 is the ego vehicle in absolute metres and m/s, the other rows are relative to it.
    Rows whose presence is 0 are padding and are ignored.
    """

    model_config = ConfigDict(extra="forbid", frozen=True)

    env: EnvName = Field(description='"highway" or "roundabout"')
    kinematics: list[Row] = Field(
        min_length=1,
        max_length=MAX_ROWS,
        description="1..15 rows of [presence, x, y, vx, vy]; row 0 is the ego vehicle",
    )
    lanes_count: int | None = Field(
        default=None, ge=1, le=MAX_LANES, description="lanes on the road (highway default 4)"
    )
    ego_lane: int | None = Field(
        default=None, ge=0, lt=MAX_LANES, description="ego lane index, 0 = leftmost"
    )
    vehicle_lanes: list[int] | None = Field(
        default=None,
        max_length=MAX_ROWS,
        description="lane index of every row (ego first); required for roundabout",
    )
    last_action: ActionName | None = Field(default=None, description="the agent's last action")
    prompt: PromptVariant = Field(default="full", description="prompt variant")

    @field_validator("kinematics")
    @classmethod
    def _check_rows(cls, rows: list[list[float]]) -> list[list[float]]:
        if not {row[0] for row in rows} <= _PRESENCE:  # one set, not a Python loop per row
            for i, row in enumerate(rows):
                if row[0] not in _PRESENCE:
                    raise ValueError(f"row {i}: presence must be 0 or 1, got {row[0]!r}")
        if rows[0][0] != 1.0:
            raise ValueError("row 0 is the ego vehicle and must have presence 1")
        return rows

    @model_validator(mode="after")
    def _check_lanes(self) -> Observation:
        lanes = self.lanes_count if self.lanes_count is not None else DEFAULT_LANES[self.env]
        rows = self.kinematics
        if self.env == "roundabout":
            missing = [
                name for name in ("ego_lane", "vehicle_lanes") if getattr(self, name) is None
            ]
            if missing:
                raise ValueError(
                    f"{' and '.join(missing)} required for env 'roundabout' (lanes cannot be "
                    "derived from positions on a ring)"
                )
        if self.ego_lane is not None and self.ego_lane >= lanes:
            raise ValueError(f"ego_lane {self.ego_lane} is not below lanes_count {lanes}")
        if self.vehicle_lanes is not None:
            if len(self.vehicle_lanes) != len(rows):
                raise ValueError(
                    f"vehicle_lanes has {len(self.vehicle_lanes)} entries but kinematics has "
                    f"{len(rows)} rows; give one lane per row, ego first"
                )
            for i, lane in enumerate(self.vehicle_lanes):
                # -1 marks a padding row (presence 0) whose lane is unknown.
                if not -1 <= lane < lanes or (lane == -1 and rows[i][0] == 1.0):
                    raise ValueError(
                        f"vehicle_lanes[{i}] = {lane} is not a lane of a {lanes}-lane road"
                    )
            if self.ego_lane is not None and self.vehicle_lanes[0] != self.ego_lane:
                raise ValueError(
                    f"ego_lane {self.ego_lane} disagrees with vehicle_lanes[0] "
                    f"{self.vehicle_lanes[0]}"
                )
        if self.env == "highway":
            self._check_highway_lanes(lanes)
        return self

    def _check_highway_lanes(self, lanes: int) -> None:
        if self._highway_lanes_agree(lanes):
            return  # the common case: no message to build
        rows = self.kinematics
        ego_y = rows[0][2]
        half = LANE_WIDTH / 2 + LANE_TOLERANCE
        stated = list(self.vehicle_lanes) if self.vehicle_lanes is not None else None
        if stated is None and self.ego_lane is not None:
            stated = [self.ego_lane] + [-1] * (len(rows) - 1)
        top = (lanes - 1) * LANE_WIDTH + half
        for i, row in enumerate(rows):
            if row[0] != 1.0:
                continue
            y = row[2] if i == 0 else ego_y + row[2]
            ok_y = -half <= y <= top
            if ok_y and (
                stated is None or stated[i] < 0 or abs(y - stated[i] * LANE_WIDTH) <= half
            ):
                continue  # the common case: no message to build
            what = "ego" if i == 0 else f"row {i}"
            if not ok_y:
                raise ValueError(
                    f"kinematics: {what} at y = {y:g} m is off a {lanes}-lane road "
                    f"(lane centres at 0..{(lanes - 1) * LANE_WIDTH:g} m, {LANE_WIDTH:g} m apart)"
                )
            if stated is not None and stated[i] >= 0 and abs(y - stated[i] * LANE_WIDTH) > half:
                raise ValueError(
                    f"{'ego_lane' if i == 0 else f'vehicle_lanes[{i}]'} = {stated[i]} disagrees "
                    f"with {what} at y = {y:g} m (lane {lane_of_y(y)}; lanes are "
                    f"{LANE_WIDTH:g} m wide)"
                )

    def _highway_lanes_agree(self, lanes: int) -> bool:
        """Whether :meth:`_check_highway_lanes` finds nothing wrong, decided in one tight loop
        with no message to build; when it says no, the full check finds the first problem and
        names it. It answers exactly as the full check does (tests/oracle_service/
        test_observation_contract.py): ``abs(d) <= half`` is written ``-half <= d <= half``."""
        rows = self.kinematics
        half = LANE_WIDTH / 2 + LANE_TOLERANCE
        top = (lanes - 1) * LANE_WIDTH + half
        ego_y = rows[0][2]  # row 0 has presence 1 (checked before)
        lane_list = self.vehicle_lanes
        ego_lane = lane_list[0] if lane_list is not None else self.ego_lane
        if not -half <= ego_y <= top or (
            ego_lane is not None
            and ego_lane >= 0
            and not -half <= ego_y - ego_lane * LANE_WIDTH <= half
        ):
            return False
        if lane_list is None:
            for row in rows[1:]:
                if row[0] == 1.0 and not -half <= ego_y + row[2] <= top:
                    return False
            return True
        # With a lane for every row, each present row's lane is a lane of the road (checked
        # before), and ``-half <= y - lane * LANE_WIDTH <= half`` then implies that ``y`` is on
        # the road, in floating point too: below it, taking a lane's offset (>= 0) away cannot
        # lift ``y`` to ``-half``; above it, ``y - lane * LANE_WIDTH`` is exact (a multiple of
        # 4 m taken from a larger double) and so above ``half``.
        for row, lane in zip(rows[1:], lane_list[1:], strict=True):
            if row[0] == 1.0 and not -half <= ego_y + row[2] - lane * LANE_WIDTH <= half:
                return False
        return True

    @property
    def road_lanes(self) -> int:
        """``lanes_count`` with the env's default filled in."""
        return self.lanes_count if self.lanes_count is not None else DEFAULT_LANES[self.env]


class Recommendation(BaseModel):
    """The oracle's answer for one observation."""

    action: int = Field(ge=0, le=4, description="DiscreteMetaAction index")
    label: ActionName
    source: Source = Field(description="the link of the answer chain that answered")
    confidence: float = Field(ge=0.0, le=1.0)
    prompt_id: str | None = Field(
        description="sha256 of the teacher model, prompt variant and prompt text: the key under "
        "which the cache holds the teacher's answer; null when answering needed no cache key "
        "(the surrogate answered and no cache link came before it), since building the prompt "
        "text costs more than the surrogate's answer"
    )
    latency_ms: float = Field(ge=0.0, description="time spent answering inside the service")
    rationale: str | None = Field(default=None, description="the answerer's reasoning, if any")
    fallback: bool = Field(
        default=False, description="true when an earlier link failed and a later one answered"
    )
    deferred: bool = Field(
        default=False,
        description="asynchronous mode: true when the teacher (LLM) was not waited for; the "
        "answer is a stand-in (the surrogate's guess, or the heuristic's) and the observation "
        "was offered to the background queue that asks the teacher (GET /budget: queue)",
    )
    unsafe: list[ActionName] = Field(
        default=[],  # copied for each answer (pydantic copies mutable defaults)
        max_length=len(ACTION_NAMES) - 1,
        description="the actions the oracle's own scene analysis finds unsafe in this state "
        "(a collision risk within the next seconds from the gaps and times to collision, "
        "whichever link chose the action), in action-index order; never all five (the least "
        "risky one is left out, so a shield always has an action to fall back on); empty when "
        "nothing is unsafe",
    )


class BatchRequest(BaseModel):
    """``POST /recommend/batch``. Over ``MAX_BATCH`` items is a ``too_long`` error, found from
    the JSON array's length before any item is validated; :func:`batch_too_large` turns it into
    :class:`BatchTooLarge` (413). (A model-level "before" validator would do the same, but it
    makes pydantic convert the whole body to Python objects first: 40 % slower batches.)"""

    model_config = ConfigDict(extra="forbid")

    items: list[Observation] = Field(min_length=1, max_length=MAX_BATCH)


def batch_too_large(errors: list[Any]) -> BatchTooLarge | None:
    """The :class:`BatchTooLarge` behind a batch's validation errors, if that is what they say."""
    for error in errors:
        if error.get("type") == "too_long" and tuple(error.get("loc", ())) == ("items",):
            ctx = error.get("ctx", {})
            return BatchTooLarge(ctx.get("actual_length"), ctx.get("max_length", MAX_BATCH))
    return None


class BatchResponse(BaseModel):
    items: list[Recommendation]


class PromptResponse(BaseModel):
    system: str = Field(description="the static part: basic info, task and rules")
    user: str = Field(description="scene description and safety verification")
    variant: PromptVariant
    model: str = Field(description="the model the prompt_id was computed for")
    prompt_id: str


class LinkStatus(BaseModel):
    available: bool
    detail: str


class LinkPrice(BaseModel):
    """What an LLM link's calls cost, in USD per million tokens of each kind: the prices its
    budget is charged at (``ORACLE_PRICES`` over the built-in table, by the longest prefix of
    the model's name; cache writes and reads at 1.25 and 0.1 times input where not priced)."""

    model: str = Field(description="the model the link asks (ORACLE_CLAUDE_MODEL, ...)")
    input: float = Field(description="[USD per million tokens] input")
    output: float = Field(description="[USD per million tokens] output")
    cache_write: float = Field(description="[USD per million tokens] written to the prompt cache")
    cache_read: float = Field(description="[USD per million tokens] read from the prompt cache")


class LinkState(LinkStatus):
    """A link as ``GET /backend`` shows it: its status and, for an LLM link, its price."""

    price: LinkPrice | None = Field(
        default=None, description="the LLM links (claude, openai): their model's price; null else"
    )


class BackendConfig(BaseModel):
    """The answer chain and the surrogate's confidence threshold, as ``PUT /backend`` takes them."""

    model_config = ConfigDict(extra="forbid")

    chain: list[LinkName] = Field(min_length=1, max_length=len(LINK_NAMES))
    surrogate_min_confidence: float = Field(default=0.9, ge=0.0, le=1.0)
    surrogate_path: str | None = Field(
        default=None,
        min_length=1,
        max_length=4096,
        description="a surrogate model file on the oracle's disk to load before the swap "
        "(PUT); the loaded model's file (GET)",
    )
    mode: Literal["sync", "async"] | None = Field(
        default=None,
        description="sync: an LLM link is asked while the request waits; async: a stand-in "
        "(the surrogate's guess, or the heuristic's) answers at once, flagged deferred, and the "
        "LLM is asked in the background. PUT: omitted keeps the current mode",
    )

    @field_validator("chain")
    @classmethod
    def _unique(cls, chain: list[str]) -> list[str]:
        seen = set()
        for name in chain:
            if name in seen:
                raise ValueError(f"link {name!r} appears twice in the chain")
            seen.add(name)
        return chain


class BackendState(BackendConfig):
    mode: Literal["sync", "async"] = Field(description="the chain's mode (see PUT)")
    links: dict[str, LinkState] = Field(
        description="every known link, whether it can answer and what an LLM link's calls cost"
    )


class ErrorDetail(BaseModel):
    """An error answer: ``detail`` is a message, or for 422 one entry per problem (FastAPI's
    ``{"type", "loc", "msg", "input"}``)."""

    detail: str | list[dict[str, Any]]


class Health(BaseModel):
    status: Literal["ok"] = "ok"
    version: str


class Ready(BaseModel):
    ready: bool
    chain: list[str]
    links: dict[str, LinkStatus]
    store: str | None = Field(
        default=None,
        description="with ORACLE_STORE: the shared store answers, or why not (unreachable, or "
        "refusing writes: full memory, a read-only replica; then budgeted LLM calls fail closed "
        "and the routes that write there answer 503)",
    )


MAX_LABEL_ITEMS = 100_000


class LabelRequest(BaseModel):
    """``POST /label``: observations to label, persisted and answered in the background."""

    model_config = ConfigDict(extra="forbid")

    items: list[Observation] = Field(min_length=1, max_length=MAX_LABEL_ITEMS)
    backend: LinkName | None = Field(
        default=None,
        description="label with this link alone (plus the cache of its own answers); "
        "default: the current answer chain",
    )
    mode: Literal["online", "batch"] = Field(
        default="online",
        description="batch: one Anthropic Message Batch (backend claude; half price, slower)",
    )

    @field_validator("backend")
    @classmethod
    def _not_the_cache(cls, backend: str | None) -> str | None:
        if backend == "cache":
            raise ValueError(
                "backend 'cache' cannot label: the cache only holds answers another link gave; "
                "name the link that should answer (its cached answers are used anyway)"
            )
        return backend


class LabelAccepted(BaseModel):
    job_id: str
    total: int


class LabelStatus(BaseModel):
    job_id: str
    state: Literal["running", "done", "failed"]
    done: int
    total: int
    failed: int
    backend: str | None
    mode: str
    error: str | None = None
