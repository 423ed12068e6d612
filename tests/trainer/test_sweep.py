"""``python -m trainer.sweep`` on real Ray clusters with real tiny ``trainer.train`` runs
(highway-env, SB3, the sweep's own heuristic oracle): a sweep SIGKILLed mid-way and resumed by
rerunning it, on a local cluster of its own that the rerun stops at the end; a grid of two
trials on a cluster it joins (``--address``), one trainer SIGKILLed and retried from its
checkpoint, the cluster left running; the study's runs as Tune trials (``--runner ray``) on that
same cluster; bad grids refused before Ray starts (the seeds x grid product is shown in process:
test_a_sweep_file_and_the_command_line_give_one_grid).

Each sweep runs as its own process and each cluster with its own Ray temp directory; whatever
is left of a cluster afterwards is found by that directory and killed by pid."""

from __future__ import annotations

import contextlib
import json
import os
import re
import shutil
import signal
import subprocess
import sys
import tempfile
import time
from collections.abc import Callable, Iterator
from pathlib import Path
from typing import Any

import pytest

from tests.conftest import ROOT, free_port

pytest.importorskip("ray.tune", reason="the sweep extra: pip install 'llm-reward-oracle[sweep]'")

# One Ray cluster at a time: under pytest-xdist (``make test``) these tests share one worker.
pytestmark = [pytest.mark.slow, pytest.mark.xdist_group("ray")]  # Ray and trainer processes

# A few hundred steps, a checkpoint every 50, progress.json every 0.3 s; a cheap road (2 lanes,
# 5 other cars) and the env in the trainer's own process (--no-overlap: a shaped run would start
# a SubprocVecEnv worker that imports highway-env again; tests/trainer/test_overlap.py has that).
TINY = ["--checkpoint-every", "50", "--progress-every", "0.3", "--learning-starts", "50",
        "--net-arch", "32,32", "--buffer-size", "2000", "--no-overlap", "--lanes", "2",
        "--vehicles-count", "5"]  # fmt: skip
RAY_BIN = Path(sys.executable).parent / "ray"


def processes_of(path: Path) -> list[int]:
    """Pids whose command line names ``path`` or that hold a file under it open (Ray's
    processes of a cluster whose temp directory is ``path``)."""
    found = []
    for proc in Path("/proc").iterdir():
        if not proc.name.isdigit() or int(proc.name) == os.getpid():
            continue
        try:
            if str(path) in (proc / "cmdline").read_bytes().decode(errors="replace"):
                found.append(int(proc.name))
                continue
            for fd in (proc / "fd").iterdir():
                if os.readlink(fd).startswith(str(path)):
                    found.append(int(proc.name))
                    break
        except OSError:
            continue
    return found


def kill_processes_of(path: Path) -> None:
    for pid in processes_of(path):
        try:
            os.kill(pid, signal.SIGKILL)
        except ProcessLookupError:
            pass


def alive(pid: int) -> bool:
    try:
        with open(f"/proc/{pid}/stat") as f:
            return f.read().split(")")[-1].split()[0] != "Z"
    except OSError:
        return False


def parent_of(pid: int) -> int | None:
    try:
        with open(f"/proc/{pid}/stat") as f:
            return int(f.read().split(")")[-1].split()[1])
    except OSError:
        return None


@pytest.fixture
def ray_temp() -> Iterator[Path]:
    """A short temp directory of the sweep's own Ray cluster (socket paths are short)."""
    path = Path(tempfile.mkdtemp(prefix="rs-", dir="/tmp"))
    yield path
    kill_processes_of(path)
    shutil.rmtree(path, ignore_errors=True)


def start_sweep(args: list[str], out: Path, ray_temp: Path | None) -> subprocess.Popen[bytes]:
    cmd = [sys.executable, "-m", "trainer.sweep", *args[: args.index("--")], "--out", str(out),
           "--report-every", "0.3"]  # fmt: skip
    if ray_temp is not None:
        cmd += ["--num-cpus", "2", "--ray-temp-dir", str(ray_temp)]
    cmd += args[args.index("--") :]
    env = {**os.environ, "RAY_USAGE_STATS_ENABLED": "0", "PYTHONPATH": str(ROOT)}
    env.pop("ORACLE_URL", None)
    out.parent.mkdir(parents=True, exist_ok=True)
    with (out.parent / f"{out.name}.log").open("ab") as log:
        return subprocess.Popen(cmd, cwd=ROOT, env=env, stdout=log, stderr=subprocess.STDOUT)


