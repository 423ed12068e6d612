"""``benchmarks.async_teacher``'s own parts: the step record across a resume, the budget pace,
the agreement and its breakdown."""

from __future__ import annotations

import numpy as np
import pandas as pd
import pytest

from benchmarks._util import observations
from benchmarks.async_teacher import record, score
from trainer.study import async_run
from trainer.study.asynchronous import AsyncSpec


def test_recorded_steps_survive_a_resume_from_a_checkpoint(tmp_path):
    bodies = observations(25, seed=3)
    log = record.StepLog(tmp_path, flush_every=10)
    for i, body in enumerate(bodies):
        log.add(body, {"action": i % 5, "source": "surrogate", "deferred": i % 2 == 0})
    # A crash after step 24: the 5 rows since the last flush are lost, 20 are on disk.
    assert len(record.read(tmp_path)) == 20
    record.resume(tmp_path, 15)  # the trainer's checkpoint was at 15: drop 15..19
    kept = record.read(tmp_path)
    assert kept["step"].tolist() == list(range(15))
    again = record.StepLog(tmp_path, first_step=15, flush_every=10)
    again.add(bodies[0], None)  # a miss: trained on the env reward alone
    again.close()
    frame = record.read(tmp_path)
    assert frame["step"].tolist() == list(range(16))
    assert frame["action"].iloc[-1] == -1 and frame["source"].iloc[-1] == "miss"
    assert frame["t"].is_monotonic_increasing  # the clock goes on across the resume
    assert record.elapsed(tmp_path) == frame["t"].max() > 0  # what the run's wall time counts


def test_the_training_time_counts_every_start_of_a_resumed_run(tmp_path, monkeypatch):
    from benchmarks.async_teacher.__main__ import timed, training_time

    clock = iter([0.0, 1800.0, 5000.0, 6800.0])
    monkeypatch.setattr(record.time, "monotonic", lambda: next(clock))
    first = record.StepLog(tmp_path / "steps", flush_every=1)  # started at 0
    first.add(observations(1, seed=1)[0], None)  # step 0 at 1,800 s; then a stop
    again = record.StepLog(tmp_path / "steps", first_step=1, flush_every=1)  # at 5,000 s
    again.add(observations(1, seed=2)[0], None)  # step 1, 1,800 s after the resume
    assert record.elapsed(tmp_path / "steps") == 3600.0
    assert timed(tmp_path, "bootstrap_s", 10.0) == {"bootstrap_s": 10.0}
    assert timed(tmp_path, "bootstrap_s", 5.0)["bootstrap_s"] == 15.0  # added across starts
    # The last start took 1,850 s of wall time; the training as a whole, both starts: 3,600.
    assert training_time(tmp_path, 1850.0) == {"bootstrap_s": 15.0, "training_s": 3600.0}
    assert training_time(tmp_path, 4000.0)["training_s"] == 4000.0  # set, not added


def test_the_replays_lateness_adds_up_across_a_resume(tmp_path):
    from benchmarks.async_teacher.phases import Lateness

    path = tmp_path / "lateness.json"
    first = Lateness(path)
    for late in (-0.5, 0.02, 0.3):  # early (it slept), on time, late
        first.add(late)
    assert first.save() == {"steps": 3, "over_100ms": 1, "max_s": 0.3, "paused_s": 0.0}
    first.add(0.05)
    first.pause(120.0)
    assert first.save()["steps"] == 4  # saved again: counted once
    again = Lateness(path)  # a resume
    again.add(np.float64(1.25))  # as the replay's recorded times give it
    again.pause(30.0)
    assert again.save() == {"steps": 5, "over_100ms": 2, "max_s": 1.25, "paused_s": 150.0}


def test_a_pause_of_the_replay_moves_its_clock_on_and_is_not_lateness(tmp_path, monkeypatch):
    from benchmarks.async_teacher import phases

    now = [100.0]
    monkeypatch.setattr(phases.time, "monotonic", lambda: now[0])
    monkeypatch.setattr(phases.time, "sleep", lambda s: now.__setitem__(0, now[0] + s))
    late = phases.Lateness(tmp_path / "lateness.json")
    clock = phases.ReplayClock([0.0, 1.0, 2.0, 3.0], 0, late)
    clock.wait_for(0)
    clock.wait_for(1)
    assert now[0] == 101.0  # it slept until step 1's time
    now[0] += 0.5  # the request took half a second
    clock.wait_for(2)
    assert now[0] == 102.0
    now[0] += 600.0  # SIGSTOP for ten minutes
    clock.wait_for(3)  # sent at once, and the next steps keep their spacing from here
    assert late.save() == {"steps": 4, "over_100ms": 0, "max_s": 0.0, "paused_s": 599.0}
    assert clock.offset == pytest.approx(100.0 + 599.0)


