"""LLM answer text → Action: decision lines, bare answers, refusals and rationales."""

from __future__ import annotations

import re

import pytest
from hypothesis import assume, given
from hypothesis import strategies as st

from oracle_service.contract.schemas import Action
from oracle_service.domain.parsing import (
    RATIONALE_MAX_CHARS,
    extract_rationale,
    parse_action,
    parse_structured_action,
)
from oracle_service.errors import LLMError, UnparsableAnswer

A = Action


@pytest.mark.parametrize(
    ("text", "expected"),
    [
        ("Final decision: SLOWER", A.SLOWER),
        ("Final decision: **slower**.", A.SLOWER),
        ("final decision - 'LANE_LEFT'", A.LANE_LEFT),
        ("**Final decision:** IDLE", A.IDLE),
        ("**Final decision**: `FASTER`", A.FASTER),
        ("FINAL DECISION: <LANE_RIGHT>", A.LANE_RIGHT),
        ("Final decision: [lane right]", A.LANE_RIGHT),
        ("Final decision: Lane-Left!", A.LANE_LEFT),
        ('Final decision: "idle"', A.IDLE),
        ("Final decision: __SLOWER__", A.SLOWER),
        ("Final_decision = faster", A.FASTER),
        ("- Final decision → IDLE", A.IDLE),
        ("## Final decision\nLANE_LEFT", A.LANE_LEFT),
        ("**Final decision:**\n\n  SLOWER  ", A.SLOWER),
        ("The final decision is FASTER.", A.FASTER),
        ("Therefore, my final decision: IDLE", A.IDLE),
        ("5. Final decision: lane_right", A.LANE_RIGHT),
        ("Final decision: ACCELERATE", A.FASTER),
        ("Final decision: decelerate", A.SLOWER),
        ("Final decision: FASTER (accelerate the vehicle)", A.FASTER),
        ("Final decision: SLOWER, because the car ahead is slower", A.SLOWER),
        # The last decision line wins; prose naming other actions does not matter.
        ("Going FASTER is unsafe, LANE_LEFT is blocked.\nFinal decision: SLOWER", A.SLOWER),
        ("Final decision: FASTER\nOn second thought:\nFinal decision: IDLE", A.IDLE),
        ("Final decision: IDLE\nThis final decision keeps a safe gap to LANE_LEFT.", A.IDLE),
        # A bare action name.
        ("SLOWER", A.SLOWER),
        ("  lane left.\n", A.LANE_LEFT),
        ("**IDLE**", A.IDLE),
        ("`Lane-Right`", A.LANE_RIGHT),
    ],
)
def test_parse_action_examples(text: str, expected: Action) -> None:
    assert parse_action(text) is expected


@pytest.mark.parametrize(
    ("text", "reason"),
    [
        ("", "no 'Final decision"),
        ("I would slow down here.", "no 'Final decision"),
        ("I think SLOWER is best", "no 'Final decision"),  # no guessing from prose
        ("SLOWER or FASTER", "no 'Final decision"),
        ("Final decision:", "names no action"),
        ("Final decision: <final decision>", "placeholder"),
        ("Final decision: <final decision>.", "placeholder"),
        ("Final decision: BRAKE", "unknown action 'BRAKE'"),
        ("Final decision: 4", "unknown action '4'"),
        ("Final decision: turn left", "unknown action 'turn'"),
        ("Final decision: I choose SLOWER", "unknown action 'I'"),
        ("Final decision: LANE_LEFT or IDLE", "different actions"),
        ("Final decision: SLOWER (not FASTER)", "different actions"),
        ("Final decision: SLOWER\nFinal decision: maybe", "unknown action 'maybe'"),
        ("Final decision: SLOWERX", "unknown action 'SLOWERX'"),
    ],
)
def test_unparsable_answers(text: str, reason: str) -> None:
    with pytest.raises(UnparsableAnswer, match=re.escape(reason)) as caught:
        parse_action(text)
    assert caught.value.text == text
    assert isinstance(caught.value, LLMError) and isinstance(caught.value, ValueError)


