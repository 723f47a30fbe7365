"""Retrieval metrics, direction-aware AR and the FID trust tools on cases with known answers."""

from __future__ import annotations

import numpy as np
import pytest

from hoisynth.errors import EvaluationError
from hoisynth.eval.feature_metrics import (
    _mmd2_unbiased,
    bootstrap_fid_kid,
    class_matched_indices,
    effective_dimension,
    fid,
    fid_difference_interval,
    fid_subset_spread,
    polynomial_kernel,
)
from hoisynth.eval.retrieval import direction_aware_accuracy, matching_score, r_precision


def _unit(x: np.ndarray) -> np.ndarray:
    return x / np.linalg.norm(x, axis=1, keepdims=True)


# ---------------------------------------------------------------------------- retrieval
def test_r_precision_perfect_chance_and_known_rank():
    rng = np.random.default_rng(0)
    m = _unit(rng.normal(size=(64, 8)))
    assert r_precision(m, m) == (1.0, 1.0, 1.0)
    # Independent latents: chance is k / 32.
    a, b = rng.normal(size=(6400, 8)), rng.normal(size=(6400, 8))
    top = r_precision(a, b, batch_size=32, repetitions=3)
    assert np.allclose(top, (1 / 32, 2 / 32, 3 / 32), atol=0.008)
    # Motions at x = 0 and 10, their texts at x = 2 and 1: for motion 0 the other text (1 away)
    # is nearer than its own (2), for motion 1 too (8 vs 9): top-1 0, top-2 1.
    motion = np.array([[0.0, 0.0], [10.0, 0.0]])
    text = np.array([[2.0, 0.0], [1.0, 0.0]])
    assert r_precision(motion, text, batch_size=2, repetitions=1) == (0.0, 1.0, 1.0)
    text = np.array([[2.0, 0.0], [12.0, 0.0]])  # now both own texts are nearest
    assert r_precision(motion, text, batch_size=2, repetitions=1) == (1.0, 1.0, 1.0)
    text = np.array([[0.0, 3.0], [1.0, 0.0]])  # motion 0 misses top-1 (3 vs 1), motion 1 hits
    assert r_precision(motion, text, batch_size=2, repetitions=1) == (0.5, 1.0, 1.0)
    # identical strings are not competitors
    assert r_precision(motion, text, ["a", "a"], batch_size=2, repetitions=1)[0] == 1.0


def test_matching_score_and_direction_aware_accuracy():
    m = np.array([[1.0, 0.0], [0.0, 1.0]])
    t = np.array([[0.0, 1.0], [0.0, 1.0]])
    assert matching_score(m, t) == pytest.approx((np.sqrt(2) + 0.0) / 2)
    logits = np.array([[2.0, 0.0], [0.0, 1.0], [3.0, 0.0], [0.0, 5.0]])
    forward = np.array([0.9, 0.8, 0.2, 0.7])
    labels = np.array([0, 1, 0, 0])
    # right + forward: rows 0 and 1; row 2 is right but backwards; row 3 is wrong
    assert direction_aware_accuracy(logits, forward, labels) == 0.5
    with pytest.raises(EvaluationError, match="same shape"):
        matching_score(m, t[:1])
    with pytest.raises(EvaluationError, match="must agree"):
        direction_aware_accuracy(logits, forward[:2], labels)
    with pytest.raises(EvaluationError, match="at least 2"):
        r_precision(m[:1], t[:1])


# ---------------------------------------------------------------------------- trust tools
def test_effective_dimension_of_a_known_spectrum():
    rng = np.random.default_rng(1)
    n = 500
    q = rng.normal(size=(n, 6))
    q, _ = np.linalg.qr(q - q.mean(0))  # orthonormal, zero-mean columns
    eig = np.array([50.0, 30.0, 15.0, 4.0, 0.9, 0.1])  # cumulative 0.5 0.8 0.95 0.99 0.999 1
    rot, _ = np.linalg.qr(rng.normal(size=(6, 6)))
    x = (q * np.sqrt(eig * (n - 1))) @ rot.T  # covariance rot diag(eig) rot^T
    assert effective_dimension(x, 0.9) == 3
    assert effective_dimension(x, 0.99) == 4
    assert effective_dimension(x, 0.995) == 5
    assert effective_dimension(x, 1.0) == 6
    with pytest.raises(EvaluationError, match="share"):
        effective_dimension(x, 1.5)


