"""A batch's answers as the chain gives them: those its first link answered at once kept as
arrays until the response, the others as :class:`~oracle_service.contract.schemas.Recommendation`.

A batch the surrogate answers (the first link of its chain,
:meth:`~oracle_service.links.base.Link.answer_stacked`) needs no object per answer: the items'
actions, confidences and unsafe actions (a bit mask each,
:func:`~oracle_service.links.safety_arrays.unsafe_masks`) are arrays, and every other field is
the same for all of them (``source`` the link's name, ``prompt_id`` and ``rationale`` null, not
``fallback`` nor ``deferred``, one ``latency_ms``). :meth:`BatchAnswers.json` writes the
response's bytes from them: for each item the fragment of its action, its confidence, and the
fragment of its unsafe mask, each made once a batch. The numbers are written by pydantic-core's
own JSON writer (the one ``model_dump_json`` uses), all of a batch's at once, so that the bytes
are ``BatchResponse(items=self.recommendations()).model_dump_json()``'s
(tests/surrogate/test_batch_json.py); :meth:`recommendations` builds the objects for the callers
that want them.
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import TYPE_CHECKING, Any

from pydantic_core import to_json

from oracle_service.contract.schemas import ACTION_NAMES, BatchResponse, Recommendation

if TYPE_CHECKING:
    from numpy.typing import NDArray

#: The fields of a recommendation in the order the response writes them (checked against the
#: schema at import: the fragments below spell them in this order).
_ORDER = (
    "action", "label", "source", "confidence", "prompt_id", "latency_ms", "rationale",
    "fallback", "deferred", "unsafe",
)  # fmt: skip
if (
    tuple(Recommendation.model_fields) != _ORDER
    or Recommendation.__private_attributes__
    or Recommendation.__pydantic_post_init__
    or Recommendation.model_config.get("extra") == "allow"
    or any(
        f.alias or f.validation_alias or f.serialization_alias
        for f in Recommendation.model_fields.values()
    )
):  # pragma: no cover - a schema edit that recommendation() or the fragments would get wrong
    raise ImportError("Recommendation changed: see oracle_service.domain.batch_answers")
_FIELDS = set(_ORDER)
_new = Recommendation.__new__
_set = object.__setattr__


def recommendation(fields: dict[str, Any]) -> Recommendation:
    """``Recommendation.model_construct(**fields)``, ``fields`` naming every field: what
    pydantic's model_construct does for a model without aliases, private attributes, extras or a
    post-init hook (checked above), without its walk over the fields for names, aliases and
    defaults, which was a tenth of a surrogate batch item's cost."""
    built = _new(Recommendation)
    _set(built, "__dict__", fields)
    _set(built, "__pydantic_fields_set__", _FIELDS.copy())
    _set(built, "__pydantic_extra__", None)
    _set(built, "__pydantic_private__", None)
    return built


class Held:
    """The answers a link gave at once, as arrays: the items at ``index`` (positions in the
    batch), their action indices, confidences and unsafe masks, all by ``source`` after
    ``latency_ms``, none a fallback or deferred, no prompt id or rationale."""

    __slots__ = ("actions", "confidences", "index", "latency_ms", "masks", "source")

    def __init__(
        self,
        source: str,
        index: NDArray[Any],
        actions: NDArray[Any],
        confidences: NDArray[Any],
        masks: NDArray[Any],
        latency_ms: float,
    ) -> None:
        if not len(index) == len(actions) == len(confidences) == len(masks):
            raise ValueError(
                f"{len(index)} answers with {len(actions)} actions, {len(confidences)}"
                f" confidences and {len(masks)} unsafe masks"
            )
        self.source = source
        self.index = index
        self.actions = actions
        self.confidences = confidences
        self.masks = masks
        self.latency_ms = latency_ms

    def recommendations(self) -> list[Recommendation]:
        from oracle_service.links.safety_arrays import UNSAFE_NAMES

        source, latency = self.source, self.latency_ms
        return [
            recommendation(
                {
                    "action": action,
                    "label": ACTION_NAMES[action],
                    "source": source,
                    "confidence": confidence,
                    "prompt_id": None,
                    "latency_ms": latency,
                    "rationale": None,
                    "fallback": False,
                    "deferred": False,
                    "unsafe": list(UNSAFE_NAMES[mask]),
                }
            )
            for action, confidence, mask in zip(
                self.actions.tolist(), self.confidences.tolist(), self.masks.tolist(), strict=True
            )
        ]

    def fragments(self) -> list[bytes]:
        """Each answer's JSON object, as ``Recommendation.model_dump_json`` writes it."""
        from oracle_service.links.safety_arrays import UNSAFE_NAMES

        source = to_json(self.source)
        heads = [
            b'{"action":%d,"label":%s,"source":%s,"confidence":' % (a, to_json(name), source)
            for a, name in enumerate(ACTION_NAMES)
        ]
        middle = (
            b',"prompt_id":null,"latency_ms":%s,"rationale":null,"fallback":false,'
            b'"deferred":false,"unsafe":' % to_json(self.latency_ms)
        )
        masks = self.masks.tolist()
        tails = {mask: middle + to_json(list(UNSAFE_NAMES[mask])) + b"}" for mask in set(masks)}
        numbers = to_json(self.confidences.tolist())[1:-1].split(b",") if len(masks) else []
        return [
            heads[action] + number + tails[mask]
            for action, number, mask in zip(self.actions.tolist(), numbers, masks, strict=True)
        ]


class BatchAnswers:
    """A batch's answers in order: ``held`` (answered at once, as arrays) where a link held
    them, every other item's :class:`Recommendation` at ``positions``."""

    __slots__ = ("answers", "held", "positions", "size")

    def __init__(
        self,
        size: int,
        held: Held | None,
        positions: Sequence[int],
        answers: Sequence[Recommendation],
    ) -> None:
        if len(positions) != len(answers):
            raise ValueError(f"{len(answers)} answers for {len(positions)} positions")
        if len(positions) + (len(held.index) if held is not None else 0) != size:
            raise ValueError(f"the answers of a batch of {size} do not add up")
        self.size = size
        self.held = held
        self.positions = positions
        self.answers = answers

    def recommendations(self) -> list[Recommendation]:
        """Every answer as a :class:`Recommendation`, in the batch's order."""
        if self.held is None:
            return list(self.answers)
        return self._merged(self.held.recommendations(), list(self.answers))

    def json(self) -> bytes:
        """The ``POST /recommend/batch`` response's body: ``BatchResponse``'s JSON."""
        if self.held is None:
            response = BatchResponse.model_construct(items=list(self.answers))
            return response.model_dump_json().encode()
        others = [answer.model_dump_json().encode() for answer in self.answers]
        return b'{"items":[' + b",".join(self._merged(self.held.fragments(), others)) + b"]}"

    def _merged(self, held: list[Any], others: list[Any]) -> list[Any]:
        """``held`` (at the held answers' positions) and ``others`` (at ``positions``) in the
        batch's order."""
        if not others:
            return held
        merged: list[Any] = [None] * self.size
        for k, value in zip(self.held.index.tolist(), held, strict=True):  # type: ignore[union-attr]
            merged[k] = value
        for k, value in zip(self.positions, others, strict=True):
            merged[k] = value
        return merged
