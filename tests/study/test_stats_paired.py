"""trainer.study.paired: the paired bootstrap of two arms evaluated on the same episode seeds."""

from __future__ import annotations

import csv
import io
import math

import numpy as np
import pytest

from trainer.study import paired
from trainer.study.paired import (
    PAIRED_METHOD,
    episode_values,
    paired_difference,
    paired_probability_of_improvement,
    shared_episodes,
)
from trainer.study.stats import Interval, difference, probability_of_improvement

FAST = {"reps": 2000}
EPISODES = list(range(1_000_000, 1_000_050))  # the study's held-out seeds of one setting


def crossed_study(rng, *, diff=0.2, seeds=(5, 5), sd_seed=0.05, sd_episode=1.0, sd_noise=0.2):
    """Two arms on the same 50 episodes: value = arm effect + seed effect + episode effect
    (shared by every run: the episode's traffic) + noise. The true difference is ``diff``."""
    episode = rng.normal(0.0, sd_episode, len(EPISODES))

    def arm(effect, n):
        return {
            s: dict(
                zip(
                    EPISODES,
                    effect
                    + rng.normal(0, sd_seed)
                    + episode
                    + rng.normal(0, sd_noise, episode.size),
                    strict=True,
                )
            )
            for s in range(n)
        }

    return arm(diff, seeds[0]), arm(0.0, seeds[1])


def test_the_point_is_the_unpaired_difference_of_the_same_values():
    a, b = crossed_study(np.random.default_rng(1))
    iv = paired_difference(a, b, **FAST)
    unpaired = difference(
        [list(run.values()) for run in a.values()], [list(run.values()) for run in b.values()]
    )
    assert iv.point == pytest.approx(unpaired.point)
    assert paired_difference(a, b, paired=False, **FAST) == difference(
        [list(run.values()) for run in a.values()],
        [list(run.values()) for run in b.values()],
        **FAST,
    )


def test_paired_is_much_narrower_where_the_episode_effect_dominates_and_still_covers():
    rng = np.random.default_rng(2)
    true, studies = 0.2, 300
    hits, paired_widths, unpaired_widths = 0, [], []
    for k in range(studies):
        a, b = crossed_study(rng, diff=true)
        iv = paired_difference(a, b, arms=("rl+llm", "rl"), reps=500, seed=k)
        hits += iv.contains(true)
        paired_widths.append(iv.high - iv.low)
        if k < 20:
            unpaired = paired_difference(a, b, paired=False, reps=500, seed=k)
            unpaired_widths.append(unpaired.high - unpaired.low)
    assert hits / studies >= 0.90  # nominal 0.95; 300 studies give it about +-0.025
    assert np.mean(paired_widths) < 0.5 * np.mean(unpaired_widths)


def test_a_shared_episode_effect_alone_cancels_exactly():
    # Every run is the episode effect plus its arm's constant: the paired difference is exact.
    episode = np.random.default_rng(3).normal(0.0, 5.0, len(EPISODES))
    a = {s: dict(zip(EPISODES, 1.0 + episode, strict=True)) for s in range(3)}
    b = {s: dict(zip(EPISODES, episode, strict=True)) for s in range(4)}
    iv = paired_difference(a, b, **FAST)
    assert iv.point == pytest.approx(1.0)
    assert iv.low == pytest.approx(1.0, abs=1e-12) and iv.high == pytest.approx(1.0, abs=1e-12)
    unpaired = paired_difference(a, b, paired=False, **FAST)
    assert unpaired.point == pytest.approx(1.0) and unpaired.high - unpaired.low > 1.0


def test_identical_single_runs_differ_by_exactly_zero():
    run = dict(zip(EPISODES, np.random.default_rng(4).normal(0.0, 1.0, 50), strict=True))
    assert paired_difference({0: run}, {0: dict(run)}, **FAST) == Interval(0.0, 0.0, 0.0)
    assert paired_difference({None: run}, {None: run}, **FAST) == Interval(0.0, 0.0, 0.0)
    assert paired_difference({0: run}, {0: run}, paired=False, **FAST).high > 0.2


