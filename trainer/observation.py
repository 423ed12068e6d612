"""Build wire-contract observations (``oracle_service.contract.schemas.Observation``) from a
highway-env env.

The agent may learn from any observation; the oracle is always asked with the contract's own:
highway-env's ``Kinematics`` observer with ``features=["presence","x","y","vx","vy"]``,
``normalize=False``, ``absolute=False``, vehicles behind included, plus the lane of every row
(which the roundabout needs, since ring positions do not tell lanes).
"""

from __future__ import annotations

from typing import Any

from oracle_service.contract.schemas import ACTION_NAMES, ENV_NAMES, EnvName

ORACLE_ROWS = 15  # the contract's maximum: ego + 14 nearest vehicles
FEATURES = ["presence", "x", "y", "vx", "vy"]


class OracleObserver:
    """A second, unnormalized Kinematics observer bound to one env, producing request bodies."""

    def __init__(self, env: Any, rows: int = ORACLE_ROWS) -> None:
        if not 1 <= rows <= ORACLE_ROWS:
            raise ValueError(f"rows must be in 1..{ORACLE_ROWS}, got {rows}")
        # Here, not with the module: an observer is made for an env, so highway-env is loaded
        # by then, and a process that only imports the module (the study's) skips its import.
        from highway_env.envs.common.observation import KinematicObservation

        self.env = env.unwrapped
        self.rows = rows
        self.env_name = _env_name(self.env)
        self._observer = KinematicObservation(
            self.env,
            features=FEATURES,
            vehicles_count=rows,
            normalize=False,
            absolute=False,
            clip=False,
            see_behind=True,
            order="sorted",
        )

    def _observed_vehicles(self) -> list[Any]:
        # The same call, with the same arguments, that KinematicObservation.observe makes, so
        # the list lines up with rows 1.. of the observation.
        obs = self._observer
        close = self.env.road.close_objects_to(
            obs.observer_vehicle,
            self.env.PERCEPTION_DISTANCE,
            count=obs.vehicles_count - 1,
            see_behind=obs.see_behind,
            sort=obs.order == "sorted",
            vehicles_only=not obs.include_obstacles,
        )
        return list(close[-obs.vehicles_count + 1 :]) if close else []

    def lanes(self, vehicles: list[Any] | None = None) -> list[int]:
        """highway-env's own lane index of every row, ego first; -1 for padding rows."""
        ego = self._observer.observer_vehicle
        observed = self._observed_vehicles() if vehicles is None else vehicles
        lanes = [int(ego.lane_index[2])] + [int(v.lane_index[2]) for v in observed]
        return lanes + [-1] * (self.rows - len(lanes))

    def kinematics(self, vehicles: list[Any] | None = None) -> list[list[float]]:
        """The rows highway-env's Kinematics observer gives with this configuration: the ego's
        presence, position and velocity, the others' relative to it (the same subtraction its
        ``to_dict(ego)`` makes, so the same floats), zero rows after. Built from the vehicles'
        positions and velocities directly: ``to_dict`` also computes headings and lane offsets
        this observation drops, and the ego's dict again for every row, and the observer's pandas
        round trip costs ~10x more than the rest of a request. ``self._observer.observe()`` gives
        the same array (a test checks)."""
        ego = self._observer.observer_vehicle
        observed = self._observed_vehicles() if vehicles is None else vehicles
        ex, ey = ego.position
        evx, evy = ego.velocity
        rows = [[1.0, float(ex), float(ey), float(evx), float(evy)]]
        for v in observed:
            x, y = v.position
            vx, vy = v.velocity
            rows.append([1.0, float(x - ex), float(y - ey), float(vx - evx), float(vy - evy)])
        return rows + [[0.0] * len(FEATURES) for _ in range(self.rows - len(rows))]

    def observe(self, last_action: int | str | None = None) -> dict[str, Any]:
        """The JSON body of a ``POST /recommend`` for the env's current state."""
        vehicles = self._observed_vehicles()
        kinematics = self.kinematics(vehicles)
        lanes = self.lanes(vehicles)
        body: dict[str, Any] = {
            "env": self.env_name,
            "kinematics": kinematics,
            "lanes_count": _lanes_count(self.env),
            "ego_lane": lanes[0],
            "vehicle_lanes": lanes,
        }
        if last_action is not None:
            body["last_action"] = (
                ACTION_NAMES[int(last_action)] if not isinstance(last_action, str) else last_action
            )
        return body


def _env_name(env: Any) -> EnvName:
    name = type(env).__name__.lower()
    for known in ENV_NAMES:
        if known in name:
            return known
    raise ValueError(
        f"no oracle prompt for env {type(env).__name__}; use one of {', '.join(ENV_NAMES)}"
    )


def _lanes_count(env: Any) -> int:
    if _env_name(env) == "roundabout":
        return 2
    return int(env.config["lanes_count"])