def log_of(out: Path) -> str:
    return (out.parent / f"{out.name}.log").read_text(errors="replace")


def wait_for(what: str, cond: Callable[[], Any], proc: subprocess.Popen[bytes], out: Path,
             timeout: float) -> Any:  # fmt: skip
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        if (value := cond()) is not None and value is not False:
            return value
        if proc.poll() is not None:
            tail = log_of(out)[-4000:]
            pytest.fail(f"the sweep ended ({proc.returncode}) before {what}:\n{tail}")
        time.sleep(0.1)
    proc.kill()
    pytest.fail(f"no {what} within {timeout:.0f} s:\n{log_of(out)[-4000:]}")


def finish(proc: subprocess.Popen[bytes], out: Path, timeout: float) -> None:
    try:
        proc.wait(timeout=timeout)
    except subprocess.TimeoutExpired:
        proc.kill()
        pytest.fail(f"the sweep did not finish within {timeout:.0f} s:\n{log_of(out)[-4000:]}")
    assert proc.returncode == 0, log_of(out)[-4000:]


def progress(run_dir: Path) -> dict[str, Any]:
    try:
        return json.loads((run_dir / "progress.json").read_text())
    except (OSError, ValueError):
        return {}


def has_checkpoint(run_dir: Path) -> bool:
    return any((run_dir / "checkpoints").glob("dqn_*_steps.zip"))


def tune_results(out: Path, name: str) -> list[dict[str, Any]]:
    lines = (out / "tune" / name / "result.json").read_text().splitlines()
    return [json.loads(line) for line in lines if line.strip()]


def assert_finished_run(run_dir: Path, total: int, seed: int, shaping: str) -> None:
    p = progress(run_dir)
    assert p["done"] is True and p["timesteps"] == p["total"] == total, p
    assert (run_dir / "model.zip").is_file()
    config = json.loads((run_dir / "config.json").read_text())
    assert (config["seed"], config["shaping"], config["timesteps"]) == (seed, shaping, total)
    assert config["out"] == str(run_dir)
    monitor = (run_dir / "monitor" / "0.monitor.csv").read_text().splitlines()
    assert len(monitor) > 2  # its header lines and at least one episode
    assert list((run_dir / "tb").rglob("events.out.tfevents.*"))
    if shaping == "oracle":  # the sweep's oracle answered nearly every step (the one a kill
        # of the sweep and its oracle interrupts can miss)
        assert p["oracle_asked"] >= 0.9 * total and p["oracle_missed"] < 0.1 * total, p
    else:
        assert "oracle_asked" not in p


def files_of(folder: Path) -> dict[str, int]:
    return {str(p): p.stat().st_mtime_ns for p in folder.rglob("*") if p.is_file()}