def test_equal_training_seed_numbers_are_not_paired():
    # Seed k of a is seed k of b plus 0.5, seeds far apart: pairing by seed number would give a
    # zero-width interval; they are different runs, so each arm's seeds are resampled alone.
    b = {s: dict.fromkeys(EPISODES, float(3 * s)) for s in range(4)}
    a = {s: {e: v + 0.5 for e, v in run.items()} for s, run in b.items()}
    iv = paired_difference(a, b, **FAST)
    assert iv.point == pytest.approx(0.5)
    assert iv.low < -2.0 and iv.high > 3.0
    relabelled = {s + 10: run for s, run in b.items()}  # the seed numbers carry no meaning
    assert paired_difference(a, relabelled, **FAST) == iv


def test_constant_data_gives_a_zero_width_interval_at_the_value():
    a = {s: dict.fromkeys(EPISODES, 2.0) for s in range(3)}
    b = {s: dict.fromkeys(EPISODES, 0.5) for s in range(5)}
    assert paired_difference(a, b, **FAST) == Interval(1.5, 1.5, 1.5)
    assert paired_probability_of_improvement(a, b, **FAST) == Interval(1.0, 1.0, 1.0)


def test_a_reference_without_training_seeds_is_one_run():
    a, _ = crossed_study(np.random.default_rng(5))
    reference = {None: a[0]}
    iv = paired_difference(a, reference, arms=("rl+llm", "llm"), **FAST)
    assert iv.point == pytest.approx(np.mean([np.mean(list(r.values())) for r in a.values()])
                                     - np.mean(list(a[0].values())))  # fmt: skip
    assert iv.contains(iv.point)


def test_arms_that_do_not_share_their_episode_seeds_are_refused_naming_them():
    a = {0: dict.fromkeys(EPISODES, 1.0), 1: dict.fromkeys(EPISODES, 1.0)}
    b = {0: dict.fromkeys(EPISODES[:-1], 0.0)}
    with pytest.raises(ValueError, match=r"'rl\+async' and 'rl\+llm' do not share") as info:
        paired_difference(a, b, arms=("rl+async", "rl+llm"), **FAST)
    assert "1000049" in str(info.value) and "paired=False" in str(info.value)
    with pytest.raises(ValueError, match="do not share"):
        paired_probability_of_improvement(a, b, arms=("rl+async", "rl+llm"), **FAST)
    # Within one arm too: its runs on different episodes cannot be paired with anything.
    mixed = {0: dict.fromkeys(EPISODES, 1.0), 1: dict.fromkeys(EPISODES[1:], 1.0)}
    with pytest.raises(ValueError, match=r"'x' seed 1 lacks \[1000000\]"):
        shared_episodes(mixed, mixed, arms=("x", "y"))
    # The unpaired method, asked for explicitly, needs no shared episodes.
    assert paired_difference(a, b, paired=False, **FAST) == Interval(1.0, 1.0, 1.0)
    assert paired_probability_of_improvement(a, b, paired=False, **FAST).point == 1.0


def test_nan_values_are_left_out_and_runs_without_values_dropped():
    a = {0: {1: 1.0, 2: math.nan, 3: 3.0}, 1: dict.fromkeys((1, 2, 3), math.nan)}
    b = {0: {1: 0.0, 2: 0.0, 3: 0.0}}
    iv = paired_difference(a, b, **FAST)
    assert iv.point == pytest.approx(2.0)  # run 1 of a has no value: a is run 0 alone
    assert 1.0 <= iv.low <= iv.high <= 3.0
    for empty in ({}, {0: {1: math.nan}}):
        assert math.isnan(paired_difference(empty, b, **FAST).point)
        assert math.isnan(paired_probability_of_improvement(b, empty, **FAST).point)


def test_paired_probability_of_improvement():
    a = {0: {1: 1.0, 2: 1.2}, 1: {1: 1.4, 2: 1.6}, 2: {1: 1.1, 2: 1.3}}
    b = {0: {1: 0.0, 2: 0.2}, 1: {1: 0.5, 2: 0.7}}
    assert paired_probability_of_improvement(a, b, **FAST) == Interval(1.0, 1.0, 1.0)
    assert paired_probability_of_improvement(b, a, **FAST) == Interval(0.0, 0.0, 0.0)
    lower = paired_probability_of_improvement(a, b, higher_is_better=False, **FAST)
    assert lower.point == 0.0
    # Ties count one half; the point is the unpaired function's, on the same per-seed values.
    tied = paired_probability_of_improvement({0: {1: 1.0}, 1: {1: 2.0}}, {0: {1: 1.0}, 1: {1: 0.0}})
    assert tied.point == 0.875
    x, y = crossed_study(np.random.default_rng(6), diff=0.0, sd_seed=0.3)
    iv = paired_probability_of_improvement(x, y, **FAST)
    unpaired = probability_of_improvement(
        [list(r.values()) for r in x.values()], [list(r.values()) for r in y.values()], **FAST
    )
    assert iv.point == unpaired.point
    assert iv.low <= iv.point <= iv.high
    assert paired_probability_of_improvement(x, y, paired=False, **FAST) == unpaired


