"""The double integrator, its nominal LQR controller and the distance to the goals.

States ``s`` are ``[..., N, 4]`` (``[x, y, vx, vy]``), goals ``g`` ``[..., N, 2]``, actions
``[..., N, 2]`` (accelerations).
"""

from __future__ import annotations

import math

import torch
from torch import Tensor


def euler_step(s: Tensor, a: Tensor, dt: float) -> Tensor:
    """One forward-Euler step of the double integrator: ``p += dt v``, ``v += dt a``."""
    return s + dt * torch.cat([s[..., 2:], a], dim=-1)


def lqr_gain(device: torch.device | str = "cpu", dtype: torch.dtype = torch.float32) -> Tensor:
    """The nominal gain ``K = [[1, 0, √3, 0], [0, 1, 0, √3]]`` (shape ``[2, 4]``)."""
    r3 = math.sqrt(3.0)
    return torch.tensor([[1.0, 0.0, r3, 0.0], [0.0, 1.0, 0.0, r3]], device=device, dtype=dtype)


def goal_error_state(s: Tensor, g: Tensor) -> Tensor:
    """``[p - g, v]``, the state the controllers act on."""
    return torch.cat([s[..., :2] - g, s[..., 2:]], dim=-1)


def lqr_action(s: Tensor, g: Tensor) -> Tensor:
    """The nominal controller ``a_ref = -K [p - g; v]``."""
    return -goal_error_state(s, g) @ lqr_gain(s.device, s.dtype).T


def goal_distances(s: Tensor, g: Tensor) -> Tensor:
    """Distance of each agent to its goal."""
    return (s[..., :2] - g).norm(dim=-1)
