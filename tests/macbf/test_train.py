"""Training: config CLI, a short training lowers the loss, checkpoints resume exactly."""

from __future__ import annotations

import dataclasses
import os
import signal
from pathlib import Path

import pytest
import torch

from common.cli import add_arguments, from_args
from macbf import core, train
from macbf.config import EvalConfig, SelectConfig, TrainConfig


def small(tmp_path: Path, **kw) -> TrainConfig:
    base = {
        "num_agents": 8,
        "rollout_steps": 20,
        "train_steps": 40,
        "log_every": 10,
        "save_every": 20,
        "progress": False,
        "run_dir": str(tmp_path / "run"),
    }
    base.update(kw)
    return TrainConfig(**base)


def test_cli_overrides_every_kind_of_field() -> None:
    import argparse

    parser = argparse.ArgumentParser()
    add_arguments(parser, EvalConfig)
    cfg = from_args(
        EvalConfig,
        parser.parse_args(
            ["--agent-counts", "8", "64", "--refine-lr", "0.5", "--no-figures", "--top-k", "6"]
        ),
    )
    assert cfg.agent_counts == (8, 64) and cfg.refine_lr == 0.5
    assert cfg.figures is False and cfg.top_k == 6
    assert from_args(EvalConfig, parser.parse_args([])) == EvalConfig()


def test_defaults_are_the_issue_constants() -> None:
    cfg = TrainConfig()
    assert (cfg.dt, cfg.top_k, cfg.obs_radius, cfg.dist_min) == (0.1, 12, 1.0, 0.07)
    assert (cfg.time_to_collision, cfg.lr, cfg.alternate_every) == (2.0, 1e-4, 10)
    assert (cfg.refine_steps, cfg.refine_lr, cfg.train_steps, cfg.save_every) == (
        50,
        0.3,
        70000,
        1000,
    )


def test_phases_alternate_every_ten_updates(tmp_path: Path) -> None:
    trainer = train.Trainer(small(tmp_path))
    phases = [trainer.phase(i) for i in range(40)]
    assert phases == ["cbf"] * 10 + ["policy"] * 10 + ["cbf"] * 10 + ["policy"] * 10


def test_rollout_stops_at_goal_and_keeps_visited_states(tmp_path: Path) -> None:
    cfg = small(tmp_path, rollout_steps=50)
    _, policy = core.make_networks(cfg)
    s = torch.zeros(2, 4)
    s[1, 0] = 3.0
    g = s[:, :2].clone()  # already at the goals: one loss state, then stop
    assert train.rollout(policy, s, g, cfg).shape == (1, 2, 4)
    g[:, 1] += 0.5
    states = train.rollout(policy, s, g, cfg)
    assert 1 < states.shape[0] <= 50 and torch.equal(states[0], s)


def _fixed_loss(trainer: train.Trainer, data: list[tuple[torch.Tensor, torch.Tensor]]) -> float:
    with torch.no_grad():
        return sum(
            float(core.losses(trainer.cbf, trainer.policy, s, g, trainer.cfg)["total"])
            for s, g in data
        ) / len(data)


def test_short_training_lowers_the_loss(tmp_path: Path) -> None:
    cfg = small(tmp_path, lr=1e-3, train_steps=40)
    start = train.Trainer(cfg)
    gen = torch.Generator().manual_seed(123)
    data = []
    for _ in range(4):  # held-out visited states of the initial policy
        s, g = core.random_scenario(cfg.num_agents, cfg, gen)
        data.append((train.rollout(start.policy, s, g, cfg), g))
    before = _fixed_loss(start, data)
    trained, history = train.train(cfg)
    assert len(history) == 40
    assert _fixed_loss(trained, data) < 0.7 * before
    assert (Path(cfg.run_dir) / "checkpoints" / "step_000020.pt").exists()
    assert any((Path(cfg.run_dir) / "tb").iterdir())


def test_resume_continues_exactly(tmp_path: Path) -> None:
    straight, _ = train.train(small(tmp_path / "a", train_steps=24))
    train.train(small(tmp_path / "b", train_steps=12))
    resumed, history = train.train(small(tmp_path / "b", train_steps=24, resume="auto"))
    assert resumed.step == 24 and len(history) == 12
    for p, q in zip(straight.policy.parameters(), resumed.policy.parameters(), strict=True):
        assert torch.equal(p, q)
    for p, q in zip(straight.cbf.parameters(), resumed.cbf.parameters(), strict=True):
        assert torch.equal(p, q)


