"""Feature metrics (FID, KID, DIV, MM, AR) against closed forms and brute force."""

from __future__ import annotations

import itertools

import numpy as np
import pytest
from scipy.special import gammaln

from hoisynth.errors import EvaluationError
from hoisynth.eval.feature_metrics import (
    FeatureMetrics,
    diversity,
    feature_metrics,
    fid,
    frechet_distance,
    kid,
    multimodality,
    repeat_metric,
    top1_accuracy,
)


def _sqrt_spd(m: np.ndarray) -> np.ndarray:
    """Symmetric square root of an SPD matrix by eigendecomposition (independent of sqrtm)."""
    w, v = np.linalg.eigh(m)
    return (v * np.sqrt(w)) @ v.T


# ---------------------------------------------------------------------------- FID
def test_frechet_diagonal_closed_form():
    rng = np.random.default_rng(0)
    mu1, mu2 = rng.normal(size=5), rng.normal(size=5)
    s1, s2 = rng.uniform(0.1, 3.0, 5), rng.uniform(0.1, 3.0, 5)
    expected = np.sum((mu1 - mu2) ** 2) + np.sum(s1 + s2 - 2 * np.sqrt(s1 * s2))
    got = frechet_distance(mu1, np.diag(s1), mu2, np.diag(s2))
    assert got == pytest.approx(expected, rel=1e-10)


def test_frechet_full_covariance_2x2():
    s1 = np.array([[2.0, 0.7], [0.7, 1.0]])
    s2 = np.array([[1.0, -0.3], [-0.3, 0.5]])
    mu1, mu2 = np.array([0.5, -1.0]), np.array([0.0, 1.0])
    # tr sqrt(S1 S2) = tr sqrt(S1^1/2 S2 S1^1/2), the latter SPD so eigh applies.
    r1 = _sqrt_spd(s1)
    tr_cov = np.trace(_sqrt_spd(r1 @ s2 @ r1))
    expected = np.sum((mu1 - mu2) ** 2) + np.trace(s1) + np.trace(s2) - 2 * tr_cov
    assert frechet_distance(mu1, s1, mu2, s2) == pytest.approx(expected, rel=1e-10)
    assert frechet_distance(mu1, s1, mu1, s1) == pytest.approx(0.0, abs=1e-10)


def test_frechet_singular_covariances_finite():
    s = np.zeros((3, 3))
    s[0, 0] = 1.0  # rank one
    assert frechet_distance(np.zeros(3), s, np.ones(3), s) == pytest.approx(3.0, abs=1e-4)


def test_fid_samples_same_and_shifted():
    rng = np.random.default_rng(1)
    a = rng.normal(size=(20000, 4))
    b = rng.normal(size=(20000, 4))
    assert fid(a, b) < 0.01
    shift = np.array([1.0, -2.0, 0.0, 0.5])
    assert fid(a, b + shift) == pytest.approx(np.sum(shift**2), rel=0.02)


# ---------------------------------------------------------------------------- KID
def _kid_brute(x: np.ndarray, y: np.ndarray) -> float:
    d, m = x.shape[1], x.shape[0]

    def k(u, v):
        return (float(np.dot(u, v)) / d + 1.0) ** 3

    kxx = sum(k(x[i], x[j]) for i, j in itertools.permutations(range(m), 2)) / (m * (m - 1))
    kyy = sum(k(y[i], y[j]) for i, j in itertools.permutations(range(m), 2)) / (m * (m - 1))
    kxy = sum(k(x[i], y[j]) for i in range(m) for j in range(m)) / (m * m)
    return kxx + kyy - 2 * kxy


def test_kid_matches_brute_force_whole_set():
    rng = np.random.default_rng(2)
    x, y = rng.normal(size=(7, 3)), rng.normal(0.5, 1.0, size=(7, 3))
    mean, std = kid(x, y, num_subsets=3, subset_size=50)
    assert mean == pytest.approx(_kid_brute(x, y), rel=1e-12)
    assert std == pytest.approx(0.0, abs=1e-12)


def test_kid_same_vs_shifted():
    rng = np.random.default_rng(3)
    a, b = rng.normal(size=(600, 8)), rng.normal(size=(600, 8))
    same, _ = kid(a, b, num_subsets=20, subset_size=300)
    shifted, _ = kid(a, b + 1.0, num_subsets=20, subset_size=300)
    assert abs(same) < 0.01
    assert shifted > 0.5
    assert shifted > 50 * abs(same)


# ---------------------------------------------------------------------------- DIV / MM
def test_diversity_two_points_exact():
    feats = np.array([[0.0, 0.0], [3.0, 0.0]])
    # Pairs are always of distinct samples, so every pair is the 3-apart pair.
    assert diversity(feats, num_pairs=50, seed=4) == pytest.approx(3.0)
    assert diversity(np.ones((10, 3)), num_pairs=50) == 0.0


