"""The calibration's loss (twin/calibration_loss.py) and the bench's laws (twin/bench_laws.py):
censored times are bounds, never values; the median of partly censored realizations is an interval;
the loss of two points is their squared log-ratio."""

import math

import pytest

from twin.bench_laws import CALIBRATION_GAMMA_F, TAU_M, TAU_NC, PowerLaw
from twin.calibration_loss import (
    LogInterval,
    gap,
    loss,
    median_interval,
    ratio_interval,
    term,
    terms,
)


def test_bench_laws_are_the_studys():
    assert TAU_M.at(3.225 + 1.0) == pytest.approx(2.5)
    assert TAU_M.at(3.45) == pytest.approx(2.5 * 0.225 ** -1.8)
    assert TAU_NC[1].at(4.245) == pytest.approx(1.4)
    assert TAU_NC[6].at(3.9) == pytest.approx(1.8 * 0.66 ** -1.6)
    assert TAU_M.at(3.225) == math.inf and TAU_M.at(3.0) == math.inf
    # the first escape comes before the sixth, the sixth before the melting, on the calibration grid
    for g in CALIBRATION_GAMMA_F:
        assert TAU_NC[1].at(g) < TAU_NC[6].at(g) < TAU_M.at(g)
    assert PowerLaw(1.0, 0.0, 1.0).at(2.0) == pytest.approx(0.5)


def test_two_points_give_the_squared_log_ratio():
    a, b = LogInterval.point(10.0), LogInterval.point(2.0)
    assert term(a, b) == pytest.approx(math.log(5.0) ** 2)
    assert term(b, a) == pytest.approx(math.log(5.0) ** 2)
    assert term(a, a) == 0.0


def test_a_censored_run_is_a_bound_not_a_value():
    bound = LogInterval.at_least(10.0)  # did not escape in its 10 s
    assert not bound.exact and bound.seconds() == (pytest.approx(10.0), None)
    # against a bench time of 2 s it is at least (ln 5)², whatever it would have reached later
    assert term(bound, LogInterval.point(2.0)) == pytest.approx(math.log(5.0) ** 2)
    # against a bench time beyond the bound it costs nothing: the run may well have got there
    assert term(bound, LogInterval.point(50.0)) == 0.0
    # a bound never counts as its value: at 10 s against 50 s, a point would cost (ln 5)²
    assert term(LogInterval.point(10.0), LogInterval.point(50.0)) == pytest.approx(math.log(5.0) ** 2)


def test_median_interval_of_partly_censored_realizations():
    # all measured: a point at the median
    m = median_interval([1.0, 2.0, 4.0], [False, False, False])
    assert m.exact and m.seconds()[0] == pytest.approx(2.0)
    # one of three censored above the others: the median is still known
    m = median_interval([1.0, 2.0, 30.0], [False, False, True])
    assert m.exact and m.seconds()[0] == pytest.approx(2.0)
    # two of three censored: the median is at least the median of the lower ends, no upper end
    m = median_interval([1.0, 5.0, 6.0], [False, True, True])
    assert m.seconds() == (pytest.approx(5.0), None)
    # a run censored early may have ended anywhere above: the median lies between 3 and 8 s
    m = median_interval([1.0, 3.0, 8.0], [True, False, False])
    assert m.seconds() == (pytest.approx(3.0), pytest.approx(8.0))
    m = median_interval([1.0, 3.0, 8.0, 9.0], [True, False, False, False])
    lo, hi = m.seconds()
    assert lo == pytest.approx(5.5) and hi == pytest.approx(8.5)


def test_median_interval_refuses_what_it_cannot_read():
    with pytest.raises(ValueError, match="same number"):
        median_interval([1.0, 2.0], [False])
    with pytest.raises(ValueError, match="at least one"):
        median_interval([], [])
    with pytest.raises(ValueError, match="positive finite"):
        median_interval([1.0, 0.0], [False, False])


def test_ratio_and_gap_of_intervals():
    r = ratio_interval(LogInterval.point(6.0), LogInterval.point(2.0))
    assert r.exact and r.seconds()[0] == pytest.approx(3.0)
    # a melting time known only as a lower bound: τ_6 / τ_m has no lower end
    r = ratio_interval(LogInterval.point(6.0), LogInterval.at_least(20.0))
    assert r.lo == -math.inf and r.seconds()[1] == pytest.approx(0.3)
    assert LogInterval.from_dict(r.to_dict()) == r
    assert gap(LogInterval(0.0, 1.0), LogInterval(0.5, 2.0)) == 0.0
    assert gap(LogInterval(0.0, 1.0), LogInterval(3.0, 4.0)) == pytest.approx(2.0)


def test_log_interval_checks_its_ends():
    with pytest.raises(ValueError, match="lo ≤ hi"):
        LogInterval(2.0, 1.0)
    with pytest.raises(ValueError, match="lo ≤ hi"):
        LogInterval(math.nan, 1.0)
    with pytest.raises(ValueError, match="positive finite"):
        LogInterval.point(-1.0)
    with pytest.raises(ValueError, match="positive finite"):
        LogInterval.at_least(math.inf)
    p = LogInterval.point(3.0)
    assert LogInterval.from_dict(p.to_dict()) == p


def test_terms_and_loss_over_a_stage():
    trial = {"tau_1": {3.9: LogInterval.point(2.0), 4.2: LogInterval.point(1.0)},
             "tau_6": {3.9: LogInterval.at_least(3.0), 4.2: LogInterval.point(2.0)}}
    target = {"tau_1": {3.9: LogInterval.point(2.0), 4.2: LogInterval.point(2.0)},
              "tau_6": {3.9: LogInterval.point(6.0), 4.2: LogInterval.point(2.0)}}
    wanted = [("tau_1", 3.9), ("tau_1", 4.2), ("tau_6", 3.9), ("tau_6", 4.2)]
    items = terms(trial, target, wanted)
    assert [i["term"] for i in items] == pytest.approx([0.0, math.log(2.0) ** 2, 0.0, 0.0])
    assert items[2]["trial"] == {"lo": pytest.approx(3.0), "hi": None, "exact": False}
    assert loss(items) == pytest.approx(math.log(2.0) ** 2 / 4)
    # Γ_f matched to 1e-9: 3.3 + 4·0.15 is 3.9
    assert terms(trial, target, [("tau_1", 3.3 + 4 * 0.15)])[0]["term"] == 0.0


def test_terms_refuse_what_was_not_measured():
    trial = {"tau_1": {3.9: LogInterval.point(2.0)}}
    target = {"tau_1": {3.9: LogInterval.point(2.0)}, "tau_m": {3.9: LogInterval.point(9.0)}}
    with pytest.raises(ValueError, match="tau_m at Γ_f 3.9: not measured"):
        terms(trial, target, [("tau_m", 3.9)])
    with pytest.raises(ValueError, match="observable 'tau_2'"):
        terms(trial, target, [("tau_2", 3.9)])
    with pytest.raises(ValueError, match="no terms"):
        loss([])