@pytest.mark.timeout(900)
def test_a_killed_sweep_resumes_when_run_again_and_keeps_its_finished_trials(tmp_path, ray_temp):
    """On a local cluster of its own (--num-cpus, --ray-temp-dir), stopped at the end."""
    out = tmp_path / "sweep"
    args = ["--grid", "timesteps=50,200", "--", "--shaping", "oracle", *TINY]
    short, long = out / "runs" / "seed-0_timesteps-50", out / "runs" / "seed-0_timesteps-200"
    proc = start_sweep(args, out, ray_temp)
    # The long trial's trainer is frozen (SIGSTOP) at its first checkpoint, then the short one
    # is let finish: the kill finds a finished trial and one mid-way whichever Tune started first
    # and however fast they train (a wait for a window of steps raced on CI's slow 2 cores).
    wait_for("a checkpoint of the long trial", lambda: has_checkpoint(long), proc, out, 400)
    trainer = json.loads((long / "trainer.pid").read_text())["pid"]
    os.kill(trainer, signal.SIGSTOP)
    try:
        assert not progress(long).get("done"), progress(long)  # 150 steps to go at a checkpoint
        wait_for("the short trial done", lambda: progress(short).get("done"), proc, out, 400)
        worker = parent_of(trainer)  # the trial's Ray worker
        proc.send_signal(signal.SIGKILL)  # the sweep's own process: Tune saves nothing more
        proc.wait()
        deadline = time.monotonic() + 60  # the worker ends with the sweep's cluster
        while parent_of(trainer) == worker and time.monotonic() < deadline:
            time.sleep(0.1)
    finally:
        with contextlib.suppress(ProcessLookupError):
            os.kill(trainer, signal.SIGCONT)
    deadline = time.monotonic() + 60  # and the trainer with its worker (it saves and stops)
    while alive(trainer) and time.monotonic() < deadline:
        time.sleep(0.1)
    assert not alive(trainer), "a trainer outlived its killed sweep"
    kill_processes_of(ray_temp)  # Ray 2.61's agents outlive a SIGKILLed driver
    before = files_of(short)
    assert not progress(long).get("done") and progress(long)["timesteps"] < 200

    proc = start_sweep(args, out, ray_temp)
    finish(proc, out, 600)
    assert "resuming the sweep" in log_of(out)
    assert files_of(short) == before  # the finished trial was not run again
    assert len(re.findall(r"^# sweep: ", (short / "train.log").read_text(), re.M)) == 1
    assert_finished_run(long, 200, 0, "oracle")  # the restored trials ask the new oracle
    log = (long / "train.log").read_text()
    assert re.findall(r"^# sweep: .*--resume$", log, re.M)
    assert 50 <= int(re.search(r"resuming \S+ at (\d+) steps", log).group(1)) < 200
    summary = (out / "results.csv").read_text().splitlines()
    assert len(summary) == 3 and all(",done," in line for line in summary[1:])
    # The rerun's local cluster was stopped at the end.
    deadline = time.monotonic() + 30
    while processes_of(ray_temp) and time.monotonic() < deadline:
        time.sleep(0.2)
    assert processes_of(ray_temp) == []


def run_main(argv: list[str], monkeypatch: pytest.MonkeyPatch) -> None:
    import ray

    from trainer.sweep.__main__ import main

    def no_ray(*args: Any, **kwargs: Any) -> None:
        raise AssertionError("Ray was started for a sweep that should have been refused")

    monkeypatch.setattr(ray, "init", no_ray)
    main(argv)


@pytest.mark.parametrize(
    ("argv", "message"),
    [
        (["--grid", "shaping=none,oracle", "--grid", "prompt_variant=full,minimal"],
         "trainer.train has no option --prompt-variant (did you mean --prompt?)"),
        (["--grid", "shaping="], "grid shaping: no value"),
        (["--grid", "shaping=none,off"],
         "trial seed-0_shaping-off: argument --shaping: invalid choice: 'off'"),
        (["--seeds", "0,one"], "seeds must be integers"),
        (["--seeds", ""], "give integers separated by commas"),
        (["--grid", "seed=0,1"], "--seed cannot be swept or fixed"),
        (["--grid", "overlap=on,sometimes"], "--overlap is on or off, got 'sometimes'"),
        (["--grid", "learning-rate=fast"], "argument --learning-rate: invalid float value"),
        (["--", "--timesteps", "0"], "trial seed-0: invalid configuration: timesteps must be >= 1"),
        (["--", "--timestep", "10"], "trainer.train has no option --timestep"),
        (["--", "--out", "elsewhere"], "--out is set by the sweep"),
        (["--grid", "shaping=none,oracle", "--", "--shaping", "oracle"],
         "--shaping is both in the grid and in the train options"),
        (["--grid", "env=roundabout", "--", "--density", "2"], "apply to the highway"),
        (["--cpus-per-trial", "0"], "--cpus-per-trial must be > 0"),
    ],
)  # fmt: skip
def test_a_bad_grid_is_refused_before_ray_starts(argv, message, tmp_path, monkeypatch, capsys):
    out = tmp_path / "sweep"
    args = argv[: argv.index("--")] if "--" in argv else argv
    rest = argv[len(args) :]
    with pytest.raises(SystemExit) as exc:
        run_main([*args, "--out", str(out), *rest], monkeypatch)
    assert exc.value.code == 2
    assert message in capsys.readouterr().err
    assert not out.exists()  # nothing written, nothing started


def test_a_bad_sweep_file_is_refused_with_its_key(tmp_path, monkeypatch, capsys):
    for text, message in [
        ("seeds = [0, 1]\n[grid]\nshaping = 'none'\n", "grid.shaping must be a list"),
        ("seed = [0]\n", "unknown key(s) ['seed']"),
        ("seeds = []\n", "seeds must be a non-empty list of integers"),
        ("[train]\nlerning_rate = 0.1\n", "no option --lerning-rate (did you mean --learning-rate"),
        ("[grid\n", "sweep.toml"),
    ]:
        (tmp_path / "sweep.toml").write_text(text)
        with pytest.raises(SystemExit):
            run_main([str(tmp_path / "sweep.toml"), "--out", str(tmp_path / "o")], monkeypatch)
        assert message in capsys.readouterr().err, text


