"""Dynamics, labels, neighbourhoods, networks, losses and refinement against hand-made cases."""

from __future__ import annotations

import math

import pytest
import torch
import torch.nn.functional as F

from macbf import core
from macbf.config import MethodConfig

CFG = MethodConfig()


def pair(p1, v1, p2, v2) -> torch.Tensor:
    return torch.tensor([[*p1, *v1], [*p2, *v2]], dtype=torch.float32)


def pair_labels(s: torch.Tensor, r: float = 0.07, ttc: float = 2.0) -> torch.Tensor:
    nb = core.neighbourhood(s, 12)
    return core.dangerous_pairs(core.relative_states(s, nb.idx), nb.is_self, r, ttc)


# --------------------------------------------------------------------------- dynamics


def test_euler_step_hand_computed() -> None:
    s = torch.tensor([[1.0, 2.0, 0.5, -1.0]])
    a = torch.tensor([[2.0, 3.0]])
    out = core.euler_step(s, a, 0.1)
    assert torch.allclose(out, torch.tensor([[1.05, 1.9, 0.7, -0.7]]))


def test_lqr_action_hand_computed() -> None:
    s = torch.tensor([[1.0, -2.0, 0.5, 1.0]])
    g = torch.tensor([[0.0, 0.0]])
    r3 = math.sqrt(3.0)
    expected = torch.tensor([[-(1.0 + r3 * 0.5), -(-2.0 + r3 * 1.0)]])
    assert torch.allclose(core.lqr_action(s, g), expected)


def test_lqr_drives_agent_to_goal() -> None:
    s = torch.tensor([[0.0, 0.0, 0.0, 0.0]])
    g = torch.tensor([[0.5, -0.3]])
    for _ in range(100):
        s = core.euler_step(s, core.lqr_action(s, g), 0.1)
    assert float(core.goal_distances(s, g)[0]) < 1e-2


# --------------------------------------------------------------------------- labels


def test_head_on_pair_is_dangerous() -> None:
    # 0.5 m apart closing at 2 m/s: within r = 0.07 after (0.5 - 0.07) / 2 = 0.215 s < 2 s.
    labels = pair_labels(pair((0.0, 0.0), (1.0, 0.0), (0.5, 0.0), (-1.0, 0.0)))
    assert labels.tolist() == [[False, True], [False, True]]  # column 0 is the agent itself


def test_diverging_pair_is_safe() -> None:
    labels = pair_labels(pair((0.0, 0.0), (-1.0, 0.0), (0.5, 0.0), (1.0, 0.0)))
    assert not labels.any()


def test_slow_approach_beyond_horizon_is_safe_and_within_is_dangerous() -> None:
    # 0.9 m apart closing at 0.2 m/s: contact after (0.9 - 0.07) / 0.2 = 4.15 s.
    s = pair((0.0, 0.0), (0.1, 0.0), (0.9, 0.0), (-0.1, 0.0))
    assert not pair_labels(s, ttc=2.0).any()
    assert pair_labels(s, ttc=5.0)[:, 1].all()


def test_near_miss_is_safe_and_close_pair_is_dangerous() -> None:
    # Passing 0.2 m apart laterally never comes within r.
    assert not pair_labels(pair((0.0, 0.0), (1.0, 0.0), (0.5, 0.2), (-1.0, 0.0))).any()
    # Already closer than r, even when diverging.
    assert pair_labels(pair((0.0, 0.0), (-1.0, 0.0), (0.05, 0.0), (1.0, 0.0)))[:, 1].all()


def test_unsafe_agents_uses_all_pairs_and_check_thresholds() -> None:
    s = torch.tensor(
        [
            [0.0, 0.0, 1.0, 0.0],  # head-on with agent 1: contact after 0.065 s
            [0.2, 0.0, -1.0, 0.0],
            [5.0, 5.0, 0.0, 0.0],  # alone
        ]
    )
    assert core.unsafe_agents(s, r=0.07, ttc=0.1).tolist() == [True, True, False]
    assert core.unsafe_agents(s, r=0.07, ttc=0.05).tolist() == [False, False, False]
    assert core.unsafe_agents(s, r=0.07, ttc=0.1, chunk=1).tolist() == [True, True, False]