def test_a_backlog_that_builds_up_request_by_request_is_lateness_not_a_pause(tmp_path, monkeypatch):
    from benchmarks.async_teacher import phases

    now = [0.0]
    monkeypatch.setattr(phases.time, "monotonic", lambda: now[0])
    monkeypatch.setattr(phases.time, "sleep", lambda s: now.__setitem__(0, now[0] + s))
    late = phases.Lateness(tmp_path / "lateness.json")
    clock = phases.ReplayClock([float(i) for i in range(100)], 0, late)
    for i in range(100):  # every request takes 30 s against a 1 s spacing: 29 s later each time
        clock.wait_for(i)
        now[0] += 30.0
    saved = late.save()
    assert saved["paused_s"] == 0.0 and saved["over_100ms"] == 99
    assert saved["max_s"] == pytest.approx(99 * 29.0)  # far past PAUSE_S, and reported


class _Admin:
    """What the pacer sees of the oracle: GET and PUT /budget."""

    def __init__(self, limit: int) -> None:
        self.limits = [limit]

    def budget(self):
        return {"limit_calls": self.limits[-1]}

    def set_budget(self, limit_calls: int):
        self.limits.append(limit_calls)


def test_the_pacer_spreads_the_calls_over_the_run():
    spec = AsyncSpec(bootstrap=300, calls=1000, tranche_every=1000)
    limit = spec.tranche_limit
    assert limit(0, 300, 100_000) == 307 and limit(999, 300, 100_000) == 307
    assert limit(1000, 300, 100_000) == 314
    assert limit(99_999, 300, 100_000) == 1000 and limit(10**6, 300, 100_000) == 1000
    assert limit(0, 300, 100_000, 0.25) == 328 and limit(1000, 300, 100_000, 0.25) == 356
    assert limit(24_999, 300, 100_000, 0.25) == 1000 == limit(25_000, 300, 100_000, 0.25)
    # The benchmark's pacer is the study's, following the steps it records, at its --pace.
    admin, step = _Admin(300), [0]
    pacer = async_run.Pacer(admin, lambda: step[0], spec, 300, 100_000, pace=0.25)
    for at in (0, 999, 1000, 30_000, 500):  # the last: a resume from a checkpoint
        step[0] = at
        pacer.step()
    assert admin.limits == [300, 328, 356, 1000]  # 700 calls over 25 tranches; never lowered
    from benchmarks.async_teacher.__main__ import parse

    for bad in ("0", "1.5", "-0.25"):
        with pytest.raises(SystemExit):
            parse(["--pace", bad])
    with pytest.raises(SystemExit):  # 0.005 of 100,000 steps is under one tranche of 1,000
        parse(["--pace", "0.005"])


def test_the_benchmarks_settings_are_checked_as_the_studys(capsys):
    from benchmarks.async_teacher.__main__ import parse

    with pytest.raises(SystemExit):
        parse(["--model", "knn"])
    assert "[async] model must be one of ['rf', 'xgb', 'voting', 'mlp', 'svc']" in (
        capsys.readouterr().err
    )
    with pytest.raises(SystemExit):
        parse(["--distill-every", "1"])
    assert "distill_every must be at least 2" in capsys.readouterr().err
    args = parse(["--bootstrap", "50", "--calls", "400", "--profile", "careful"])
    from benchmarks.async_teacher import phases

    run = phases.job(args)
    assert (run.spec.bootstrap, run.spec.calls, run.link, run.teacher) == (
        50, 400, "claude", "fake:careful"
    )  # fmt: skip
    assert run.cache == args.workdir / "cache" and run.boot == args.workdir / "bootstrap"


def test_agreement_counts_every_step_and_a_miss_disagrees():

    frame = pd.DataFrame(
        {
            "step": range(4),
            "action": [1, 3, -1, 4],
            "source": ["cache", "surrogate", "miss", "surrogate"],
            "deferred": [False, True, False, True],
        }
    )
    out = score.breakdown(frame, [1, 3, 1, 0])
    assert out["agreement"] == 0.5 and out["steps"] == 4
    assert out["by_source"]["surrogate (deferred)"] == {"steps": 2, "agreement": 0.5}
    assert out["by_source"]["miss"]["agreement"] == 0.0
    with pytest.raises(ValueError, match="3 served answers for 2"):
        score.agreement([1, 2, 3], [1, 2])