def _same_weights(a: train.Trainer, b: train.Trainer) -> bool:
    pairs = [*zip(a.policy.parameters(), b.policy.parameters(), strict=True)]
    pairs += zip(a.cbf.parameters(), b.cbf.parameters(), strict=True)
    return all(torch.equal(p, q) for p, q in pairs)


def test_init_from_continues_another_run_then_resumes_its_own(tmp_path: Path) -> None:
    straight, _ = train.train(small(tmp_path / "a", train_steps=24, save_every=12))
    start = tmp_path / "a" / "run" / "checkpoints" / "step_000012.pt"
    longer = small(tmp_path / "b", train_steps=24, save_every=6, init_from=str(start))
    assert train.start_path(longer) == start  # nothing in run_dir yet
    continued, history = train.train(longer)
    assert continued.step == 24 and len(history) == 12  # updates 13..24, as run a took them
    assert _same_weights(straight, continued)
    ckpts = sorted(p.name for p in (tmp_path / "b" / "run" / "checkpoints").glob("step_*.pt"))
    assert ckpts == ["step_000018.pt", "step_000024.pt"]
    # the same command line again, further: run_dir's latest.pt wins over --init-from
    again = dataclasses.replace(longer, train_steps=30)
    assert train.start_path(again) == tmp_path / "b" / "run" / "checkpoints" / "latest.pt"
    resumed, history = train.train(again)
    assert resumed.step == 30 and len(history) == 6


def test_loading_keeps_this_configs_learning_rate(tmp_path: Path) -> None:
    train.train(small(tmp_path, train_steps=12, lr=1e-4))  # both phases: both optimisers
    trainer = train.Trainer(small(tmp_path, lr=3e-3))
    trainer.load(tmp_path / "run" / "checkpoints" / "latest.pt")
    assert trainer.step == 12
    for opt in (trainer.opt_cbf, trainer.opt_policy):
        assert [g["lr"] for g in opt.param_groups] == [3e-3]
        assert opt.state  # the Adam moments did come from the checkpoint


def test_sigterm_stops_after_the_update_and_resume_is_exact(tmp_path, monkeypatch) -> None:
    straight, _ = train.train(small(tmp_path / "a", train_steps=24))
    update = train.Trainer.update

    def update_then_signal(self: train.Trainer) -> dict[str, float]:
        stats = update(self)
        if self.step == 7:  # mid-run, between two periodic checkpoints
            os.kill(os.getpid(), signal.SIGTERM)
        return stats

    monkeypatch.setattr(train.Trainer, "update", update_then_signal)
    # Whatever handler was there before (another test in this process may have left the
    # trainer's, as trainer.train.main installs it for its program's life) is put back.
    before = signal.getsignal(signal.SIGTERM)
    stopped, history = train.train(small(tmp_path / "b", train_steps=24))
    assert stopped.step == 7 and len(history) == 7
    assert signal.getsignal(signal.SIGTERM) is before
    latest = tmp_path / "b" / "run" / "checkpoints" / "latest.pt"
    assert torch.load(latest, weights_only=False)["step"] == 7
    resumed, _ = train.train(small(tmp_path / "b", train_steps=24, resume="auto"))
    assert resumed.step == 24 and _same_weights(straight, resumed)


def test_bad_device_and_missing_checkpoints_are_errors(tmp_path: Path) -> None:
    with pytest.raises(ValueError, match="tpu"):
        train.resolve_device("tpu")
    with pytest.raises(FileNotFoundError, match="nope"):
        train.train(small(tmp_path, resume=str(tmp_path / "nope.pt")))
    with pytest.raises(FileNotFoundError, match=r"--init-from .*absent"):
        train.train(small(tmp_path, init_from=str(tmp_path / "absent.pt")))


@pytest.mark.skipif(not torch.cuda.is_available(), reason="no CUDA device")
def test_cuda_training_step(tmp_path: Path) -> None:
    trainer, history = train.train(small(tmp_path, device="cuda", train_steps=2))
    assert next(trainer.cbf.parameters()).is_cuda and len(history) == 2


@pytest.mark.skipif(not torch.cuda.is_available(), reason="no CUDA device")
def test_cuda_run_continues_the_shipped_checkpoint(tmp_path: Path) -> None:
    shipped = Path(__file__).resolve().parents[2] / EvalConfig.checkpoint
    cfg = small(tmp_path, device="cuda", num_agents=32, init_from=str(shipped), train_steps=15002)
    trainer, history = train.train(cfg)  # the generator state stays on the CPU
    assert trainer.step == 15002 and len(history) == 2
    assert next(iter(trainer.opt_cbf.state.values()))["exp_avg"].is_cuda