# --------------------------------------------------------------------------- neighbourhoods


def test_neighbourhood_nearest_first_and_self_flag() -> None:
    s = torch.zeros(5, 4)
    s[:, 0] = torch.tensor([0.0, 0.1, 0.3, 0.6, 1.0])
    nb = core.neighbourhood(s, 3)
    assert nb.idx[0].tolist() == [0, 1, 2]
    assert nb.idx[4].tolist() == [4, 3, 2]
    assert torch.equal(nb.is_self[:, 0], torch.ones(5))
    assert nb.is_self[:, 1:].sum() == 0
    x = core.relative_states(s, nb.idx)
    assert torch.allclose(x[0, 1], s[0] - s[1])
    assert core.neighbourhood(s, 12).idx.shape == (5, 5)  # k is capped at N


def test_neighbourhood_batched_matches_per_state() -> None:
    gen = torch.Generator().manual_seed(3)
    states = torch.stack([core.random_scenario(20, CFG, gen)[0] for _ in range(3)])
    batched = core.relative_states(states, core.neighbourhood(states, 12).idx)
    for t in range(3):
        single = core.relative_states(states[t], core.neighbourhood(states[t], 12).idx)
        assert torch.allclose(batched[t], single)


# --------------------------------------------------------------------------- scenarios


@pytest.mark.parametrize("n", [1, 8, 64])
def test_random_scenario_spacing_and_goals(n: int) -> None:
    s, g = core.random_scenario(n, CFG, torch.Generator().manual_seed(n))
    side = math.sqrt(max(1.0, n / 8))
    assert s.shape == (n, 4) and g.shape == (n, 2)
    assert (s[:, 2:] == 0).all()
    assert (s[:, :2] >= 0).all() and (s[:, :2] <= side).all()
    assert ((g - s[:, :2]).abs() <= 0.5).all()
    off_diag = ~torch.eye(n, dtype=torch.bool)
    assert (torch.cdist(s[:, :2], s[:, :2])[off_diag] > CFG.dist_min).all()
    assert (torch.cdist(g, g)[off_diag] > CFG.dist_min).all()


@pytest.mark.parametrize("kind", ["circle", "polygon"])
def test_structured_scenario_swaps_to_antipode(kind: str) -> None:
    s, g = core.structured_scenario(kind, 24, 0.25, torch.Generator().manual_seed(0))
    centre = (s[:, :2] + g) / 2  # antipodal: every start-goal midpoint is the centre
    assert torch.allclose(centre, centre[:1].expand(24, 2), atol=1e-5)
    radii = (s[:, :2] - centre).norm(dim=1)
    assert float(radii.min()) >= math.cos(math.pi / 6) - 1e-4  # circumradius >= 1 m
    gaps = torch.cdist(s[:, :2], s[:, :2]) + 10 * torch.eye(24)
    assert float(gaps.min()) > 0.15


def test_structured_scenario_rejects_bad_kind() -> None:
    with pytest.raises(ValueError, match="square"):
        core.structured_scenario("square", 8, 0.25, torch.Generator())


# --------------------------------------------------------------------------- networks


@pytest.fixture(scope="module")
def nets() -> tuple[core.CBFNet, core.PolicyNet]:
    torch.manual_seed(0)
    return core.make_networks(CFG)


def _scene(n: int = 16, seed: int = 0) -> tuple[torch.Tensor, torch.Tensor]:
    gen = torch.Generator().manual_seed(seed)
    s, g = core.random_scenario(n, CFG, gen)
    s[:, 2:] = torch.randn(n, 2, generator=gen) * 0.5
    return s, g


