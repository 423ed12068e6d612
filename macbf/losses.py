"""The training losses: barrier and derivative terms on dangerous and safe pairs, action."""

from __future__ import annotations

import torch
import torch.nn.functional as F
from torch import Tensor, nn

from macbf.config import MethodConfig
from macbf.dynamics import euler_step, lqr_action
from macbf.nets import CBFNet, PolicyNet
from macbf.safety import dangerous_pairs, neighbourhood, relative_states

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