def test_diversity_standard_normal_expectation():
    d = 32
    feats = np.random.default_rng(5).normal(size=(4000, d))
    # ||x - y|| = sqrt(2) chi_d for iid N(0, I): E = 2 Gamma((d+1)/2) / Gamma(d/2).
    expected = 2 * np.exp(gammaln((d + 1) / 2) - gammaln(d / 2))
    assert diversity(feats, num_pairs=4000, seed=0) == pytest.approx(expected, rel=0.02)
    assert expected == pytest.approx(np.sqrt(2 * d), rel=0.05)


def test_multimodality_closed_form():
    # Class 0: two points 2 apart -> every pair has distance 2; class 1: all identical -> 0;
    # class 2: one sample -> skipped.
    feats = np.array([[0.0, 0.0], [2.0, 0.0], [5.0, 5.0], [5.0, 5.0], [5.0, 5.0], [9.0, 9.0]])
    labels = np.array([0, 0, 1, 1, 1, 2])
    assert multimodality(feats, labels, num_pairs=20) == pytest.approx(1.0)
    names = np.array(["a", "a", "b", "b", "b", "c"])
    assert multimodality(feats, names, num_pairs=20) == pytest.approx(1.0)
    with pytest.raises(EvaluationError, match="at least 2 samples"):
        multimodality(feats[:1], labels[:1])


# ---------------------------------------------------------------------------- AR, repeats
def test_top1_accuracy_exact():
    logits = np.array([[2.0, 1.0, 0.0], [0.0, 1.0, 3.0], [0.0, 5.0, 1.0], [1.0, 0.0, 0.0]])
    assert top1_accuracy(logits, np.array([0, 2, 0, 1])) == pytest.approx(0.5)
    with pytest.raises(EvaluationError, match="class indices"):
        top1_accuracy(logits, np.array([0, 2, 0, 3]))


def test_repeat_metric_and_feature_metrics():
    est = repeat_metric(lambda s: float(s % 2), repetitions=50, seed=0)
    assert 0.2 < est.mean < 0.8 and est.std > 0.3
    rng = np.random.default_rng(6)
    ref = rng.normal(size=(300, 6))
    gen = rng.normal(size=(200, 6))
    labels = rng.integers(0, 4, size=200)
    logits = np.eye(4)[labels] * 5.0
    logits[:50] = np.eye(4)[(labels[:50] + 1) % 4]  # the first 50 are wrong
    out = feature_metrics(
        gen, logits, labels, ref, repetitions=4, seed=0, kid_subsets=5, kid_subset_size=100
    )
    assert isinstance(out, FeatureMetrics)
    assert out.ar.mean == pytest.approx(0.75) and out.ar.std == 0.0
    assert out.fid.mean == pytest.approx(fid(gen, ref)) and out.fid.std == 0.0
    assert out.div.std > 0.0 and out.div.mean == pytest.approx(2 * np.sqrt(3), rel=0.15)
    assert out.mm.mean == pytest.approx(2 * np.sqrt(3), rel=0.25)
    flat = out.as_dict()
    assert flat["ar"] == out.ar.mean and flat["kid_std"] == out.kid.std and flat["repetitions"] == 4
    again = feature_metrics(
        gen, logits, labels, ref, repetitions=4, seed=0, kid_subsets=5, kid_subset_size=100
    )
    assert again == out


# ---------------------------------------------------------------------------- bad input
@pytest.mark.parametrize(
    "call, match",
    [
        (lambda: fid(np.zeros((5, 3)), np.zeros((5, 4))), "different feature sizes"),
        (lambda: fid(np.full((5, 3), np.nan), np.zeros((5, 3))), "NaN"),
        (lambda: kid(np.zeros(5), np.zeros((5, 1))), "must be an"),
        (lambda: diversity(np.zeros((1, 3))), "at least 2"),
        (lambda: multimodality(np.zeros((4, 2)), np.zeros(3)), "shape"),
        (lambda: top1_accuracy(np.zeros((3, 2)), np.zeros((3,), int)[:2]), "shape"),
        (lambda: frechet_distance(np.zeros(2), np.eye(3), np.zeros(2), np.eye(2)), "do not fit"),
        (lambda: kid(np.zeros((5, 2)), np.zeros((5, 2)), num_subsets=0), "num_subsets"),
    ],
)
def test_bad_input_one_line_error(call, match):
    with pytest.raises(EvaluationError, match=match) as info:
        call()
    assert "\n" not in str(info.value)
