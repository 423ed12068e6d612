"""A fake LLM teacher that answers from the prompt text alone, as a real LLM does.

:class:`PromptTeacher` is an answer function for the fake servers (``(system_text, user_text)
-> answer text``, see :mod:`fakes.answers`): it reads the scene description the oracle wrote
(:mod:`.parse`), decides with rules of its own (:mod:`.highway`, :mod:`.roundabout`) under the
thresholds of a driving style (:mod:`.profiles`) and answers with one reasoning line and
``Final decision: <ACTION>``. Nothing is registered beside the prompt: the same text always gets
the same answer, whoever sent it::

    from fakes import FakeAnthropic
    from fakes.teacher import PromptTeacher

    with FakeAnthropic(answer=PromptTeacher("assertive"), latency=1.5) as fake:
        ...  # point the oracle's claude link at fake.url

Text it cannot read raises ``ValueError`` naming what is missing; inside a fake server that call
is answered with a 500 (``fake.outcomes`` records ``"error"``, ``fake.errors`` the exception),
which the oracle's LLM link treats as a failed call and falls through.
"""

from __future__ import annotations

from fakes.teacher import highway, roundabout
from fakes.teacher.highway import Decision
from fakes.teacher.parse import read_scene
from fakes.teacher.profiles import ASSERTIVE, CAREFUL, PROFILES, Profile, profile
from fakes.teacher.scene import HighwayScene, RoundaboutScene, Scene


def decide(scene: Scene, style: Profile) -> Decision:
    """The action a teacher of ``style`` takes in a parsed ``scene``, with its reason."""
    if isinstance(scene, RoundaboutScene):
        return roundabout.decide(scene, style.roundabout)
    return highway.decide(scene, style.highway)


class PromptTeacher:
    """An answer function deciding from the prompt's user text under a named profile.

    ``PromptTeacher("careful")`` uses the heuristic's thresholds, ``PromptTeacher("assertive")``
    the benchmark teacher's (:mod:`fakes.teacher.profiles`). Calls are pure functions of the
    text, so one instance may serve many threads.
    """

    def __init__(self, profile_name: str = "careful") -> None:
        self.profile = profile(profile_name)

    def __repr__(self) -> str:
        return f"PromptTeacher({self.profile.name!r})"

    def decide(self, user_text: str) -> Decision:
        """The decision for a prompt's user part; ``ValueError`` when it cannot be read."""
        return decide(read_scene(user_text), self.profile)

    def __call__(self, system_text: str, user_text: str) -> str:
        decision = self.decide(user_text)
        reason = decision.reason[:1].upper() + decision.reason[1:]
        return f"{reason}\nFinal decision: {decision.action}"


__all__ = [
    "ASSERTIVE",
    "CAREFUL",
    "PROFILES",
    "Decision",
    "HighwayScene",
    "Profile",
    "PromptTeacher",
    "RoundaboutScene",
    "Scene",
    "decide",
    "read_scene",
]