def test_config_is_stored_in_checkpoints(tmp_path: Path) -> None:
    cfg = small(tmp_path, train_steps=2)
    train.train(cfg)
    ckpt = torch.load(Path(cfg.run_dir) / "checkpoints" / "latest.pt", weights_only=False)
    assert ckpt["config"] == dataclasses.asdict(cfg) and ckpt["step"] == 2


def test_package_entry_point_dispatches(tmp_path: Path) -> None:
    from macbf.__main__ import main

    with pytest.raises(SystemExit) as exc:
        main(["fly"])
    assert exc.value.code == 2
    run_dir = tmp_path / "cli"
    main(["train", "--train-steps", "1", "--num-agents", "4", "--rollout-steps", "3",
          "--no-progress", "--run-dir", str(run_dir)])  # fmt: skip
    assert (run_dir / "checkpoints" / "latest.pt").exists()


def test_help_shows_each_fields_comment(capsys) -> None:
    from macbf.evaluate import main as evaluate_main
    from macbf.train import main as train_main

    for run, expected in (
        (train_main, "--lr LR Adam learning rate of both networks (default: 0.0001)"),
        (evaluate_main, "--agent-counts AGENT_COUNTS [AGENT_COUNTS ...] N values of the table"),
        (evaluate_main, "--figures, --no-figures write plots, trajectory PNGs and the GIF"),
        (train_main, "--dt DT [s] forward-Euler step of the double integrator (default: 0.1)"),
    ):
        with pytest.raises(SystemExit):
            run(["--help"])
        assert expected in " ".join(capsys.readouterr().out.split())


@pytest.mark.parametrize(
    ("cls", "argv", "expected"),
    [  # the command lines of docs/guides/macbf.md, RESULTS.md and macbf/README.md
        (TrainConfig, "--run-dir runs/macbf_32", {"run_dir": "runs/macbf_32"}),
        (TrainConfig, "--run-dir runs/macbf_32 --resume auto", {"resume": "auto"}),
        (TrainConfig, "--device cuda --num-agents 16 --lr 3e-4", {"num_agents": 16, "lr": 3e-4}),
        (TrainConfig, "--run-dir runs/macbf_32 --train-steps 70000", {"train_steps": 70000}),
        (TrainConfig, "--run-dir runs/macbf_long --init-from macbf/checkpoints/macbf_32.pt "
         "--train-steps 70000 --num-threads 1 --no-progress",
         {"run_dir": "runs/macbf_long", "init_from": "macbf/checkpoints/macbf_32.pt",
          "train_steps": 70000, "save_every": 1000, "progress": False}),
        (SelectConfig, "--run-dir runs/macbf_long --validation-seeds 100 101 --num-threads 1 "
         "--out-dir runs/macbf_select",
         {"run_dir": "runs/macbf_long", "validation_seeds": (100, 101), "agents": 1024,
          "min_goal_reach": 0.95, "extra_checkpoints": ("macbf/checkpoints/macbf_32.pt",),
          "out_dir": "runs/macbf_select", "test_seeds_from": 1000}),
        (EvalConfig, "--checkpoint runs/macbf_long/checkpoints/step_040000.pt --num-threads 1 "
         "--out-dir runs/macbf_long_eval",
         {"checkpoint": "runs/macbf_long/checkpoints/step_040000.pt", "seed": 1000,
          "out_dir": "runs/macbf_long_eval", "agent_counts": (8, 32, 128, 512, 1024)}),
        (EvalConfig, "--num-threads 1 --out-dir runs/macbf_32_eval",
         {"checkpoint": "macbf/checkpoints/macbf_32.pt", "out_dir": "runs/macbf_32_eval"}),
        (EvalConfig, "--agent-counts 32 1024 --scenarios random --no-figures",
         {"agent_counts": (32, 1024), "scenarios": ("random",), "figures": False}),
        (EvalConfig, "--num-threads 1", {"num_threads": 1}),
    ],
)  # fmt: skip
def test_documented_command_lines_parse(cls, argv, expected) -> None:
    import argparse

    parser = argparse.ArgumentParser()
    add_arguments(parser, cls)
    cfg = from_args(cls, parser.parse_args(argv.split()))
    assert {name: getattr(cfg, name) for name in expected} == expected