def test_a_sweep_file_and_the_command_line_give_one_grid(tmp_path):
    from trainer.sweep.grid import expand, load_file, parse_grid

    (tmp_path / "sweep.toml").write_text(
        "seeds = [3, 4]\n[grid]\nnet_arch = [[64, 64], [32]]\noverlap = [true, false]\n"
        "[train]\ntimesteps = 500\nprompt = 'minimal'\nslow = false\n"
    )
    sweep = load_file(tmp_path / "sweep.toml")
    sweep.grid.update(parse_grid(["learning-rate=0.001,0.0005"]))
    sweep.train += ["--gamma", "0.9"]
    trials = {t.name: t for t in expand(sweep)}
    assert len(trials) == 2 * 2 * 2 * 2
    trial = trials["seed-3_learning-rate-0.0005_net-arch-64,64_overlap-off"]
    assert trial.seed == 3
    assert trial.options == ["--timesteps", "500", "--prompt", "minimal", "--no-slow",
                             "--gamma", "0.9", "--net-arch", "64,64", "--no-overlap",
                             "--learning-rate", "0.0005"]  # fmt: skip
    command = trial.command(tmp_path / "run", "http://127.0.0.1:9")
    assert command[:3] == [sys.executable, "-m", "trainer.train"]
    from trainer.train import parse_args

    config, resume = parse_args(command[3:])
    assert (config.seed, config.net_arch, config.overlap, config.learning_rate) == (
        3, (64, 64), False, 0.0005)  # fmt: skip
    assert (config.timesteps, config.prompt, config.gamma, config.env.fast) == (
        500, "minimal", 0.9, True)  # fmt: skip
    assert config.run_dir == tmp_path / "run" and not resume


def test_without_ray_the_sweep_says_how_to_install_it(tmp_path):
    code = (
        "import sys; sys.modules['ray'] = None\n"
        "from trainer.sweep.__main__ import main\n"
        f"sys.exit(main(['--grid', 'shaping=none,oracle', '--out', {str(tmp_path / 'o')!r}]))\n"
    )
    done = subprocess.run([sys.executable, "-c", code], cwd=ROOT, capture_output=True,
                          text=True, timeout=120)  # fmt: skip
    assert done.returncode == 2, done.stderr
    assert "pip install 'llm-reward-oracle[sweep]'" in done.stderr
    assert not (tmp_path / "o").exists()


def test_a_run_directory_held_by_another_trainer_is_not_trained_twice(tmp_path, monkeypatch):
    from trainer.sweep import trial

    monkeypatch.setattr(trial, "LOCK_WAIT_S", 1.0)
    run_dir = tmp_path / "run"
    run_dir.mkdir()
    hold = (
        "import fcntl, os, sys, time; fd = os.open(sys.argv[1], os.O_RDWR | os.O_CREAT); "
        "fcntl.flock(fd, fcntl.LOCK_EX); print('held', flush=True); time.sleep(120)"
    )
    holder = subprocess.Popen([sys.executable, "-c", hold, str(run_dir / trial.LOCK)],
                              stdout=subprocess.PIPE, text=True)  # fmt: skip
    try:
        assert holder.stdout.readline().strip() == "held"
        with pytest.raises(trial.TrialFailed, match="another process still trains"):
            trial._lock(run_dir, "seed-0")
    finally:
        holder.kill()
        holder.wait()
    os.close(trial._lock(run_dir, "seed-0"))  # free once its holder is gone


def readme_section() -> str:
    """The sweeps guide (it was the README's section)."""
    return (ROOT / "docs" / "guides" / "sweeps.md").read_text()


