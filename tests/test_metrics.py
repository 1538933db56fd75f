"""Metrics against hand-computed episodes, and bootstrap intervals on known distributions."""

from __future__ import annotations

import math

import numpy as np
import pytest

from hybridnav.eval.metrics import (
    METRICS,
    SPL_TOLERANCE,
    aggregate,
    bootstrap_ci,
    bootstrap_ratio_ci,
    episode_metrics,
    format_table,
    soft_spl,
    spl,
)


def rec(success, geo, path, left, steps=10, collisions=0, eid="x"):
    return {
        "episode_id": eid,
        "success": success,
        "geodesic_distance": geo,
        "path_length": path,
        "distance_to_goal": left,
        "steps": steps,
        "collisions": collisions,
    }


# -- one episode --------------------------------------------------------------------------------


def test_spl_by_hand():
    assert spl(True, 10.0, 12.5) == pytest.approx(0.8)
    assert spl(True, 10.0, 10.0) == 1.0
    # Failures count 0, however efficient the walk.
    assert spl(False, 10.0, 10.0) == 0.0
    assert spl(False, 10.0, 40.0, 7.0) == 0.0
    # Success within 0.2 m of the goal: the walk may be up to that much shorter than l,
    # and max(p, l) caps SPL at 1.
    assert spl(True, 5.0, 4.85, 0.15) == 1.0
    # Start on the goal.
    assert spl(True, 0.0, 0.0) == 1.0 and spl(False, 0.0, 0.0) == 0.0


def test_spl_path_shorter_than_possible_is_an_error():
    # Within the grid tolerance the path counts as the shortest one (clamped to SPL 1) ...
    assert spl(True, 10.0, 10.0 - 0.8 * SPL_TOLERANCE) == 1.0
    # ... beyond it no walk can do that: a bug, not an SPL above 1.
    with pytest.raises(ValueError, match="shorter than the geodesic"):
        spl(True, 10.0, 9.0)
    with pytest.raises(ValueError, match="shorter than the geodesic"):
        spl(False, 10.0, 5.0, 4.0)  # even a failure: 5 m walked + 4 m left < 10 m
    with pytest.raises(ValueError, match="shorter than the geodesic"):
        spl(True, 10.0, 9.8, 0.1, tol=0.01)


@pytest.mark.parametrize(
    "args", [(-1.0, 1.0), (1.0, -0.5), (math.nan, 1.0), (1.0, math.inf), ("3", 1.0)]
)
def test_spl_rejects_bad_numbers(args):
    with pytest.raises(ValueError, match="must be"):
        spl(True, *args)


def test_soft_spl_by_hand():
    # 80 % of the way (2 m left of 10) on a walk 25 % longer than needed.
    assert soft_spl(10.0, 12.5, 2.0) == pytest.approx(0.8 * 0.8)
    assert soft_spl(10.0, 10.0, 0.0) == pytest.approx(1.0)
    # Ending farther than it started gives no negative credit.
    assert soft_spl(10.0, 3.0, 12.0) == 0.0
    with pytest.raises(ValueError, match="shorter than the geodesic"):
        soft_spl(10.0, 2.0, 1.0)


# -- over an evaluation -------------------------------------------------------------------------


def test_aggregate_by_hand():
    records = [
        rec(True, 10.0, 10.0, 0.1, steps=50, collisions=0, eid="a"),  # SPL 1
        rec(True, 4.0, 8.0, 0.05, steps=80, collisions=2, eid="b"),  # SPL 0.5
        rec(False, 6.0, 3.0, 4.5, steps=500, collisions=10, eid="c"),  # soft 0.25, SPL 0
        rec(False, 5.0, 12.0, 5.0, steps=20, collisions=0, eid="d"),  # soft 0, SPL 0
    ]
    m = aggregate(records, n_boot=200, seed=0)
    assert list(m) == list(METRICS)
    assert m["success"].mean == pytest.approx(0.5) and m["success"].n == 4
    assert m["spl"].mean == pytest.approx((1.0 + 0.5) / 4)
    # SPL^succ: over the two successes only.
    assert m["spl_succ"].mean == pytest.approx(0.75) and m["spl_succ"].n == 2
    soft = [1.0 * (1 - 0.1 / 10), (1 - 0.05 / 4) * 0.5, 0.25 * 1.0, 0.0]
    assert m["soft_spl"].mean == pytest.approx(np.mean(soft))
    assert m["distance_to_goal"].mean == pytest.approx((0.1 + 0.05 + 4.5 + 5.0) / 4)
    assert m["steps"].mean == pytest.approx(162.5)
    assert m["collisions"].mean == pytest.approx(3.0)
    assert m["path_length"].mean == pytest.approx(33.0 / 4)
    for s in m.values():
        assert s.lo <= s.mean <= s.hi
    # The interval of SPL^succ stays inside the range of the successes' SPLs.
    assert 0.5 <= m["spl_succ"].lo <= m["spl_succ"].hi <= 1.0
    per = episode_metrics(records)
    assert per["spl"].tolist() == pytest.approx([1.0, 0.5, 0.0, 0.0])


def test_no_success_leaves_spl_succ_undefined():
    records = [rec(False, 5.0, 2.0, 4.0), rec(False, 3.0, 1.0, 2.5)]
    m = aggregate(records, n_boot=100)
    assert m["success"].mean == 0.0 and m["spl"].mean == 0.0
    assert m["spl_succ"].mean is None and m["spl_succ"].n == 0
    table = format_table(m)
    line = next(row for row in table.splitlines() if row.startswith("SPL^succ"))
    assert "—" in line and "nan" not in table.lower()