def test_networks_are_permutation_invariant_in_neighbours(nets) -> None:
    cbf, policy = nets
    s, g = _scene()
    nb = core.neighbourhood(s, 12)
    x = core.relative_states(s, nb.idx)
    perm = torch.randperm(x.shape[1], generator=torch.Generator().manual_seed(1))
    h, _ = cbf(x, nb.is_self)
    h_perm, _ = cbf(x[:, perm], nb.is_self[:, perm])
    assert torch.allclose(h_perm, h[:, perm], atol=1e-6)  # per pair: permuted with the pairs
    a = policy(x, nb.is_self, s, g)
    a_perm = policy(x[:, perm], nb.is_self[:, perm], s, g)
    assert torch.allclose(a_perm, a, atol=1e-6)  # max-pooled: unchanged
    assert not torch.allclose(a, torch.zeros_like(a))


def test_networks_are_equivariant_in_agent_order(nets) -> None:
    cbf, policy = nets
    s, g = _scene()
    perm = torch.randperm(16, generator=torch.Generator().manual_seed(2))
    a = core.act("macbf", s, g, CFG, cbf, policy)
    a_perm = core.act("macbf", s[perm], g[perm], CFG, cbf, policy)
    assert torch.allclose(a_perm, a[perm], atol=1e-5)


def test_neighbours_beyond_radius_are_masked(nets) -> None:
    cbf, policy = nets
    s = torch.tensor([[0.0, 0.0, 0.0, 0.0], [3.0, 0.0, 0.0, 0.0]])
    g = torch.zeros(2, 2)
    nb = core.neighbourhood(s, 12)
    x = core.relative_states(s, nb.idx)
    h, mask = cbf(x, nb.is_self)
    assert mask[:, 1].sum() == 0 and (h[:, 1] == 0).all()
    # moving the far agent elsewhere outside the radius leaves agent 0's action unchanged
    s2 = s.clone()
    s2[1] = torch.tensor([0.0, -4.0, 1.0, 1.0])
    a = core.act("macbf", s, g, CFG, cbf, policy)
    a2 = core.act("macbf", s2, g, CFG, cbf, policy)
    assert torch.allclose(a[0], a2[0])


def test_policy_gains_are_bounded_pd_law(nets) -> None:
    _, policy = nets
    s, g = _scene()
    nb = core.neighbourhood(s, 12)
    x = core.relative_states(s, nb.idx)
    k = policy.gains(x, nb.is_self, s, g)
    assert (k > 0.2).all() and (k < 2.2).all()
    e = core.goal_error_state(s, g)
    a = policy(x, nb.is_self, s, g)
    assert torch.allclose(a[:, 0], -(k[:, 0] * e[:, 0] + k[:, 1] * e[:, 2]))
    assert torch.allclose(a[:, 1], -(k[:, 2] * e[:, 1] + k[:, 3] * e[:, 3]))


# --------------------------------------------------------------------------- losses


def test_losses_of_a_batch_are_the_mean_of_per_state_losses(nets) -> None:
    cbf, policy = nets
    states, g = [], None
    for seed in range(3):
        s, g_seed = _scene(seed=0)
        s[:, 2:] *= seed
        states.append(s)
        g = g_seed
    batch = core.losses(cbf, policy, torch.stack(states), g, CFG)
    singles = [core.losses(cbf, policy, s, g, CFG) for s in states]
    for key in (*core.LOSS_TERMS, "total"):
        mean = sum(float(o[key].detach()) for o in singles) / 3
        assert float(batch[key].detach()) == pytest.approx(mean, rel=1e-5, abs=1e-7)