def test_the_readme_examples_are_valid_sweeps(tmp_path, monkeypatch, capsys):
    import shlex

    import trainer.sweep.__main__ as cli
    from trainer.sweep.grid import check, expand, load_file

    section = readme_section()
    toml = section.split("```toml\n")[1].split("```")[0]
    (tmp_path / "my-sweep.toml").write_text(toml)
    trials = expand(load_file(tmp_path / "my-sweep.toml"))
    assert len(trials) == 3 * 2 * 2
    configs = check(trials, tmp_path / "runs", "http://127.0.0.1:9")
    assert {(c.seed, c.learning_rate, c.net_arch) for c in configs} == {
        (s, lr, arch) for s in (0, 1, 2) for lr in (5e-4, 1e-4) for arch in ((256, 256), (64, 64))
    }
    assert all(c.shaping == "oracle" and c.timesteps == 50000 for c in configs)

    shell = section.split("```sh\n")[1].split("```")[0]
    first = shell.split("\n.venv/bin/python -m trainer.sweep ")[1].split("\n.venv")[0]
    argv = shlex.split(first.replace("\\\n", " "))
    planned: list[Any] = []
    monkeypatch.setattr(cli, "run", lambda sweep, trials, shaped, options: planned.append(
        (trials, shaped, options)) or 0)  # fmt: skip
    assert cli.main([*argv[: argv.index("--out") + 1], str(tmp_path / "o"),
                     *argv[argv.index("--out") + 2 :]]) == 0  # fmt: skip
    trials, shaped, options = planned[0]
    assert len(trials) == 8 and shaped and options.oracle_url is None
    assert "seed-1_prompt-minimal_shaping-oracle" in {t.name for t in trials}


def test_a_trials_ray_worker_does_not_import_the_simulator():
    """Each trial's Ray worker imports the trainable (trainer.sweep.trial), not the grid's
    trainer.train: its highway-env, gymnasium, pandas and matplotlib cost every worker of every
    trial about 1.5 s of CPU, for a process that only watches its trainer."""
    heavy = ["trainer.train", "trainer.sweep.grid", "highway_env", "gymnasium", "pandas",
             "matplotlib", "torch", "stable_baselines3"]  # fmt: skip
    code = (
        "import sys, pickle\n"
        "from trainer.sweep.trial import Command, Setup, run_trial\n"
        "setup = Setup({'a': Command('/r', ['-m', 'x'])}, None, 1.0)\n"
        "pickle.loads(pickle.dumps((run_trial, setup)))\n"
        f"print(sorted(m for m in {heavy!r} if m in sys.modules))\n"
    )
    done = subprocess.run([sys.executable, "-c", code], cwd=ROOT, capture_output=True,
                          text=True, timeout=120)  # fmt: skip
    assert done.returncode == 0, done.stderr
    assert done.stdout.strip() == "[]", done.stdout


def test_an_oracle_on_the_loopback_keeps_the_trials_on_this_host():
    from trainer.sweep.trial import is_loopback

    assert is_loopback("http://127.0.0.1:8000") and is_loopback("http://localhost:1")
    assert is_loopback("http://oracle-a:8000,http://[::1]:9")  # one of several URLs
    assert not is_loopback("http://oracle:8000") and not is_loopback("http://10.0.0.7:8000")


@pytest.fixture(scope="module")
def ray_head() -> Iterator[tuple[str, Path]]:
    """A Ray cluster started with ``ray start --head`` and its temp directory, shared by the
    tests that join one (a sweep leaves it running, the study's trials then run on it; these
    tests are last in the module, so that it idles through nothing else); killed at the end by
    that directory."""
    path = Path(tempfile.mkdtemp(prefix="rh-", dir="/tmp"))
    try:
        port = free_port()
        env = {**os.environ, "RAY_USAGE_STATS_ENABLED": "0"}
        head = [str(RAY_BIN), "start", "--head", f"--port={port}", "--num-cpus=2",
                f"--temp-dir={path}", "--include-dashboard=false",
                "--disable-usage-stats"]  # fmt: skip
        started = subprocess.run(head, env=env, capture_output=True, text=True, timeout=240)
        assert started.returncode == 0, started.stdout + started.stderr
        yield f"127.0.0.1:{port}", path
    finally:
        kill_processes_of(path)
        shutil.rmtree(path, ignore_errors=True)