def test_results_are_deterministic_given_the_seed_and_chunks_change_nothing_but_draws(monkeypatch):
    a, b = crossed_study(np.random.default_rng(7), sd_seed=0.3)
    assert paired_difference(a, b, seed=3, **FAST) == paired_difference(a, b, seed=3, **FAST)
    assert paired_difference(a, b, seed=3, **FAST) != paired_difference(a, b, seed=4, **FAST)
    whole = paired_difference(a, b, **FAST)
    monkeypatch.setattr(paired, "_CHUNK", 300)  # 5 replicates at a time
    chunked = paired_difference(a, b, **FAST)
    assert chunked.point == whole.point
    assert chunked.low == pytest.approx(whole.low, abs=0.1)
    assert chunked.high == pytest.approx(whole.high, abs=0.1)


@pytest.mark.parametrize(("reps", "confidence"), [(0, 0.95), (2.5, 0.95), (100, 1.0), (100, 0)])
def test_bad_settings_are_refused(reps, confidence):
    with pytest.raises(ValueError, match=r"reps|confidence"):
        paired_difference({0: {1: 1.0}}, {0: {1: 0.0}}, reps=reps, confidence=confidence)


CSV_TEXT = """env,setting,arm,seed,run,episode_seed,success,mean_speed
highway,train,rl,0,highway-rl-s0,1000000,True,20.0
highway,train,rl,0,highway-rl-s0,1000001,False,21.0
highway,train,rl,1,highway-rl-s1,1000000,True,22.0
highway,train,rl,1,highway-rl-s1,1000001,,23.0
highway,train,llm,,highway-llm,1000000,True,19.0
highway,train,llm,,highway-llm,1000001,True,18.0
"""


def csv_rows():
    return list(csv.DictReader(io.StringIO(CSV_TEXT)))


def test_episode_values_reads_episode_rows():
    rows = csv_rows()
    rl = episode_values(rows, "rl", "success")
    assert list(rl) == [0, 1]
    assert rl[0] == {1_000_000: 1.0, 1_000_001: 0.0}
    assert rl[1][1_000_000] == 1.0 and math.isnan(rl[1][1_000_001])
    assert episode_values(rows, "llm", "mean_speed") == {None: {1_000_000: 19.0, 1_000_001: 18.0}}
    iv = paired_difference(
        episode_values(rows, "rl", "mean_speed"), episode_values(rows, "llm", "mean_speed"),
        arms=("rl", "llm"), **FAST,
    )  # fmt: skip
    assert iv.point == pytest.approx((20.5 + 22.5) / 2 - 18.5)
    # Episode seeds as ints and as CSV strings are the same episodes.
    ints = {0: {1_000_000: 1.0, 1_000_001: 1.0}}
    texts = {0: {"1000000": 0.0, "1000001": 0.0}}
    assert shared_episodes(rl, ints) == [1_000_000, 1_000_001]
    assert paired_difference(ints, texts, **FAST) == Interval(1.0, 1.0, 1.0)


def test_episode_values_refuses_what_cannot_be_paired():
    rows = csv_rows()
    with pytest.raises(ValueError, match=r"no row of arm 'rl\+llm'.*'llm', 'rl'"):
        episode_values(rows, "rl+llm", "success")
    dilu = [{**row, "setting": "dilu"} for row in rows]
    with pytest.raises(ValueError, match="several \\(env, setting\\)"):
        episode_values(rows + dilu, "rl", "success")
    with pytest.raises(ValueError, match="episode seed 1000000 twice"):
        episode_values([*rows, rows[0]], "rl", "success")
    with pytest.raises(KeyError, match="episode_seed"):
        episode_values([{"arm": "rl", "seed": 0, "success": 1}], "rl", "success")
    mixed = [*rows, {**rows[-1], "arm": "rl"}]
    with pytest.raises(ValueError, match="mixes rows without a training seed"):
        episode_values(mixed, "rl", "success")


def test_the_method_says_what_is_paired():
    assert "same draw is applied to every run of both arms" in PAIRED_METHOD
    assert "training seeds are drawn with replacement on their own" in PAIRED_METHOD
