"""The controllers at test time: LQR, the MACBF policy, and the policy refined on the CBF."""

from __future__ import annotations

import torch
from torch import Tensor, nn

from macbf.config import MethodConfig
from macbf.dynamics import euler_step, lqr_action
from macbf.nets import CBFNet, PolicyNet
from macbf.safety import Neighbourhood, neighbourhood, relative_states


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
