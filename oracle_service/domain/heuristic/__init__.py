"""A rule-based careful driver: the answer of last resort when no LLM or surrogate can answer.

It follows the thesis prompt's rules and nothing else:

* keep a safe distance to the car ahead (time headway and time to collision);
* change lanes rarely, only when the current lane is blocked by a slower leader, the target lane
  is clearly better, and both its leader and follower gaps are safe ("double-check the target
  lane"); no new lane change right after one, except to escape a danger ahead;
* safety first, but drive efficiently: speed up when the road ahead allows it;
* on the roundabout, check traffic and slow down (down to a stop) when merging into a conflict.

The agent decides once per second and FASTER / SLOWER only move its target speed by one step, so
every rule looks one decision period ahead: it asks what the gaps will be when the next decision
comes, not what they are now. On a highway-env road the ego also cannot brake harder than about
one speed step per second, so "slow down" has to start early.

The rules of each env live in their own module, as the prompts do:
:mod:`~oracle_service.domain.heuristic.highway` and
:mod:`~oracle_service.domain.heuristic.roundabout`, both answering a
:class:`~oracle_service.domain.heuristic.decision.Decision`; both read the highway through the
lateral corridors of :mod:`~oracle_service.domain.heuristic.corridor`. Beside them,
:mod:`~oracle_service.domain.heuristic.safety` is not a driver: it names the actions that would lead
to a collision (every answer's ``unsafe``), with hard limits rather than the driver's margins.

``decide`` is a pure function of the :class:`~oracle_service.domain.scene.Scene` (``math`` only; no
numpy) and takes a few microseconds.
"""

from __future__ import annotations

from oracle_service.domain.heuristic import highway as _highway
from oracle_service.domain.heuristic import roundabout as _roundabout
from oracle_service.domain.heuristic.decision import Decision
from oracle_service.domain.heuristic.highway import HIGHWAY, HighwayParams
from oracle_service.domain.heuristic.roundabout import ROUNDABOUT, RoundaboutParams
from oracle_service.domain.scene import Scene


def decide(
    scene: Scene, highway: HighwayParams = HIGHWAY, roundabout: RoundaboutParams = ROUNDABOUT
) -> Decision:
    """The careful driver's action for ``scene`` (by its env), with its reason."""
    if scene.env == "roundabout":
        return _roundabout.decide(scene, roundabout)
    return _highway.decide(scene, highway)


__all__ = ["HIGHWAY", "ROUNDABOUT", "Decision", "HighwayParams", "RoundaboutParams", "decide"]
