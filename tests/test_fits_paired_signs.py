"""The sign test of paired runs: counts who melted first, censoring included, with the exact p it should
have, holds its size on runs with no effect and finds a halved melting time."""

import math

import numpy as np
import pytest

from twin.fits import FitError, paired_sign_test, simulate_melting_times


def test_pairs_are_ordered_with_their_bounds_and_p_is_the_exact_binomial():
    base = [41.6, 44.8, 9.27, 105.9, 2.33, 30.0, 50.0, 20.0]
    base_cens = [False, True, False, True, False, True, False, False]
    changed = [23.5, 33.2, 5.87, 69.5, 2.87, 40.0, 60.0, 25.0]
    changed_cens = [False, False, False, False, False, True, True, False]
    # changed first: 0 (melt < melt), 1 (melt < bound), 2, 3 (melt < bound); base first: 4, 7
    # (melt < melt), 6 (melt < bound); undecided: 5 (both bounds)
    t = paired_sign_test(base, base_cens, changed, changed_cens)
    assert (t.n_pairs, t.sooner_changed, t.sooner_base, t.undecided) == (8, 4, 3, 1)
    assert t.p_value == pytest.approx(1.0)  # 4 of 7 is as even as 7 pairs get
    one_sided = (math.comb(8, 7) + math.comb(8, 8)) / 2**8
    eight = paired_sign_test([10.0] * 8, [False] * 8, [5.0] * 7 + [20.0], [False] * 8)
    assert (eight.sooner_changed, eight.sooner_base) == (7, 1)
    assert eight.p_value == pytest.approx(2 * one_sided)  # 0.0703


def test_a_run_melted_after_the_other_runs_bound_orders_nothing():
    t = paired_sign_test([50.0], [True], [80.0], [False])
    assert (t.sooner_changed, t.sooner_base, t.undecided, t.p_value) == (0, 0, 1, 1.0)


def test_no_effect_rejects_at_most_as_often_as_the_level_and_a_halved_time_is_found():
    rng = np.random.default_rng(7)
    levels = np.repeat([3.45, 3.6, 3.9, 4.2], 3)
    rejected, found = 0, 0
    trials = 300
    for _ in range(trials):
        horizon = rng.uniform(20.0, 220.0, levels.size)  # stopped at times that ignore the outcome
        _, a, ca = simulate_melting_times(rng, levels, 2.5, 3.225, 1.8, 0.3, horizon)
        _, b, cb = simulate_melting_times(rng, levels, 2.5, 3.225, 1.8, 0.3, horizon[::-1])
        rejected += paired_sign_test(a, ca, b, cb).p_value < 0.05
        _, h, ch = simulate_melting_times(rng, levels, 1.25, 3.225, 1.8, 0.3, horizon[::-1])
        found += paired_sign_test(a, ca, h, ch).p_value < 0.05
    assert rejected / trials <= 0.05  # exact, so conservative: at 12 pairs P(p < 0.05) ≤ 0.039
    assert found / trials > 0.5


@pytest.mark.parametrize(("args", "says"), [
    (([1.0, 2.0], [False], [1.0, 2.0], [False, False]), "equally long"),
    (([1.0], [False], [np.nan], [False]), "finite"),
    (([0.0], [False], [1.0], [False]), "> 0 s"),
])
def test_bad_pairs_say_what_is_wrong(args, says):
    with pytest.raises(FitError, match=says):
        paired_sign_test(*args)
