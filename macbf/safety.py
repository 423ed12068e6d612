"""Neighbourhoods, the "dangerous pair" label and the safety metrics built on it.

A neighbourhood is the ``top_k`` nearest agents of each agent (itself included), found by
:func:`torch.topk` on pairwise distances; relative states are ``x[i, k] = s_i - s_{idx[i, k]}``.
"""

from __future__ import annotations

from typing import NamedTuple

import torch
from torch import Tensor

from macbf.config import MethodConfig


class Neighbourhood(NamedTuple):
    """The ``K`` observed agents of each agent: indices and "is self", both ``[..., N, K]``."""

    idx: Tensor
    is_self: Tensor


def neighbourhood(s: Tensor, k: int) -> Neighbourhood:
    """The ``min(k, N)`` nearest agents of each agent (itself first), by :func:`torch.topk`."""
    p = s[..., :2]
    d2 = (p.unsqueeze(-2) - p.unsqueeze(-3)).square().sum(-1)
    idx = torch.topk(d2, min(k, s.shape[-2]), dim=-1, largest=False).indices
    own = torch.arange(s.shape[-2], device=s.device).unsqueeze(-1)
    return Neighbourhood(idx, (idx == own).to(s.dtype))


def relative_states(s: Tensor, idx: Tensor) -> Tensor:
    """``x[..., i, k, :] = s_i - s_{idx[i, k]}`` (shape ``[..., N, K, 4]``)."""
    n, c = s.shape[-2], s.shape[-1]
    src = s.unsqueeze(-3).expand(*s.shape[:-2], n, n, c)
    neighbours = torch.gather(src, -2, idx.unsqueeze(-1).expand(*idx.shape, c))
    return s.unsqueeze(-2) - neighbours


# --------------------------------------------------------------------------- labels


def dangerous_pairs(x: Tensor, is_self: Tensor, r: float, ttc: float) -> Tensor:
    """Pairs already closer than ``r`` or that would be within ``ttc`` at constant velocity.

    ``x`` holds relative states ``[..., 4]``; ``|Δp + Δv t|² = r²`` is ``α t² + β t + γ = 0``
    with ``α = |Δv|²``, ``β = 2 Δp·Δv``, ``γ = |Δp|² - r²``. A pair outside ``r`` is dangerous
    when it approaches (``β < 0``), the roots are real, and the first root is below ``ttc``.
    An agent's own pair is moved 1 m away on each axis so that it is never dangerous.
    """
    px = x[..., 0] + is_self
    py = x[..., 1] + is_self
    vx, vy = x[..., 2], x[..., 3]
    alpha = vx.square() + vy.square()
    beta = 2 * (px * vx + py * vy)
    gamma = px.square() + py.square() - r * r
    disc = beta.square() - 4 * alpha * gamma
    approaching = (gamma > 0) & (beta < 0) & (disc > 0)  # beta < 0 implies alpha > 0
    first_root = (-beta - disc.clamp(min=0).sqrt()) / (2 * alpha).clamp(min=1e-12)
    return (gamma < 0) | (approaching & (first_root < ttc))


def unsafe_agents(s: Tensor, r: float, ttc: float, chunk: int = 256) -> Tensor:
    """Agents with any pair (over all agents) closer than ``r`` or within ``ttc`` of collision.

    ``s`` is ``[N, 4]``; rows are processed ``chunk`` at a time to bound memory at large N.
    """
    n = s.shape[0]
    out = torch.empty(n, dtype=torch.bool, device=s.device)
    for start in range(0, n, chunk):
        rows = s[start : start + chunk]
        x = rows.unsqueeze(1) - s.unsqueeze(0)
        own = torch.arange(start, start + rows.shape[0], device=s.device).unsqueeze(1)
        eye = (torch.arange(n, device=s.device).unsqueeze(0) == own).to(s.dtype)
        out[start : start + chunk] = dangerous_pairs(x, eye, r, ttc).any(dim=1)
    return out


def safety_ratio(s: Tensor, cfg: MethodConfig) -> float:
    """Share of agents in no unsafe pair at state ``s`` (the original's per-step figure)."""
    return 1.0 - float(unsafe_agents(s, cfg.check_dist, cfg.check_ttc).float().mean())
