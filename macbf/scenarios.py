"""Scenarios: start states and goals of ``N`` agents (random, circle and polygon swaps)."""

from __future__ import annotations

import math

import torch
from torch import Tensor

from macbf.config import MethodConfig


def _resample_until_apart(
    points: Tensor, min_dist: float, draw: _Draw, max_rounds: int = 10_000
) -> Tensor:
    """Redraw every point closer than ``min_dist`` to a lower-indexed one until none is."""
    points = points.clone()
    n = points.shape[0]
    lower = torch.ones(n, n, dtype=torch.bool).tril(-1)  # pairs (i, j) with j < i
    for _ in range(max_rounds):
        close = (torch.cdist(points, points) <= min_dist) & lower
        bad = close.any(dim=1).nonzero().squeeze(1)
        if bad.numel() == 0:
            return points
        points[bad] = draw(bad)
    raise RuntimeError(f"could not place {n} points {min_dist} m apart in {max_rounds} rounds")


class _Draw:
    """Draws replacement points for the given indices (a callable with a generator)."""

    def __init__(self, low: Tensor, high: Tensor, gen: torch.Generator) -> None:
        self.low, self.high, self.gen = low, high, gen

    def __call__(self, idx: Tensor) -> Tensor:
        u = torch.rand(idx.numel(), 2, generator=self.gen)
        low = self.low[idx] if self.low.dim() == 2 else self.low
        high = self.high[idx] if self.high.dim() == 2 else self.high
        return low + u * (high - low)


def random_scenario(
    n: int, cfg: MethodConfig, gen: torch.Generator, min_dist: float | None = None
) -> tuple[Tensor, Tensor]:
    """Starts uniform in ``[0, L]²`` with ``L = sqrt(max(1, N / 8))``, goals ``start + U(±0.5)²``.

    Starts, and goals, are redrawn until all their pairwise distances exceed ``min_dist``
    (default ``cfg.dist_min``); velocities start at zero. Returns ``(s [N, 4], g [N, 2])``.
    """
    if n < 1:
        raise ValueError(f"need at least one agent, got n={n}")
    min_dist = cfg.dist_min if min_dist is None else min_dist
    side = math.sqrt(max(1.0, n / cfg.agents_per_area))
    zero, full = torch.zeros(2), torch.full((2,), side)
    starts = _resample_until_apart(
        _Draw(zero, full, gen)(torch.arange(n)), min_dist, _Draw(zero, full, gen)
    )
    spread = torch.full((n, 2), cfg.goal_spread)
    goal_draw = _Draw(starts - spread, starts + spread, gen)
    goals = _resample_until_apart(goal_draw(torch.arange(n)), min_dist, goal_draw)
    return torch.cat([starts, torch.zeros(n, 2)], dim=1), goals


def _perimeter_points(vertices: Tensor, n: int, offset: float) -> Tensor:
    """``n`` points at equal arc length along the closed polyline ``vertices`` (``[m, 2]``)."""
    edges = torch.roll(vertices, -1, dims=0) - vertices
    lengths = edges.norm(dim=1)
    cum = torch.cat([torch.zeros(1), lengths.cumsum(0)])
    total = float(cum[-1])
    t = (torch.arange(n, dtype=torch.float32) + offset) / n * total
    edge = torch.searchsorted(cum[1:], t, right=True).clamp(max=len(lengths) - 1)
    frac = ((t - cum[edge]) / lengths[edge]).unsqueeze(1)
    return vertices[edge] + frac * edges[edge]


def structured_scenario(
    kind: str, n: int, spacing: float, gen: torch.Generator, sides: int = 6
) -> tuple[Tensor, Tensor]:
    """Agents on a circle (``kind="circle"``) or regular polygon (``"polygon"``) swap to the
    antipodal point (reflection through the centre).

    The size grows with ``n`` so that neighbours start ``spacing`` apart (radius at least 1 m);
    a random phase drawn from ``gen`` makes episodes differ.
    """
    if n < 2:
        raise ValueError(f"a swap needs at least two agents, got n={n}")
    offset = float(torch.rand(1, generator=gen))
    if kind == "circle":
        radius = max(1.0, n * spacing / (2 * math.pi))
        theta = 2 * math.pi * (torch.arange(n, dtype=torch.float32) + offset) / n
        rel = radius * torch.stack([theta.cos(), theta.sin()], dim=1)
    elif kind == "polygon":
        if sides < 3:
            raise ValueError(f"a polygon needs at least 3 sides, got sides={sides}")
        radius = max(1.0, n * spacing / (2 * sides * math.sin(math.pi / sides)))
        phi = 2 * math.pi * torch.arange(sides, dtype=torch.float32) / sides
        rel = _perimeter_points(radius * torch.stack([phi.cos(), phi.sin()], dim=1), n, offset)
    else:
        raise ValueError(f"unknown structured scenario {kind!r} (use 'circle' or 'polygon')")
    centre = torch.full((1, 2), radius)
    starts, goals = centre + rel, centre - rel
    return torch.cat([starts, torch.zeros(n, 2)], dim=1), goals