def test_class_matched_indices_follow_the_item_mix():
    ref = np.array(["a"] * 100 + ["b"] * 10 + ["c"] * 5)
    items = np.array(["a", "b", "b", "a"])  # half a, half b, no c
    idx = class_matched_indices(ref, items, seed=0)
    assert len(set(idx)) == len(idx) == 20
    labels, counts = np.unique(ref[idx], return_counts=True)
    assert labels.tolist() == ["a", "b"] and counts.tolist() == [10, 10]
    with pytest.raises(EvaluationError, match="no motion of class d"):
        class_matched_indices(ref, np.array(["d"]))


def test_class_matched_fid_removes_the_class_mix():
    # Two well separated classes; the items are all class 0, the reference is mostly class 1.
    rng = np.random.default_rng(2)
    centers = np.array([[0.0, 0.0], [8.0, 0.0]])
    ref_y = np.array([0] * 200 + [1] * 600)
    ref = centers[ref_y] + rng.normal(size=(800, 2))
    items = centers[0] + rng.normal(size=(200, 2))
    item_y = np.zeros(200, int)
    matched = ref[class_matched_indices(ref_y, item_y)]
    assert fid(items, ref) > 20 and fid(items, matched) < 0.2


def test_bootstrap_intervals():
    rng = np.random.default_rng(3)
    a, b = rng.normal(size=(300, 3)), rng.normal(size=(300, 3)) + 1.0  # true FID = 3
    f, k = bootstrap_fid_kid(a, b, num=100, seed=0)
    assert f.value == pytest.approx(fid(a, b))
    assert f.low < 3.0 < f.high and f.high - f.low < 2.0
    # the KID point value is the unbiased all-pairs MMD^2 on standardised features
    s = b.std(0)
    assert k.value == pytest.approx(_mmd2_unbiased(a / s, b / s))
    assert 0 < k.low < k.value < k.high
    # the same distribution: the KID interval holds 0
    _, k0 = bootstrap_fid_kid(a, rng.normal(size=(300, 3)), num=100)
    assert k0.low < 0 < k0.high
    assert polynomial_kernel(a, b).shape == (300, 300)


def test_paired_fid_difference():
    rng = np.random.default_rng(4)
    ref = rng.normal(size=(200, 3))
    good = rng.normal(size=(100, 3))
    same = fid_difference_interval(good, good, ref, num=50)
    assert same.value == same.low == same.high == 0.0
    bad = good + 1.5
    d = fid_difference_interval(bad, good, ref, num=100)
    assert d.value == pytest.approx(fid(bad, ref) - fid(good, ref))
    assert d.low > 0  # significant
    with pytest.raises(EvaluationError, match="same items"):
        fid_difference_interval(good, good[:50], ref)


def test_fid_subset_spread_known_shift_and_noise_shrinking_with_size():
    rng = np.random.default_rng(5)
    ref_y = np.array([0, 1] * 300)
    ref = rng.normal(size=(600, 3)) + 6.0 * ref_y[:, None]
    item_y = np.array([0, 1] * 200)
    items = rng.normal(size=(400, 3)) + 6.0 * item_y[:, None] + 1.0  # true FID 3 per class mix
    big = fid_subset_spread(items, item_y, ref, ref_y, 300, repeats=8, bootstrap=20)
    small = fid_subset_spread(items, item_y, ref, ref_y, 20, repeats=8, bootstrap=20)
    assert big.minimum <= big.median <= big.maximum
    assert abs(big.median - 3.0) < 0.6  # the shift the items have, class mix removed
    assert small.maximum - small.minimum > big.maximum - big.minimum  # more noise, fewer items
    assert small.interval_width_median > big.interval_width_median
    # one repeat is the FID of that subset against its class-matched reference
    one = fid_subset_spread(items, item_y, ref, ref_y, 50, repeats=1, bootstrap=5, seed=3)
    sel = np.random.default_rng(3).choice(400, 50, replace=False)
    expect = fid(items[sel], ref[class_matched_indices(ref_y, item_y[sel], 0)])
    assert one.median == pytest.approx(expect)
    with pytest.raises(EvaluationError, match="larger than the 400 items"):
        fid_subset_spread(items, item_y, ref, ref_y, 401)