@pytest.mark.timeout(900)
def test_a_grid_on_a_cluster_it_joins_retries_a_killed_trainer_and_leaves_the_cluster_running(
    tmp_path, ray_head
):
    address, head_temp = ray_head
    out, total = tmp_path / "sweep", 200
    # 1 seed x 2 shapings on the cluster's 2 CPUs (a trial holds 1): the seed is --seeds', one
    # trial asks the sweep's own oracle and the other does not.
    args = ["--seeds", "3", "--grid", "shaping=none,oracle", "--max-failures", "1",
            "--address", address, "--", "--timesteps", str(total), *TINY]  # fmt: skip
    proc = start_sweep(args, out, None)
    names = [f"seed-3_shaping-{sh}" for sh in ("none", "oracle")]

    def running_with_checkpoint() -> str | None:
        for name in names:
            run_dir = out / "runs" / name
            p = progress(run_dir)
            if has_checkpoint(run_dir) and 0 < p.get("timesteps", 0) < total - 50:
                return name
        return None

    victim = wait_for("a trial with a checkpoint", running_with_checkpoint, proc, out, 400)
    run_dir = out / "runs" / victim
    killed = json.loads((run_dir / "trainer.pid").read_text())["pid"]
    os.kill(killed, signal.SIGKILL)
    finish(proc, out, 600)

    for shaping in ("none", "oracle"):
        assert_finished_run(out / "runs" / f"seed-3_shaping-{shaping}", total, 3, shaping)
    # The victim was started again by Tune, resumed from its newest checkpoint, and finished.
    log = (run_dir / "train.log").read_text()
    starts = re.findall(r"^# sweep: (.*)$", log, re.M)
    assert len(starts) == 2 and "--resume" not in starts[0] and starts[1].endswith("--resume")
    resumed_at = int(re.search(r"resuming \S+ at (\d+) steps", log).group(1))
    assert 50 <= resumed_at < total
    assert json.loads((run_dir / "trainer.pid").read_text())["pid"] != killed
    # Tune saw the failure, retried the trial once, and every trial's progress as metrics.
    from ray.tune import ExperimentAnalysis

    trials = {str(t): t for t in ExperimentAnalysis(str(out / "tune")).trials}
    assert set(trials) == set(names)
    assert {n: (t.status, t.num_failures) for n, t in trials.items()} == {
        n: ("TERMINATED", 1 if n == victim else 0) for n in names
    }
    for name in names:
        rows = tune_results(out, name)
        steps = [r["timesteps"] for r in rows]
        assert len(rows) >= 3 and steps[0] < total and steps[-1] == total, steps
        assert rows[-1]["trainer_done"] == 1 and rows[-1]["total"] == total
        assert rows[-1]["episodes"] > 0 and "steps_per_s" in rows[-1]
        assert rows[-1]["config"]["shaping"] == name.split("shaping-")[1]
        resumed = [r["attempt_resumed"] for r in rows]
        assert (1 in resumed) == (name == victim)
        again = [r["timesteps"] for r in rows if r["attempt_resumed"]]
        assert again == sorted(again)  # nothing of the killed attempt reported again
        if name == victim:
            assert again[0] > resumed_at
    summary = (out / "results.csv").read_text().splitlines()
    assert len(summary) == 3 and all(",done," in line for line in summary[1:])
    assert processes_of(head_temp), "the sweep stopped a cluster it had only joined"


@pytest.mark.timeout(600)
def test_the_study_trains_its_runs_as_tune_trials_with_runner_ray(tmp_path, ray_head):
    address, _ = ray_head
    out = tmp_path / "study"
    cmd = [sys.executable, "-m", "trainer.study", "studies/smoke.toml", "--out", str(out),
           "--phase", "train", "--runner", "ray", "--address", address, "--parallel", "2",
           "--set", 'arms=["rl"]', "--set", "env.highway.timesteps=60"]  # fmt: skip
    env = {**os.environ, "RAY_USAGE_STATS_ENABLED": "0", "PYTHONPATH": str(ROOT)}
    done = subprocess.run(cmd, cwd=ROOT, env=env, capture_output=True, text=True, timeout=500)
    assert done.returncode == 0, (done.stdout + done.stderr)[-4000:]
    for seed in (0, 1):
        run_dir = out / "runs" / f"highway-rl-s{seed}"
        p = progress(run_dir)
        assert p["done"] and p["timesteps"] == p["total"] == 60, p
        assert (run_dir / "model.zip").is_file()
        assert "--config" in (run_dir / "train.log").read_text()
    from ray.tune import ExperimentAnalysis

    (experiment,) = (out / "tune").glob("train-*")
    trials = ExperimentAnalysis(str(experiment)).trials
    assert sorted((str(t), t.status) for t in trials) == [
        ("highway-rl-s0", "TERMINATED"), ("highway-rl-s1", "TERMINATED")]  # fmt: skip
