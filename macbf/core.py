"""MACBF's method in one namespace: ``from macbf import core``, then ``core.losses(...)``.

Everything works on batched tensors: states ``s`` are ``[..., N, 4]`` (``[x, y, vx, vy]``),
goals ``g`` are ``[..., N, 2]`` and actions ``[..., N, 2]``, so one call handles one scenario
or all the states of a rollout at once. The method lives in one module per concept:

* :mod:`macbf.dynamics`: the double integrator, the nominal LQR controller, goal distances;
* :mod:`macbf.scenarios`: random and circle / polygon swap scenarios;
* :mod:`macbf.safety`: neighbourhoods, relative states, dangerous pairs, safety metrics;
* :mod:`macbf.nets`: the CBF and policy networks;
* :mod:`macbf.losses`: the training losses and weight decay;
* :mod:`macbf.control`: the controllers at test time, with the CBF refinement.
"""

from __future__ import annotations

from macbf.control import act, refine_action
from macbf.dynamics import euler_step, goal_distances, goal_error_state, lqr_action, lqr_gain
from macbf.losses import LOSS_TERMS, losses, weight_decay
from macbf.nets import CBFNet, PolicyNet, make_networks
from macbf.safety import (
    Neighbourhood,
    dangerous_pairs,
    neighbourhood,
    relative_states,
    safety_ratio,
    unsafe_agents,
)
from macbf.scenarios import random_scenario, structured_scenario

__all__ = [
    "LOSS_TERMS",
    "CBFNet",
    "Neighbourhood",
    "PolicyNet",
    "act",
    "dangerous_pairs",
    "euler_step",
    "goal_distances",
    "goal_error_state",
    "losses",
    "lqr_action",
    "lqr_gain",
    "make_networks",
    "neighbourhood",
    "random_scenario",
    "refine_action",
    "relative_states",
    "safety_ratio",
    "structured_scenario",
    "unsafe_agents",
    "weight_decay",
]
