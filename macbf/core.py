"""MACBF core: dynamics, scenarios, neighbourhoods, labels, networks, losses, refinement, metrics.

Everything works on batched tensors: states ``s`` are ``[..., N, 4]`` (``[x, y, vx, vy]``),
goals ``g`` are ``[..., N, 2]`` and actions ``[..., N, 2]``, so one call handles one scenario
or all the states of a rollout at once. A neighbourhood is the ``TOP_K`` nearest agents of each
agent (itself included), found by :func:`torch.topk` on pairwise distances; relative states are
``x[i, k] = s_i - s_{idx[i, k]}``.
"""

from __future__ import annotations

import math
from typing import NamedTuple

import torch
import torch.nn.functional as F
from torch import Tensor, nn

from macbf.config import MethodConfig

# --------------------------------------------------------------------------- dynamics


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


# --------------------------------------------------------------------------- scenarios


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


def make_scenario(
    kind: str, n: int, cfg: MethodConfig, gen: torch.Generator, **kw: float
) -> tuple[Tensor, Tensor]:
    """A scenario by family name: ``random``, ``circle`` or ``polygon``."""
    if kind == "random":
        return random_scenario(n, cfg, gen, min_dist=kw.get("min_dist"))
    return structured_scenario(
        kind, n, float(kw.get("spacing", 0.25)), gen, sides=int(kw.get("sides", 6))
    )


# --------------------------------------------------------------------------- neighbourhoods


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


# --------------------------------------------------------------------------- networks


def _mlp(sizes: list[int]) -> nn.Sequential:
    """Linear layers with ReLU between them (the original's 1×1 convolutions, row by row)."""
    layers: list[nn.Module] = []
    for i in range(len(sizes) - 1):
        layers.append(nn.Linear(sizes[i], sizes[i + 1]))
        if i < len(sizes) - 2:
            layers.append(nn.ReLU())
    return nn.Sequential(*layers)


def _glorot(module: nn.Module) -> None:
    """TF1's default initialisation: Glorot-uniform weights, zero biases."""
    for m in module.modules():
        if isinstance(m, nn.Linear):
            nn.init.xavier_uniform_(m.weight)
            nn.init.zeros_(m.bias)


class CBFNet(nn.Module):
    """``h``: one barrier value per (agent, neighbour) pair, no pooling.

    Input per pair ``[Δx, Δy, Δvx, Δvy, is_self, d - r]`` through 64-128-64-1; the value is
    zeroed for neighbours beyond ``obs_radius``.
    """

    def __init__(self, dist_min: float = 0.07, obs_radius: float = 1.0) -> None:
        super().__init__()
        self.dist_min, self.obs_radius = dist_min, obs_radius
        self.net = _mlp([6, 64, 128, 64, 1])
        _glorot(self)

    def forward(self, x: Tensor, is_self: Tensor) -> tuple[Tensor, Tensor]:
        """``(h [..., N, K], mask [..., N, K])`` from relative states ``x [..., N, K, 4]``."""
        d = torch.sqrt(x[..., 0].square() + x[..., 1].square() + 1e-4)
        mask = (d <= self.obs_radius).to(x.dtype)
        feats = torch.cat([x, is_self.unsqueeze(-1), (d - self.dist_min).unsqueeze(-1)], dim=-1)
        return self.net(feats).squeeze(-1) * mask, mask


class PolicyNet(nn.Module):
    """``π``: a state-dependent PD law whose four gains come from the neighbourhood.

    Per-neighbour ``[Δs, is_self]`` features (64-128), masked and max-pooled over neighbours,
    concatenated with ``[p - g, v]``, then 64-128-64-4; gains ``k = 2 sigmoid(·) + 0.2`` and
    ``a = -(k1 (x - gx) + k2 vx, k3 (y - gy) + k4 vy)``.
    """

    def __init__(
        self, obs_radius: float = 1.0, gain_span: float = 2.0, gain_min: float = 0.2
    ) -> None:
        super().__init__()
        self.obs_radius, self.gain_span, self.gain_min = obs_radius, gain_span, gain_min
        self.encoder = nn.Sequential(_mlp([5, 64, 128]), nn.ReLU())
        self.head = _mlp([128 + 4, 64, 128, 64, 4])
        _glorot(self)

    def gains(self, x: Tensor, is_self: Tensor, s: Tensor, g: Tensor) -> Tensor:
        """The four gains ``[..., N, 4]`` (order ``k1, k2, k3, k4``)."""
        mask = (x[..., :2].norm(dim=-1) < self.obs_radius).to(x.dtype).unsqueeze(-1)
        feats = self.encoder(torch.cat([x, is_self.unsqueeze(-1)], dim=-1))
        pooled = (feats * mask).amax(dim=-2)  # features are >= 0, so zeroing masks them out
        out = self.head(torch.cat([pooled, goal_error_state(s, g)], dim=-1))
        return self.gain_span * torch.sigmoid(out) + self.gain_min

    def forward(self, x: Tensor, is_self: Tensor, s: Tensor, g: Tensor) -> Tensor:
        """The action ``[..., N, 2]``."""
        k = self.gains(x, is_self, s, g)
        e = goal_error_state(s, g)
        ax = k[..., 0] * e[..., 0] + k[..., 1] * e[..., 2]
        ay = k[..., 2] * e[..., 1] + k[..., 3] * e[..., 3]
        return -torch.stack([ax, ay], dim=-1)