def test_aggregate_names_the_bad_record():
    good = rec(True, 5.0, 6.0, 0.1, eid="ok")
    with pytest.raises(ValueError, match=r"record 1 \(id 'bad'\).*shorter than the geodesic"):
        aggregate([good, rec(True, 10.0, 8.0, 0.1, eid="bad")])
    broken = dict(good, episode_id="nofield")
    del broken["path_length"]
    with pytest.raises(ValueError, match=r"nofield.*missing fields \['path_length'\]"):
        aggregate([good, broken])
    with pytest.raises(ValueError, match="distance_to_goal must be a finite"):
        aggregate([rec(True, 5.0, 6.0, math.nan)])
    with pytest.raises(ValueError, match="no episode records"):
        aggregate([])


def test_aggregate_is_seeded():
    rng = np.random.default_rng(3)
    records = [
        rec(bool(s), 5.0, 5.0 + float(e), 0.1)
        for s, e in zip(rng.random(50) < 0.7, rng.random(50), strict=True)
    ]
    a, b = aggregate(records, seed=1), aggregate(records, seed=1)
    c = aggregate(records, seed=2)
    assert a == b
    assert a["spl"].mean == c["spl"].mean and a["spl"].lo != c["spl"].lo


# -- bootstrap intervals on a known distribution ----------------------------------------------


def test_bootstrap_width_matches_the_normal_approximation():
    # Bernoulli(0.8), n = 400: the 95 % interval of the mean is about 2 * 1.96 * sqrt(pq/n).
    x = (np.random.default_rng(7).random(400) < 0.8).astype(float)
    lo, hi = bootstrap_ci(x, n_boot=1000, seed=0)
    expected = 2 * 1.96 * math.sqrt(0.8 * 0.2 / 400)
    assert hi - lo == pytest.approx(expected, rel=0.2)
    assert lo < x.mean() < hi
    # Many more resamples barely move it: B = 1000 is enough for two decimals.
    lo2, hi2 = bootstrap_ci(x, n_boot=5000, seed=1)
    assert abs(lo2 - lo) < 0.01 and abs(hi2 - hi) < 0.01


def test_bootstrap_covers_the_true_mean_95_percent_of_the_time():
    rng = np.random.default_rng(11)
    trials = 200
    hits = 0
    for t in range(trials):
        x = (rng.random(400) < 0.8).astype(float)
        lo, hi = bootstrap_ci(x, n_boot=1000, seed=t)
        hits += lo <= 0.8 <= hi
    # 95 % nominal; 200 trials give a standard error of about 1.5 points.
    assert 0.90 <= hits / trials <= 0.99


def test_bootstrap_of_a_constant_is_a_point():
    lo, hi = bootstrap_ci(np.full(30, 0.25))
    assert lo == hi == pytest.approx(0.25)
    with pytest.raises(ValueError, match="non-empty"):
        bootstrap_ci([])
    with pytest.raises(ValueError, match="n_boot"):
        bootstrap_ci([1.0, 2.0], n_boot=0)


def test_format_table_shows_intervals():
    records = [rec(True, 5.0, 6.0, 0.1), rec(False, 5.0, 6.0, 3.0), rec(True, 4.0, 4.0, 0.0)]
    m = aggregate(records, n_boot=100)
    table = format_table(m, ["success", "spl", "spl_succ"])
    lines = table.splitlines()
    assert lines[0].split() == ["metric", "mean", "95%", "CI", "n"]
    assert [ln.split()[0] for ln in lines[2:]] == ["Success", "SPL", "SPL^succ"]
    success = lines[2].split()
    assert success[1] == f"{m['success'].mean:.3f}" and success[-1] == "3"
    assert f"[{m['spl'].lo:.3f}, {m['spl'].hi:.3f}]" in lines[3]
    assert lines[4].split()[-1] == "2"  # SPL^succ over the two successes


def test_ratio_interval_pools_episodes_by_their_steps():
    """The rate is pooled (a long episode weighs more), resampled by whole episodes. Two
    episodes, 9 of 10 steps and 0 of 1: half the resamples hold one of each and pool to
    9/11 (their mean of rates would be 0.45), so the middle 20 % of the resamples is 9/11;
    the 95 % interval spans the all-short (0) and all-long (0.9) resamples."""
    num, den = np.array([9.0, 0.0]), np.array([10.0, 1.0])
    assert bootstrap_ratio_ci(num, den, n_boot=4000, seed=1, level=0.2) == pytest.approx(
        (9 / 11, 9 / 11))
    assert bootstrap_ratio_ci(num, den, n_boot=4000, seed=1) == pytest.approx((0.0, 0.9))
    assert bootstrap_ratio_ci(num, den, n_boot=200, seed=3) == bootstrap_ratio_ci(
        num, den, n_boot=200, seed=3)
    # an episode with no steps of the kind counts for nothing, not as a zero rate
    assert bootstrap_ratio_ci([3.0, 0.0], [4.0, 0.0], n_boot=200) == (0.75, 0.75)
    with pytest.raises(ValueError, match="positive sum"):
        bootstrap_ratio_ci([0.0], [0.0])
    with pytest.raises(ValueError, match="one shape"):
        bootstrap_ratio_ci([1.0, 2.0], [1.0])
