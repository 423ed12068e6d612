"""A batch of observations stacked as arrays, each observation built only where it is read.

What reads a batch at once (the surrogate's features, :mod:`.features`; the batch's safety
analysis, :mod:`oracle_service.links.safety_arrays`) reads its observations' rows, lanes and
last actions as arrays, never their Python objects. :class:`Stacked` holds those arrays, and is
also the sequence of the observations themselves: the ``k``-th is built by its maker when
something first reads it (a scene, a prompt, a cache key), then kept. The batch route's reader
(:mod:`oracle_service.http.batch_body`) makes one from the body's JSON with a maker that builds
an observation as validation builds it, so that a batch the surrogate answers builds none
(they were half of its CPU); :meth:`Stacked.of` stacks observations already built.

The arrays are numpy's: a :class:`Stacked` exists only where numpy is loaded (the surrogate's
libraries); this module imports it only to stack built observations.
"""

from __future__ import annotations

from collections.abc import Callable, Iterator, Sequence
from typing import TYPE_CHECKING, Any

from oracle_service.contract.schemas import Observation

if TYPE_CHECKING:
    from numpy.typing import NDArray

    from oracle_service.domain.features import Batch

#: A query's place in a stacked batch: the batch and the observation's index in it.
Source = tuple["Stacked", int]


class Stacked:
    """``N`` observations as arrays: ``rows`` [N, 15, 5] (as ``features.Batch`` stacks them,
    zeros past an observation's rows), ``lanes_count`` [N] int64 (``Observation.road_lanes``),
    ``last_action`` [N] int64 (the action's index, -1 for none), ``ego_lane`` [N] int64 (the
    ego's lane as the observation states it: ``vehicle_lanes[0]``, else ``ego_lane``, else -1),
    ``envs`` (each observation's ``env``); ``stack[k]`` is the ``k``-th observation."""

    __slots__ = ("_items", "_make", "ego_lane", "envs", "lanes_count", "last_action", "rows")

    def __init__(
        self,
        rows: NDArray[Any],
        lanes_count: NDArray[Any],
        last_action: NDArray[Any],
        ego_lane: NDArray[Any],
        envs: list[str],
        make: Callable[[int], Observation] | None = None,
        items: list[Observation | None] | None = None,
    ) -> None:
        n = len(envs)
        if rows.shape[0] != n or len(lanes_count) != n or len(last_action) != n:
            raise ValueError(f"{n} observations with arrays of {rows.shape[0]} rows")
        if len(ego_lane) != n:
            raise ValueError(f"{n} observations with {len(ego_lane)} ego lanes")
        if items is None and make is None:
            raise ValueError("a stacked batch needs its observations or a maker of them")
        self.rows = rows
        self.lanes_count = lanes_count
        self.last_action = last_action
        self.ego_lane = ego_lane
        self.envs = envs
        self._make = make
        self._items: list[Observation | None] = [None] * n if items is None else items

    @classmethod
    def of(cls, observations: Sequence[Observation], rows: NDArray[Any] | None = None) -> Stacked:
        """``observations`` (built already) stacked; ``rows``: their kinematics stacked already
        (``features.Batch.rows``)."""
        import numpy as np

        from oracle_service.domain.features import Batch

        batch = Batch.of(observations, rows)
        stated = [
            listed[0]
            if (listed := o.vehicle_lanes) is not None
            else -1
            if (ego_lane := o.ego_lane) is None
            else ego_lane
            for o in observations
        ]
        return cls(
            batch.rows,
            batch.lanes_count,
            batch.last_action,
            np.array(stated, dtype=np.int64),
            [o.env for o in observations],
            items=list(observations),
        )

    @staticmethod
    def gather(sources: Sequence[Source | None]) -> Stacked | None:
        """The stacked batch of the observations at ``sources`` (queries' places), in their
        order: the batch itself where they are all of it in its order, else its rows taken;
        None unless every source is known."""
        if not sources or any(s is None for s in sources):
            return None
        known: list[Source] = sources  # type: ignore[assignment]  # no None (checked)
        first = known[0][0]
        index = [k for _, k in known]
        if all(s is first for s, _ in known):
            if len(index) == len(first) and index == list(range(len(first))):
                return first
            return first.take(index)
        import numpy as np

        parts = [stack.take([k]) for stack, k in known]
        return Stacked(
            np.concatenate([p.rows for p in parts]),
            np.concatenate([p.lanes_count for p in parts]),
            np.concatenate([p.last_action for p in parts]),
            np.concatenate([p.ego_lane for p in parts]),
            [p.envs[0] for p in parts],
            make=lambda j: known[j][0][known[j][1]],
        )

    def take(self, index: list[int]) -> Stacked:
        """The observations at ``index``, stacked (built where this batch builds them)."""
        return Stacked(
            self.rows[index],
            self.lanes_count[index],
            self.last_action[index],
            self.ego_lane[index],
            [self.envs[k] for k in index],
            make=lambda j: self[index[j]],
        )

    @property
    def batch(self) -> Batch:
        """What the surrogate's features read (:class:`~oracle_service.domain.features.Batch`)."""
        from oracle_service.domain.features import Batch

        return Batch(self.rows, self.lanes_count, self.last_action)

    def __len__(self) -> int:
        return len(self.envs)

    def __getitem__(self, k: int) -> Observation:
        observation = self._items[k]
        if observation is None:
            make = self._make
            if make is None:
                raise RuntimeError(f"item {k} of a stacked batch has no observation to build")
            observation = self._items[k] = make(k)
        return observation

    def __iter__(self) -> Iterator[Observation]:
        return (self[k] for k in range(len(self.envs)))