def test_error_message_quotes_the_text_truncated() -> None:
    text = "no decision here " * 100
    with pytest.raises(UnparsableAnswer) as caught:
        parse_action(text)
    message = str(caught.value)
    assert "'no decision here no decision" in message
    assert "…" in message and len(message) < 250


@pytest.mark.parametrize(
    ("text", "rationale"),
    [
        ("The lane ahead is free.\n\nFinal decision: FASTER", "The lane ahead is free."),
        ("A\nFinal decision: IDLE\nB\nFinal decision: SLOWER", "A\nFinal decision: IDLE\nB"),
        ("Final decision: SLOWER", None),
        ("SLOWER", None),
        ("   \n**Final decision:** IDLE", None),
        ("no decision at all", None),
    ],
)
def test_extract_rationale(text: str, rationale: str | None) -> None:
    assert extract_rationale(text) == rationale


def test_rationale_is_truncated() -> None:
    rationale = extract_rationale("x" * 5000 + "\nFinal decision: IDLE")
    assert rationale is not None
    assert len(rationale) == RATIONALE_MAX_CHARS and rationale.endswith("…")


# --- properties ----------------------------------------------------------------------------------

_WORDS = {
    Action.LANE_LEFT: ("lane", "left"),
    Action.IDLE: ("idle",),
    Action.LANE_RIGHT: ("lane", "right"),
    Action.FASTER: ("faster",),
    Action.SLOWER: ("slower",),
}


@st.composite
def spelled(draw: st.DrawFn, action: Action) -> str:
    """``action`` in any case, with ``_``, ``-``, a space or nothing between its words."""
    joiner = draw(st.sampled_from(["_", "-", " ", ""]))
    name = joiner.join(_WORDS[action])
    flips = draw(st.lists(st.booleans(), min_size=len(name), max_size=len(name)))
    return "".join(c.upper() if up else c for c, up in zip(name, flips, strict=True))


@st.composite
def decision_line(draw: st.DrawFn, action: Action) -> str:
    label = draw(
        st.sampled_from(
            [
                "Final decision",
                "final decision",
                "FINAL DECISION",
                "Final Decision",
                "Final_decision",
                "final-decision",
            ]
        )
    )
    emphasis = draw(st.sampled_from(["", "**", "*", "__", "`"]))
    separator = draw(st.sampled_from([":", " :", " -", " =", " —", " ->"]))
    head = draw(
        st.sampled_from(
            [f"{emphasis}{label}{separator}{emphasis}", f"{emphasis}{label}{emphasis}{separator}"]
        )
    )
    lead = draw(st.sampled_from(["", "- ", "> ", "## ", "So ", "Therefore, my ", "The "]))
    quote = draw(st.sampled_from(["", "'", '"', "`", "**", "__", "<>", "[]", "()", "*"]))
    opening, closing = (
        (quote[0], quote[1]) if len(quote) == 2 and quote[0] != quote[1] else (quote, quote)
    )
    tail = draw(st.sampled_from(["", ".", "!", ",", " .", " ", "\t"]))
    space = draw(st.sampled_from([" ", "  ", "\t", ""]))
    return f"{lead}{head}{space}{opening}{draw(spelled(action))}{closing}{tail}"


_PROSE_WORDS = st.sampled_from(
    [
        "the",
        "car",
        "ahead",
        "is",
        "slow",
        "gap",
        "lane",
        "left",
        "right",
        "safe",
        "I",
        "merge",
        "FASTER",
        "SLOWER",
        "IDLE",
        "LANE_LEFT",
        "lane right",
        "**",
        "`",
        "12 m",
        "3.5 m/s",
        ":",
        "-",
        "decide",
        "final",
        "answer:",
        "<final>",
    ]
)


@st.composite
def prose(draw: st.DrawFn) -> str:
    lines = draw(st.lists(st.lists(_PROSE_WORDS, max_size=12).map(" ".join), max_size=5))
    return "\n".join(lines)