def test_a_pause_of_the_recorded_run_is_cut_from_the_replays_clock_and_counted_apart():
    """A run stopped for 91 minutes (SIGSTOP of all its processes) asked nothing meanwhile: the
    replay does not wait those minutes, and the wall time says them apart."""
    times = [0.0, 0.05, 0.1, 5481.1, 5481.15, 5481.2]
    assert record.paused(times) == pytest.approx(5481.0)
    assert record.without_pauses(times).tolist() == pytest.approx([0.0, 0.05, 0.1, 0.1, 0.15, 0.2])
    assert record.paused([0.0, 1.0, 30.0]) == 0.0  # a long step (a checkpoint) is work
    assert record.without_pauses([0.0, 1.0, 30.0]).tolist() == [0.0, 1.0, 30.0]
    assert len(record.without_pauses([])) == 0
    # As the benchmark reads them: the step log's column (a pandas Series).
    column = pd.DataFrame({"t": times}).iloc[3:]["t"]  # an index that does not start at 0
    assert record.paused(column) == 0.0 and record.paused(pd.Series(times)) == pytest.approx(5481)
    assert record.without_pauses(column).tolist() == pytest.approx([5481.1, 5481.15, 5481.2])


def test_a_quicker_replay_compresses_the_clock_and_the_teachers_latency_alike():
    """At --replay-speed 3 the requests go three times closer together and the teacher answers
    three times sooner: as many requests arrive per teacher call as in the recorded run."""
    from benchmarks.async_teacher.__main__ import parse
    from benchmarks.async_teacher.phases import replay_clock, replay_fake

    times = [0.0, 0.3, 0.6, 500.6, 500.9]  # a pause of 500 s after step 2
    assert replay_clock(times, 3.0).tolist() == pytest.approx([0.0, 0.1, 0.2, 0.2, 0.3])
    assert replay_clock(times, 1.0).tolist() == pytest.approx(record.without_pauses(times))
    args = parse(["--latency", "1.5", "--replay-speed", "3"])
    fake = replay_fake(args)
    assert fake.latency == pytest.approx(0.5)
    assert parse([]).replay_speed == 3.0
    with pytest.raises(SystemExit):
        parse(["--replay-speed", "0"])


def test_the_heuristics_answers_on_the_recorded_states_set_the_teacher_apart():
    import json

    bodies = [json.dumps(b) for b in observations(60, seed=5)]
    heuristic = score.heuristic_actions(bodies)
    assert len(heuristic) == 60 and set(heuristic) <= set(range(5))
    careful = score.teacher_actions(bodies, score.prompt_teacher("careful"))
    assertive = score.teacher_actions(bodies, score.prompt_teacher("assertive"))
    # The careful teacher has the heuristic's thresholds; the assertive one does not.
    assert score.agreement(heuristic, careful) > score.agreement(heuristic, assertive)
    assert score.agreement(heuristic, careful) >= 0.9


def test_the_queues_counters_add_up_over_the_starts_of_a_resumed_run(tmp_path, monkeypatch):
    from benchmarks.async_teacher import phases

    class Oracle:  # each start's oracle process counts from zero
        def __init__(self, queue):
            self.queue = queue

        def budget(self):
            return {"calls": 7, "queue": self.queue}

    starts = iter([
        Oracle({"asked": 5, "answered": 4, "dropped": 1, "answers": {"LANE_LEFT": 3, "IDLE": 1}}),
        Oracle({"asked": 2, "answered": 2, "failed": {"timeout": 1}, "answers": {"IDLE": 2}}),
    ])  # fmt: skip
    monkeypatch.setattr(phases, "admin", lambda url: next(starts))
    phases.keep_queue_counters(tmp_path, "http://oracle", first_step=0)
    phases.keep_queue_counters(tmp_path, "http://oracle", first_step=5000)
    total = phases.queue_counters(tmp_path)
    assert total["starts"] == 2
    assert (total["asked"], total["answered"], total["dropped"]) == (7, 6, 1)
    assert total["answers"] == {"LANE_LEFT": 3, "IDLE": 3}
    assert total["failed"] == {"timeout": 1}

    def gone(url):
        raise ConnectionError("the oracle is gone")

    monkeypatch.setattr(phases, "admin", gone)
    phases.keep_queue_counters(tmp_path, "http://oracle", first_step=9000)  # said, not raised
    assert phases.queue_counters(tmp_path)["starts"] == 2
    assert phases.queue_counters(tmp_path / "none")["asked"] == 0  # a run not started yet