def make_networks(cfg: MethodConfig) -> tuple[CBFNet, PolicyNet]:
    """Fresh CBF and policy networks for the constants of ``cfg``."""
    return (
        CBFNet(cfg.dist_min, cfg.obs_radius),
        PolicyNet(cfg.obs_radius, cfg.gain_span, cfg.gain_min),
    )


# --------------------------------------------------------------------------- losses


LOSS_TERMS = ("dang", "safe", "dang_deriv", "safe_deriv", "action")


def _masked_mean(v: Tensor, m: Tensor) -> Tensor:
    """Per-state masked mean over the (agent, neighbour) pairs, then the mean over states."""
    m = m.to(v.dtype)
    per_state = (v * m).flatten(-2).sum(-1) / (1e-5 + m.flatten(-2).sum(-1))
    return per_state.mean()


def losses(
    cbf: CBFNet, policy: PolicyNet, s: Tensor, g: Tensor, cfg: MethodConfig
) -> dict[str, Tensor]:
    """The unweighted loss terms, their weighted total and accuracies for states ``s``.

    ``s`` may hold a whole rollout (``[T, N, 4]``): each term is the masked mean per state,
    averaged over states, which is the original's gradient accumulation over visited states.
    The derivative uses ``s' = s + dt f(s, π(s))`` with the neighbours of ``s``, so its
    gradient reaches the policy through ``h(s')``.
    """
    nb = neighbourhood(s, cfg.top_k)
    x = relative_states(s, nb.idx)
    h, _ = cbf(x, nb.is_self)
    a = policy(x, nb.is_self, s, g)
    s_next = euler_step(s, a, cfg.dt)
    h_next, _ = cbf(relative_states(s_next, nb.idx), nb.is_self)
    deriv = h_next - h + cfg.dt * cfg.alpha_cbf * h
    dang = dangerous_pairs(x, nb.is_self, cfg.dist_min, cfg.time_to_collision)
    safe = ~dang
    a_ref = lqr_action(s, g)
    out = {
        "dang": _masked_mean(F.relu(h + cfg.eps_dang), dang),
        "safe": _masked_mean(F.relu(-h + cfg.eps_safe), safe),
        "dang_deriv": _masked_mean(F.relu(-deriv + cfg.eps_dang), dang),
        "safe_deriv": _masked_mean(F.relu(-deriv + cfg.eps_safe), safe),
        "action": (a.square().sum(-1) - a_ref.square().sum(-1)).abs().mean(),
    }
    weights = (cfg.w_dang, cfg.w_safe, cfg.w_dang_deriv, cfg.w_safe_deriv, cfg.w_action)
    weighted = sum(w * out[k] for w, k in zip(weights, LOSS_TERMS, strict=True))
    out["total"] = cfg.loss_scale * weighted
    with torch.no_grad():
        out["acc_dang"] = _masked_mean((h <= 0).to(h.dtype), dang)
        out["acc_safe"] = _masked_mean((h > 0).to(h.dtype), safe)
        out["acc_dang_deriv"] = _masked_mean((deriv >= 0).to(h.dtype), dang)
        out["acc_safe_deriv"] = _masked_mean((deriv >= 0).to(h.dtype), safe)
        out["dang_share"] = dang.to(h.dtype).mean()
    return out


def weight_decay(modules: list[nn.Module], coefficient: float) -> Tensor:
    """``coefficient * Σ w² / 2`` over all parameters (TF's ``l2_loss``)."""
    squares = [p.square().sum() for m in modules for p in m.parameters()]
    return coefficient * 0.5 * torch.stack(squares).sum()


# --------------------------------------------------------------------------- control


def _linear_layers(net: nn.Sequential) -> list[tuple[Tensor, Tensor]]:
    return [(m.weight, m.bias) for m in net if isinstance(m, nn.Linear)]


def _violation_grad(
    layers: list[tuple[Tensor, Tensor]], feats: Tensor, target: Tensor
) -> tuple[Tensor, Tensor]:
    """``Σ max(target - h(feats), 0)`` and its gradient with respect to the ``Δv`` features.

    A hand-written backward pass of the CBF's ReLU MLP (the same arithmetic as autograd,
    without its bookkeeping), since refinement runs it thousands of times per episode.
    """
    acts = []
    x = feats
    for k, (w, b) in enumerate(layers):
        x = torch.addmm(b, x, w.T)
        if k < len(layers) - 1:
            x = x.clamp_(min=0)
            acts.append(x)
    gap = target - x.squeeze(-1)
    up = -(gap > 0).to(x.dtype).unsqueeze(-1)  # d max(target - h, 0) / dh
    grad = up * layers[-1][0]  # [P, 64]
    for k in range(len(layers) - 2, -1, -1):
        grad = torch.ops.aten.threshold_backward(grad, acts[k], 0.0)  # ReLU's backward
        w = layers[k][0]
        grad = grad @ (w[:, 2:4] if k == 0 else w)
    return gap.clamp(min=0).sum(), grad