@given(
    data=st.data(),
    actions=st.lists(st.sampled_from(list(Action)), min_size=1, max_size=4),
)
def test_last_decorated_decision_line_wins(data: st.DataObject, actions: list[Action]) -> None:
    parts = []
    for action in actions:
        parts.append(data.draw(prose()))
        parts.append(data.draw(decision_line(action)))
    parts.append(data.draw(prose()))  # prose after the last decision line is ignored
    text = "\n".join(parts)
    assert parse_action(text) is actions[-1]
    rationale = extract_rationale(text)
    before = text[: text.rfind(parts[-2])].strip()
    assert rationale == (before or None)


@given(action=st.sampled_from(list(Action)), data=st.data())
def test_a_bare_action_name_parses(action: Action, data: st.DataObject) -> None:
    decoration = data.draw(st.sampled_from(["", "**", "`", "'", " ", "\n"]))
    end = data.draw(st.sampled_from(["", ".", "!", "\n"]))
    assert parse_action(f"{decoration}{data.draw(spelled(action))}{decoration}{end}") is action


@given(first=st.sampled_from(list(Action)), second=st.sampled_from(list(Action)), data=st.data())
def test_two_different_actions_on_the_decision_line_are_refused(
    first: Action, second: Action, data: st.DataObject
) -> None:
    joiner = data.draw(st.sampled_from([" or ", ", then ", " / ", " (not ", " and "]))
    text = f"Final decision: {data.draw(spelled(first))}{joiner}{data.draw(spelled(second))}"
    if first is second:
        assert parse_action(text) is first
    else:
        with pytest.raises(UnparsableAnswer, match="different actions"):
            parse_action(text)


_ANY_ACTION = re.compile(
    r"[\W_]*(lane[\s_-]*left|lane[\s_-]*right|idle|faster|slower|accelerate|decelerate)[\W_]*",
    re.IGNORECASE | re.ASCII,
)


@given(text=st.text() | prose())
def test_text_without_a_decision_line_is_refused(text: str) -> None:
    assume("decision" not in text.lower())
    assume(not _ANY_ACTION.fullmatch(text))  # not a bare action name
    with pytest.raises(UnparsableAnswer):
        parse_action(text)


@given(text=st.text())
def test_any_text_parses_or_raises_unparsable(text: str) -> None:
    try:
        action = parse_action(text)
    except UnparsableAnswer as error:
        assert error.text == text
    else:
        assert isinstance(action, Action)


@pytest.mark.parametrize(
    ("text", "expected"),
    [
        ('{"action": "SLOWER"}', A.SLOWER),
        ('{ "action": "LANE_LEFT"}', A.LANE_LEFT),  # as llama-cpp-python's server wrote it
        ('\n  {"action":"IDLE"}  \n', A.IDLE),  # whitespace around it, as JSON allows
        ('{"action": "FASTER", "why": "free road"}', A.FASTER),  # other members are ignored
    ],
)
def test_parse_structured_action_reads_the_action_member(text: str, expected: Action) -> None:
    assert parse_structured_action(text) is expected


@pytest.mark.parametrize(
    ("text", "reason"),
    [
        ('```json\n{"action": "SLOWER"}\n```', "not a JSON object"),  # fenced: not constrained
        ('Sure: {"action": "SLOWER"}', "not a JSON object"),
        ('{"action": "SLOWER"', "not a JSON object"),  # cut at max_tokens
        ('["SLOWER"]', "not a JSON object"),
        ('"SLOWER"', "not a JSON object"),
        ('{"decision": "SLOWER"}', "no 'action' member"),
        ('{"action": "slower"}', "'slower' is not one of"),  # the enum's spelling only
        ('{"action": "ACCELERATE"}', "'ACCELERATE' is not one of"),  # no synonyms either
        ('{"action": 4}', "int is not one of"),
        ("[" * 100_000, "not a JSON object"),  # too deep to parse
        ("Final decision: SLOWER", "not a JSON object"),
    ],
)
def test_parse_structured_action_is_strict(text: str, reason: str) -> None:
    with pytest.raises(UnparsableAnswer, match=re.escape(reason)):
        parse_structured_action(text)