def test_loss_terms_hand_checked_on_two_agents(nets) -> None:
    cbf, policy = nets
    s = pair((0.0, 0.0), (1.0, 0.0), (0.5, 0.0), (-1.0, 0.0))  # head-on: the pair is dangerous
    g = torch.tensor([[0.5, 0.5], [0.0, 0.5]])
    with torch.no_grad():
        out = core.losses(cbf, policy, s, g, CFG)
        nb = core.neighbourhood(s, 12)
        h, _ = cbf(core.relative_states(s, nb.idx), nb.is_self)
    dang = h[:, 1]  # the other agent in both rows
    assert float(out["dang"]) == pytest.approx(float(F.relu(dang + 1e-3).sum() / (2 + 1e-5)))
    assert float(out["safe"]) == pytest.approx(float(F.relu(-h[:, 0]).sum() / (2 + 1e-5)))
    assert float(out["dang_share"]) == pytest.approx(0.5)
    weighted = (
        2 * out["dang"]
        + out["safe"]
        + 2 * out["dang_deriv"]
        + out["safe_deriv"]
        + 0.01 * out["action"]
    )
    assert float(out["total"]) == pytest.approx(10 * float(weighted))


def test_derivative_loss_reaches_the_policy(nets) -> None:
    cbf, policy = nets
    s, g = _scene()
    policy.zero_grad()
    core.losses(cbf, policy, s, g, CFG)["dang_deriv"].backward()
    grads = [p.grad for p in policy.parameters() if p.grad is not None]
    assert grads and any(float(gr.abs().sum()) > 0 for gr in grads)


# --------------------------------------------------------------------------- refinement


def _refine_all_rows(cbf, s, a, nb, cfg):
    """The plain refinement: every row, every step (reference for the active-row version)."""
    with torch.no_grad():
        h, mask = cbf(core.relative_states(s, nb.idx), nb.is_self)
        target = h - cfg.dt * cfg.alpha_cbf * h
    res = torch.zeros_like(a)
    for _ in range(cfg.refine_steps):
        res.requires_grad_(True)
        s_next = core.euler_step(s, a + res, cfg.dt)
        h_next, mask_next = cbf(core.relative_states(s_next, nb.idx), nb.is_self)
        violation = F.relu(-(h_next - target) * mask * mask_next).sum()
        (grad,) = torch.autograd.grad(violation, res)
        res = (res - cfg.refine_lr * grad).detach()
    return a + res


def _violation(cbf, s, a, nb, cfg) -> float:
    with torch.no_grad():
        h, mask = cbf(core.relative_states(s, nb.idx), nb.is_self)
        h_next, mask_next = cbf(
            core.relative_states(core.euler_step(s, a, cfg.dt), nb.idx), nb.is_self
        )
        d = h_next - h + cfg.dt * cfg.alpha_cbf * h
        return float(F.relu(-d * mask * mask_next).sum())


def test_refinement_equals_all_rows_version_and_lowers_violation(nets) -> None:
    cbf, policy = nets
    cfg = MethodConfig(refine_steps=10)
    s, g = _scene(n=40, seed=5)
    s = torch.cat([s, torch.tensor([[30.0, 30.0, 0.0, 0.0]])])  # an agent alone
    g = torch.cat([g, torch.tensor([[30.5, 30.0]])])
    nb = core.neighbourhood(s, cfg.top_k)
    a = policy(core.relative_states(s, nb.idx), nb.is_self, s, g).detach()
    refined = core.refine_action(cbf, s, a, nb, cfg)
    assert torch.allclose(refined, _refine_all_rows(cbf, s, a, nb, cfg), atol=1e-5)
    before, after = _violation(cbf, s, a, nb, cfg), _violation(cbf, s, refined, nb, cfg)
    assert before > 0 and after < before
    assert torch.equal(refined[-1], a[-1])  # an agent in no pair keeps its action
    assert (refined[:-1] != a[:-1]).any()


def test_act_rejects_unknown_controller_and_missing_networks() -> None:
    s, g = _scene()
    with pytest.raises(ValueError, match="pid"):
        core.act("pid", s, g, CFG)
    with pytest.raises(ValueError, match="needs"):
        core.act("macbf", s, g, CFG)
