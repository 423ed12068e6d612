"""The two networks: the control barrier function ``h`` and the policy ``π``."""

from __future__ import annotations

import torch
from torch import Tensor, nn

from macbf.config import MethodConfig
from macbf.dynamics import goal_error_state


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