def refine_action(
    cbf: CBFNet, s: Tensor, a: Tensor, nb: Neighbourhood, cfg: MethodConfig, chunk: int = 2048
) -> Tensor:
    """Test-time refinement: gradient steps on a residual that minimise ``Σ max(-d, 0)``.

    ``d = h(s') - h(s) + dt α h(s)`` over observed pairs (masked at ``s`` and ``s'``), summed
    over all agents; ``refine_steps`` plain gradient steps of size ``refine_lr`` on the residual
    of every agent at once. The residual only moves velocities, so ``Δp'`` and the masks at
    ``s'`` are fixed; only pairs that violate the condition give gradient, so the network is
    evaluated only on the pairs that can: those violated at the start and those with an agent
    whose residual has moved. Every other pair keeps its initial, zero, violation (an agent's
    own pair never changes), so the result is that of the all-pairs computation. Pairs go
    through the network ``chunk`` at a time. ``s`` is one scenario ``[N, 4]``.
    """
    if s.dim() != 2:
        raise ValueError(f"refine_action takes one scenario [N, 4], got shape {tuple(s.shape)}")
    n, k = nb.idx.shape
    dt = cfg.dt
    with torch.no_grad():
        h, mask = cbf(relative_states(s, nb.idx), nb.is_self)
        target = h - dt * cfg.alpha_cbf * h  # d >= 0  <=>  h(s') >= target
        x_next = relative_states(euler_step(s, a, dt), nb.idx)
        h_next, mask_next = cbf(x_next, nb.is_self)
        observed = (mask > 0) & (mask_next > 0) & (nb.is_self == 0)
        violated = (h_next < target) & observed
        d_next = torch.sqrt(x_next[..., 0].square() + x_next[..., 1].square() + 1e-4)
        # per pair: [Δp', (Δv' filled in below), is_self = 0, d' - r]
        fixed = torch.cat(
            [
                x_next[..., :2],
                x_next[..., 2:],
                torch.zeros_like(d_next).unsqueeze(-1),
                (d_next - cbf.dist_min).unsqueeze(-1),
            ],
            dim=-1,
        )
        layers = _linear_layers(cbf.net)
        rows = torch.arange(n, device=s.device).unsqueeze(1).expand(n, k)
        v_next = s[:, 2:] + dt * a
        residual = torch.zeros_like(a)
        moved = torch.zeros(n, dtype=torch.bool, device=s.device)
        active = violated
        for _ in range(cfg.refine_steps):
            i, j = rows[active], nb.idx[active]
            if i.numel() == 0:
                break
            feats, tgt = fixed[active], target[active]
            vel = v_next + dt * residual
            feats[:, 2:4] = vel[i] - vel[j]
            grad = torch.zeros_like(residual)
            for c in range(0, i.numel(), chunk):
                sl = slice(c, c + chunk)
                _, g_dv = _violation_grad(layers, feats[sl], tgt[sl])
                grad.index_add_(0, i[sl], dt * g_dv)
                grad.index_add_(0, j[sl], -dt * g_dv)
            step = grad.abs().sum(dim=-1) > 0
            if not bool(step.any()):  # nothing violated: further steps would not move
                break
            residual -= cfg.refine_lr * grad
            moved |= step
            active = observed & (violated | moved.unsqueeze(1) | moved[nb.idx])
    return a + residual


@torch.no_grad()
def act(
    kind: str,
    s: Tensor,
    g: Tensor,
    cfg: MethodConfig,
    cbf: CBFNet | None = None,
    policy: PolicyNet | None = None,
) -> Tensor:
    """The action of controller ``kind``: ``lqr``, ``macbf`` or ``macbf+refine``."""
    if kind == "lqr":
        return lqr_action(s, g)
    if kind not in ("macbf", "macbf+refine"):
        raise ValueError(f"unknown controller {kind!r} (use 'lqr', 'macbf' or 'macbf+refine')")
    if cbf is None or policy is None:
        raise ValueError(f"controller {kind!r} needs the CBF and policy networks")
    nb = neighbourhood(s, cfg.top_k)
    a = policy(relative_states(s, nb.idx), nb.is_self, s, g)
    if kind == "macbf+refine":
        with torch.enable_grad():
            a = refine_action(cbf, s, a, nb, cfg)
    return a


# --------------------------------------------------------------------------- metrics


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


def goal_distances(s: Tensor, g: Tensor) -> Tensor:
    """Distance of each agent to its goal."""
    return (s[..., :2] - g).norm(dim=-1)
