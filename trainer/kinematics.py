"""The agent's ``Kinematics`` observation without pandas: the same array as highway-env's.

highway-env's :class:`KinematicObservation` builds a pandas DataFrame from every observed
vehicle's ``to_dict`` at each step (13 attributes a vehicle, the observer's dict again for
every row), normalizes it column by column, pads it with a second DataFrame and concatenates:
about a third of a ``highway-fast-v0`` step. :class:`NumpyKinematics` reads the positions and
velocities it keeps straight from the vehicles, subtracts the observer's the way ``to_dict``
does, and hands numpy columns to highway-env's own ``normalize_obs`` (the same ``lmap`` and
``np.clip``, on arrays instead of Series, and the same lazily computed feature ranges). The
result is bitwise the same ``float32`` array (``tests/trainer/test_kinematics.py`` compares
them on many seeded states of both roads).

It applies where the two are the same by construction: features among presence, x, y, vx, vy;
``order="sorted"``; vehicles whose ``to_dict`` is highway-env's ``Vehicle.to_dict``. Anything
else (another feature, shuffled rows, an obstacle among the observed objects) is left to
highway-env's own code, per env (:func:`numpy_kinematics`) or per call (:meth:`observe`).
"""

from __future__ import annotations

from typing import Any

import numpy as np
from highway_env.envs.common.observation import KinematicObservation
from highway_env.vehicle.kinematics import Vehicle

SUPPORTED_FEATURES = frozenset({"presence", "x", "y", "vx", "vy"})


class NumpyKinematics(KinematicObservation):
    """highway-env's Kinematics observation with the same configuration, built with numpy."""

    @classmethod
    def replacing(cls, observation: KinematicObservation) -> NumpyKinematics:
        """This observation in place of ``observation``: the same env, observer and options,
        the feature ranges already computed too (highway-env computes them once, at the first
        normalization, from the observer's lane then)."""
        if not supports(observation):
            raise ValueError(
                f"{type(observation).__name__} with features {observation.features} and order "
                f"{observation.order!r} has no numpy twin"
            )
        twin = cls.__new__(cls)
        twin.__dict__.update(observation.__dict__)
        return twin

    def observe(self) -> np.ndarray:
        if not self.env.road:
            return super().observe()
        ego = self.observer_vehicle
        close = self.env.road.close_objects_to(
            ego,
            self.env.PERCEPTION_DISTANCE,
            count=self.vehicles_count - 1,
            see_behind=self.see_behind,
            sort=True,
            vehicles_only=not self.include_obstacles,
        )
        observed = close[-self.vehicles_count + 1 :] if close else []
        if any(type(v).to_dict is not Vehicle.to_dict for v in [ego, *observed]):
            return super().observe()  # an obstacle or another to_dict: highway-env's rows
        rows = 1 + len(observed)
        position = np.empty((rows, 2))
        velocity = np.empty((rows, 2))
        position[0] = ego.position
        velocity[0] = ego.velocity
        for row, vehicle in enumerate(observed, start=1):
            position[row] = vehicle.position
            velocity[row] = vehicle.velocity
        if not self.absolute:  # to_dict(origin): each row minus the observer's, row 0 kept
            position[1:] -= position[0]
            velocity[1:] -= velocity[0]
        columns: dict[str, Any] = {
            "presence": np.ones(rows),
            "x": position[:, 0],
            "y": position[:, 1],
            "vx": velocity[:, 0],
            "vy": velocity[:, 1],
        }
        columns = {name: columns[name] for name in self.features}
        if self.normalize:
            # highway-env's own normalization (its lmap and np.clip), on numpy columns.
            columns = self.normalize_obs(columns)
        obs = np.zeros((self.vehicles_count, len(self.features)))
        for index, name in enumerate(self.features):
            obs[:rows, index] = columns[name]
        return obs.astype(self.space().dtype)


def supports(observation: Any) -> bool:
    """Whether :class:`NumpyKinematics` gives this observation's arrays."""
    return (
        type(observation) is KinematicObservation
        and observation.order == "sorted"
        and set(observation.features) <= SUPPORTED_FEATURES
    )


def numpy_kinematics(env: Any) -> None:
    """Swap the env's Kinematics observation for its numpy twin, when it has one (else leave
    it). Until the next ``reset``: highway-env's ``reset`` builds its observation type anew."""
    base = env.unwrapped
    if supports(base.observation_type):
        base.observation_type = NumpyKinematics.replacing(base.observation_type)
