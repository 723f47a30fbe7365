"""Feature-based motion metrics on action-recognizer embeddings: AR, FID, KID, DIV and MM.

DiffH2O (supplementary B.2) and FlowHOI report these on the features of a pretrained action
classifier (here :mod:`hoisynth.eval.recognition`), following Guo et al. (action-to-motion /
text-to-motion). ``N`` samples, ``D``-dimensional features, ``C`` action classes.

Metrics (definition; our reading in brackets):

- ``ar``: top-1 accuracy ``(1/N) sum_i [argmax_c logits_ic = y_i]`` (FlowHOI S8).
- ``fid``: Frechet distance of Gaussians fitted to generated and reference features,
  ``||mu_a - mu_b||^2 + tr(S_a + S_b - 2 (S_a S_b)^(1/2))``. [Covariances with ``ddof=1``; when
  the product is singular the square root is taken of ``(S_a + eps I)(S_b + eps I)``.]
- ``kid``: Kernel Inception Distance (Binkowski et al. 2018): the unbiased estimator of the
  squared MMD with the cubic polynomial kernel ``k(x, y) = (x.y / D + 1)^3``, averaged over
  ``num_subsets`` random subsets of ``m`` samples from each set (``m`` = ``subset_size`` clipped
  to the smaller set), ``MMD^2_u = sum_{i!=j} k(x_i,x_j)/(m(m-1)) + sum_{i!=j} k(y_i,y_j)/(m(m-1))
  - 2 sum_{i,j} k(x_i,y_j)/m^2``. It can be slightly negative for equal distributions.
  [:func:`feature_metrics` computes it on features divided by the reference's per-dimension
  std, so that the kernel sees values of order one as with Inception features.]
- ``div``: ``(1/S_d) sum_i ||v_i - v'_i||`` over ``S_d = 200`` random pairs of all samples
  (DiffH2O Eq. 7). [Each pair is two *distinct* samples, ``v_i`` uniform and ``v'_i`` uniform
  among the others, so the value is an unbiased estimate of the mean pairwise distance; Guo et
  al.'s two independent index draws may pair a sample with itself, which pulls small sets toward
  0.]
- ``mm``: for each action class the mean distance over ``S_l = 20`` random pairs of distinct
  samples of that class, then the mean over classes (DiffH2O B.2, Guo et al.). [Classes with fewer
  than 2 samples are skipped.]

Repetitions (:func:`feature_metrics`): DIV, MM and KID depend on the random pairs/subsets; they
are computed ``repetitions`` times with independent seeds and reported as mean and standard
deviation (``ddof=0``) over the repetitions, as Guo et al. repeat their evaluation. FID and AR are
deterministic functions of the features, so they are reported with std 0 (the spread over
repeated *generations* is the caller's outer loop).

Trust in the numbers (issue 18):

- ``effective_dimension``: the number of principal components (eigenvalues of the feature
  covariance, largest first) that hold ``share`` (99 %) of the total variance. An embedding that
  only encodes the class has about C - 1 of them.
- ``class_matched_indices``: a reference subset with the same class mix as the evaluated items
  (for each class, ``round(n_c / N * K)`` reference motions of that class drawn without
  replacement, K as large as the scarcest class allows), so FID compares motions within classes
  instead of measuring the class mix.
- ``bootstrap_fid_kid``: percentile 95 % intervals of FID and KID over ``num`` bootstrap
  resamples of **both** sets (items and reference drawn with replacement). KID on a resample is
  the unbiased MMD^2 over all pairs of the resample with the pairs of two copies of the same
  original sample left out (so duplicates do not bias it).
- ``fid_difference_interval``: paired bootstrap interval of ``FID(a) - FID(b)`` for two rows
  evaluated on the same items (the same resampled item indices for both): a difference is
  significant at 95 % when the interval excludes 0.
"""

from __future__ import annotations

import warnings
from collections.abc import Callable
from dataclasses import asdict, dataclass

import numpy as np
from scipy import linalg

from hoisynth.errors import EvaluationError

__all__ = [
    "BootstrapInterval",
    "FeatureMetrics",
    "MetricEstimate",
    "bootstrap_fid_kid",
    "class_matched_indices",
    "diversity",
    "effective_dimension",
    "feature_metrics",
    "fid_difference_interval",
    "fid",
    "frechet_distance",
    "kid",
    "multimodality",
    "polynomial_kernel",
    "repeat_metric",
    "top1_accuracy",
]

#: Largest imaginary part of the covariance square root accepted as numerical noise.
_MAX_IMAG = 1e-3


# ---------------------------------------------------------------------------- input checks
def _features(x: np.ndarray, name: str, min_rows: int = 1) -> np.ndarray:
    """(N, D) finite float64 array or a one-line :class:`EvaluationError`."""
    a = np.asarray(x, dtype=np.float64)
    if a.ndim != 2 or a.shape[1] == 0:
        raise EvaluationError(f"{name} must be an (N, D) feature array, got shape {a.shape}")
    if a.shape[0] < min_rows:
        raise EvaluationError(
            f"{name} has {a.shape[0]} samples but at least {min_rows} are needed; pass more"
        )
    if not np.isfinite(a).all():
        raise EvaluationError(f"{name} contains NaN or inf values; check the embeddings")
    return a


def _same_dim(a: np.ndarray, b: np.ndarray, names: str) -> None:
    if a.shape[1] != b.shape[1]:
        raise EvaluationError(
            f"{names} have different feature sizes ({a.shape[1]} vs {b.shape[1]}); embed both "
            "with the same recognizer"
        )


def _positive_int(value: int, name: str, minimum: int = 1) -> int:
    if isinstance(value, bool) or not isinstance(value, int | np.integer) or value < minimum:
        raise EvaluationError(f"{name} must be an integer >= {minimum}, got {value!r}")
    return int(value)


# ---------------------------------------------------------------------------- FID
def _sqrtm_checked(m: np.ndarray, check_residual: bool = True) -> np.ndarray | None:
    """``sqrtm(m)``, or None when it is not finite or (checked) does not square back to ``m``."""
    with warnings.catch_warnings():
        # Singular products warn; the residual check below decides whether to retry.
        warnings.simplefilter("ignore", linalg.LinAlgWarning)
        root = linalg.sqrtm(m)
    if not np.isfinite(root).all():
        return None
    residual = np.linalg.norm(root @ root - m) if check_residual else 0.0
    if residual > 1e-6 * max(1.0, float(np.linalg.norm(m))):
        return None
    return root


def frechet_distance(
    mu1: np.ndarray, sigma1: np.ndarray, mu2: np.ndarray, sigma2: np.ndarray, eps: float = 1e-6
) -> float:
    """Frechet distance between N(mu1, sigma1) and N(mu2, sigma2).

    Args:
        mu1, mu2: (D,) means.
        sigma1, sigma2: (D, D) symmetric positive semi-definite covariances.
        eps: diagonal offset added to both covariances when the square root of their product is
            not finite or inaccurate (singular covariances, e.g. fewer samples than dimensions).

    Returns:
        ``||mu1 - mu2||^2 + tr(sigma1 + sigma2 - 2 sqrt(sigma1 sigma2))`` (>= 0; tiny negative
        round-off is clipped to 0).
    """
    mu1, mu2 = (
        np.atleast_1d(np.asarray(mu1, np.float64)),
        np.atleast_1d(np.asarray(mu2, np.float64)),
    )
    s1, s2 = (
        np.atleast_2d(np.asarray(sigma1, np.float64)),
        np.atleast_2d(np.asarray(sigma2, np.float64)),
    )
    d = mu1.shape[0]
    if mu1.shape != (d,) or mu2.shape != (d,) or s1.shape != (d, d) or s2.shape != (d, d):
        raise EvaluationError(
            f"means and covariances do not fit: mu {mu1.shape}/{mu2.shape}, sigma "
            f"{s1.shape}/{s2.shape}; pass (D,) means and (D, D) covariances"
        )
    for value, name in ((mu1, "mu1"), (mu2, "mu2"), (s1, "sigma1"), (s2, "sigma2")):
        if not np.isfinite(value).all():
            raise EvaluationError(f"{name} contains NaN or inf values; check the features")
    diff = mu1 - mu2
    covmean = _sqrtm_checked(s1 @ s2)
    if covmean is None:
        offset = np.eye(d) * eps
        covmean = _sqrtm_checked((s1 + offset) @ (s2 + offset), check_residual=False)
        if covmean is None:
            raise EvaluationError(
                "the covariance product has no usable square root; check the features for "
                "degenerate (constant or duplicated) dimensions"
            )
    if np.iscomplexobj(covmean):
        # sqrtm of a product of PSD matrices is real in exact arithmetic; round-off adds small
        # imaginary parts, large ones mean the covariances are broken.
        if np.max(np.abs(covmean.imag)) > _MAX_IMAG * max(1.0, np.max(np.abs(covmean.real))):
            raise EvaluationError(
                "covariance square root has a large imaginary part; the covariances are not "
                "positive semi-definite, check the features"
            )
        covmean = covmean.real
    value = diff @ diff + np.trace(s1) + np.trace(s2) - 2.0 * np.trace(covmean)
    return float(max(value, 0.0))


def fid(feats_a: np.ndarray, feats_b: np.ndarray) -> float:
    """Frechet distance between Gaussians fitted to (N, D) and (M, D) features (N, M >= 2)."""
    a = _features(feats_a, "feats_a", 2)
    b = _features(feats_b, "feats_b", 2)
    _same_dim(a, b, "feats_a and feats_b")
    cov_a = np.atleast_2d(np.cov(a, rowvar=False))
    cov_b = np.atleast_2d(np.cov(b, rowvar=False))
    return frechet_distance(a.mean(0), cov_a, b.mean(0), cov_b)


# ---------------------------------------------------------------------------- KID
def polynomial_kernel(x: np.ndarray, y: np.ndarray) -> np.ndarray:
    """(N, M) kernel ``(x.y / D + 1)^3`` of (N, D) and (M, D) features."""
    return (x @ y.T / x.shape[1] + 1.0) ** 3


def _mmd2_unbiased(x: np.ndarray, y: np.ndarray) -> float:
    m = x.shape[0]
    kxx, kyy, kxy = polynomial_kernel(x, x), polynomial_kernel(y, y), polynomial_kernel(x, y)
    off = m * (m - 1)
    return float(
        (kxx.sum() - np.trace(kxx)) / off + (kyy.sum() - np.trace(kyy)) / off - 2 * kxy.mean()
    )


def kid(
    feats_a: np.ndarray,
    feats_b: np.ndarray,
    num_subsets: int = 100,
    subset_size: int = 1000,
    seed: int = 0,
) -> tuple[float, float]:
    """Kernel Inception Distance: mean and std (``ddof=0``) of the unbiased MMD^2 over subsets.

    Each subset draws ``m = min(subset_size, N, M)`` samples without replacement from each set;
    with ``m`` equal to both set sizes every subset is the whole set (std 0).
    """
    a = _features(feats_a, "feats_a", 2)
    b = _features(feats_b, "feats_b", 2)
    _same_dim(a, b, "feats_a and feats_b")
    num_subsets = _positive_int(num_subsets, "num_subsets")
    m = min(_positive_int(subset_size, "subset_size", 2), a.shape[0], b.shape[0])
    rng = np.random.default_rng(seed)
    values = np.empty(num_subsets)
    for i in range(num_subsets):
        ia = rng.choice(a.shape[0], m, replace=False)
        ib = rng.choice(b.shape[0], m, replace=False)
        values[i] = _mmd2_unbiased(a[ia], b[ib])
    return float(values.mean()), float(values.std())


# ---------------------------------------------------------------------------- DIV / MM
def _mean_pair_distance(x: np.ndarray, num_pairs: int, rng: np.random.Generator) -> float:
    """Mean distance over ``num_pairs`` random pairs of distinct rows of (n, D) ``x`` (n >= 2)."""
    n = x.shape[0]
    first = rng.integers(n, size=num_pairs)
    # A uniform non-zero shift makes the partner uniform among the other n - 1 rows.
    second = (first + rng.integers(1, n, size=num_pairs)) % n
    return float(np.linalg.norm(x[first] - x[second], axis=1).mean())


def diversity(feats: np.ndarray, num_pairs: int = 200, seed: int = 0) -> float:
    """DIV: mean feature distance over ``num_pairs`` random pairs of distinct samples.

    Args:
        feats: (N, D) features, N >= 2.
        num_pairs: S_d (200 in DiffH2O / Guo et al.).
        seed: seed of the pairing.
    """
    x = _features(feats, "feats", 2)
    num_pairs = _positive_int(num_pairs, "num_pairs")
    return _mean_pair_distance(x, num_pairs, np.random.default_rng(seed))


def _labels(labels: np.ndarray, n: int, name: str = "labels") -> np.ndarray:
    y = np.asarray(labels)
    if y.shape != (n,):
        raise EvaluationError(f"{name} must have shape ({n},) to match the samples, got {y.shape}")
    return y


def multimodality(
    feats: np.ndarray, labels: np.ndarray, num_pairs: int = 20, seed: int = 0
) -> float:
    """MM: per class, mean distance over ``num_pairs`` random pairs of distinct same-class samples;
    the mean over classes with at least 2 samples.

    Args:
        feats: (N, D) features.
        labels: (N,) class labels (any comparable values, e.g. ints or action names).
        num_pairs: S_l (20 in Guo et al.).
        seed: seed of the pairing.
    """
    x = _features(feats, "feats", 1)
    y = _labels(labels, x.shape[0])
    num_pairs = _positive_int(num_pairs, "num_pairs")
    rng = np.random.default_rng(seed)
    per_class = []
    for cls in np.unique(y):
        members = x[y == cls]
        if members.shape[0] >= 2:
            per_class.append(_mean_pair_distance(members, num_pairs, rng))
    if not per_class:
        raise EvaluationError(
            "multimodality needs a class with at least 2 samples; generate several samples per "
            "action"
        )
    return float(np.mean(per_class))


# ---------------------------------------------------------------------------- AR
def top1_accuracy(logits: np.ndarray, labels: np.ndarray) -> float:
    """Fraction of rows of (N, C) ``logits`` whose argmax equals the (N,) integer ``labels``."""
    z = _features(logits, "logits", 1)
    y = _labels(labels, z.shape[0])
    if not np.issubdtype(y.dtype, np.integer) or (
        y.size and (y.min() < 0 or y.max() >= z.shape[1])
    ):
        raise EvaluationError(
            f"labels must be class indices in [0, {z.shape[1]}); map action names with the "
            "recognizer's class list"
        )
    return float(np.mean(np.argmax(z, axis=1) == y))


# ---------------------------------------------------------------------------- repetitions
@dataclass(frozen=True)
class MetricEstimate:
    """Mean and standard deviation (``ddof=0``) of a metric over repetitions."""

    mean: float
    std: float


def repeat_metric(
    fn: Callable[[int], float], repetitions: int = 10, seed: int = 0
) -> MetricEstimate:
    """Evaluate ``fn(seed_r)`` for ``repetitions`` independent seeds derived from ``seed``."""
    repetitions = _positive_int(repetitions, "repetitions")
    seeds = np.random.SeedSequence(seed).generate_state(repetitions)
    values = np.array([fn(int(s)) for s in seeds], dtype=np.float64)
    return MetricEstimate(float(values.mean()), float(values.std()))


@dataclass(frozen=True)
class FeatureMetrics:
    """AR, FID, KID, DIV and MM of a generated set against a reference set.

    Attributes:
        ar: top-1 action accuracy (fraction in [0, 1]); std 0 (deterministic).
        fid: Frechet distance (squared feature units); std 0 (deterministic).
        kid: KID (squared MMD, unitless kernel); mean/std over repetitions of the subset mean.
        div: diversity (feature units); mean/std over repetitions.
        mm: multimodality (feature units); mean/std over repetitions.
        num_generated, num_reference: sample counts; repetitions: R.
    """

    ar: MetricEstimate
    fid: MetricEstimate
    kid: MetricEstimate
    div: MetricEstimate
    mm: MetricEstimate
    num_generated: int
    num_reference: int
    repetitions: int

    def as_dict(self) -> dict[str, float | int]:
        """Flat dict: ``ar``, ``ar_std``, ``fid``, ``fid_std``, ... and the counts."""
        out: dict[str, float | int] = {}
        for name, value in asdict(self).items():
            if isinstance(value, dict):
                out[name], out[f"{name}_std"] = value["mean"], value["std"]
            else:
                out[name] = value
        return out


def feature_metrics(
    gen_emb: np.ndarray,
    gen_logits: np.ndarray,
    gen_labels: np.ndarray,
    ref_emb: np.ndarray,
    repetitions: int = 10,
    seed: int = 0,
    div_pairs: int = 200,
    mm_pairs: int = 20,
    kid_subsets: int = 100,
    kid_subset_size: int = 1000,
    kid_standardize: bool = True,
) -> FeatureMetrics:
    """All feature metrics of generated samples.

    Args:
        gen_emb: (N, E) recognizer embeddings of the generated motions.
        gen_logits: (N, C) recognizer logits of the generated motions.
        gen_labels: (N,) integer class index of the action each motion was generated for.
        ref_emb: (M, E) embeddings of the reference (ground-truth) motions.
        repetitions: R repetitions of the random pairs/subsets of DIV, MM and KID.
        seed: base seed; repetition r uses an independent seed derived from it.
        div_pairs, mm_pairs: S_d and S_l.
        kid_subsets, kid_subset_size: KID subsets per repetition and their size.
        kid_standardize: compute KID on features divided by the reference set's per-dimension
            std. The cubic kernel ``(x.y / D + 1)^3`` assumes features of order one (as
            Inception's); raw recognizer embeddings have norms of ~30, which makes KID values of
            thousands whose sign is noise. FID is reported on the raw features.
    """
    gen = _features(gen_emb, "gen_emb", 2)
    ref = _features(ref_emb, "ref_emb", 2)
    _same_dim(gen, ref, "gen_emb and ref_emb")
    logits = _features(gen_logits, "gen_logits", 1)
    if logits.shape[0] != gen.shape[0]:
        raise EvaluationError(
            f"gen_logits has {logits.shape[0]} rows but gen_emb has {gen.shape[0]}; pass the "
            "outputs of one embed call"
        )
    labels = _labels(gen_labels, gen.shape[0], "gen_labels")
    ar = top1_accuracy(logits, labels)
    fid_value = fid(gen, ref)
    # Separate seed streams so adding repetitions of one metric does not change the others.
    scale = ref.std(axis=0) if kid_standardize else np.ones(ref.shape[1])
    scale = np.where(scale > 1e-12, scale, 1.0)
    gen_k, ref_k = gen / scale, ref / scale
    kid_est = repeat_metric(
        lambda s: kid(gen_k, ref_k, kid_subsets, kid_subset_size, s)[0], repetitions, seed
    )
    div_est = repeat_metric(lambda s: diversity(gen, div_pairs, s), repetitions, seed + 1)
    if np.unique(labels, return_counts=True)[1].max() >= 2:
        mm_est = repeat_metric(
            lambda s: multimodality(gen, labels, mm_pairs, s), repetitions, seed + 2
        )
    else:  # no class with two samples: MM is undefined (NaN) rather than an error for the set
        mm_est = MetricEstimate(float("nan"), float("nan"))
    return FeatureMetrics(
        ar=MetricEstimate(ar, 0.0),
        fid=MetricEstimate(fid_value, 0.0),
        kid=kid_est,
        div=div_est,
        mm=mm_est,
        num_generated=int(gen.shape[0]),
        num_reference=int(ref.shape[0]),
        repetitions=int(repetitions),
    )


# ---------------------------------------------------------------------------- trust (issue 18)
def effective_dimension(feats: np.ndarray, share: float = 0.99) -> int:
    """Number of covariance eigenvalues (largest first) holding ``share`` of the variance."""
    x = _features(feats, "feats", 2)
    if not 0 < share <= 1:
        raise EvaluationError(f"share must be in (0, 1], got {share!r}")
    eig = np.clip(np.linalg.eigvalsh(np.atleast_2d(np.cov(x, rowvar=False)))[::-1], 0, None)
    total = eig.sum()
    if total <= 0:
        return 0
    return int(np.searchsorted(np.cumsum(eig) / total, share - 1e-12) + 1)


def class_matched_indices(
    ref_labels: np.ndarray, item_labels: np.ndarray, seed: int = 0
) -> np.ndarray:
    """Indices of a reference subset with the items' class mix (module docstring).

    Raises:
        EvaluationError: an item class has no reference motion.
    """
    ref = np.asarray(ref_labels)
    items = np.asarray(item_labels)
    if ref.ndim != 1 or items.ndim != 1 or items.size == 0:
        raise EvaluationError("ref_labels and item_labels must be non-empty 1-D label arrays")
    classes, counts = np.unique(items, return_counts=True)
    available = np.array([(ref == c).sum() for c in classes])
    if (available == 0).any():
        missing = [str(c) for c, a in zip(classes, available, strict=True) if a == 0]
        raise EvaluationError(
            f"the reference has no motion of class {', '.join(missing)}; use a reference split "
            "with every evaluated action"
        )
    share = counts / counts.sum()
    k = float(np.min(available / share))  # the largest reference size without replacement
    rng = np.random.default_rng(seed)
    out = []
    for c, s, a in zip(classes, share, available, strict=True):
        m = int(min(a, max(1, round(s * k))))
        out.append(rng.choice(np.flatnonzero(ref == c), m, replace=False))
    return np.sort(np.concatenate(out))


@dataclass(frozen=True)
class BootstrapInterval:
    """A point estimate and its percentile bootstrap interval."""

    value: float
    low: float
    high: float


def _kid_bootstrap(
    kxx: np.ndarray, kyy: np.ndarray, kxy: np.ndarray, ia: np.ndarray, ib: np.ndarray
) -> float:
    """Unbiased MMD^2 of resamples ``ia`` / ``ib`` with pairs of equal originals left out."""
    sx = kxx[np.ix_(ia, ia)]
    sy = kyy[np.ix_(ib, ib)]
    vx = ia[:, None] != ia[None, :]
    vy = ib[:, None] != ib[None, :]
    return float(
        (sx * vx).sum() / max(vx.sum(), 1)
        + (sy * vy).sum() / max(vy.sum(), 1)
        - 2 * kxy[np.ix_(ia, ib)].mean()
    )


def bootstrap_fid_kid(
    gen: np.ndarray,
    ref: np.ndarray,
    num: int = 200,
    seed: int = 0,
    kid_standardize: bool = True,
) -> tuple[BootstrapInterval, BootstrapInterval]:
    """FID and KID (all-pairs unbiased MMD^2) with percentile 95 % bootstrap intervals."""
    a = _features(gen, "gen", 2)
    b = _features(ref, "ref", 2)
    _same_dim(a, b, "gen and ref")
    num = _positive_int(num, "num")
    scale = b.std(axis=0) if kid_standardize else np.ones(b.shape[1])
    scale = np.where(scale > 1e-12, scale, 1.0)
    ak, bk = a / scale, b / scale
    kxx, kyy, kxy = polynomial_kernel(ak, ak), polynomial_kernel(bk, bk), polynomial_kernel(ak, bk)
    ia0, ib0 = np.arange(len(a)), np.arange(len(b))
    fid0, kid0 = fid(a, b), _kid_bootstrap(kxx, kyy, kxy, ia0, ib0)
    rng = np.random.default_rng(seed)
    fids, kids = np.empty(num), np.empty(num)
    for i in range(num):
        ia = rng.integers(len(a), size=len(a))
        ib = rng.integers(len(b), size=len(b))
        fids[i] = fid(a[ia], b[ib])
        kids[i] = _kid_bootstrap(kxx, kyy, kxy, ia, ib)
    lo, hi = np.percentile(fids, [2.5, 97.5])
    klo, khi = np.percentile(kids, [2.5, 97.5])
    return BootstrapInterval(fid0, float(lo), float(hi)), BootstrapInterval(
        kid0, float(klo), float(khi)
    )


def fid_difference_interval(
    gen_a: np.ndarray, gen_b: np.ndarray, ref: np.ndarray, num: int = 200, seed: int = 0
) -> BootstrapInterval:
    """``FID(a, ref) - FID(b, ref)`` with a paired percentile 95 % bootstrap interval.

    Row i of ``gen_a`` and ``gen_b`` are two methods' motions for the same item; each resample
    draws the same item indices for both and one reference resample shared by both.
    """
    a = _features(gen_a, "gen_a", 2)
    b = _features(gen_b, "gen_b", 2)
    r = _features(ref, "ref", 2)
    _same_dim(a, r, "gen_a and ref")
    _same_dim(b, r, "gen_b and ref")
    if a.shape[0] != b.shape[0]:
        raise EvaluationError(
            f"gen_a has {a.shape[0]} items and gen_b {b.shape[0]}; the paired interval needs the "
            "same items in the same order"
        )
    num = _positive_int(num, "num")
    rng = np.random.default_rng(seed)
    diffs = np.empty(num)
    for i in range(num):
        ia = rng.integers(len(a), size=len(a))
        ir = rng.integers(len(r), size=len(r))
        diffs[i] = fid(a[ia], r[ir]) - fid(b[ia], r[ir])
    lo, hi = np.percentile(diffs, [2.5, 97.5])
    return BootstrapInterval(fid(a, r) - fid(b, r), float(lo), float(hi))


@dataclass(frozen=True)
class SubsetSpread:
    """FID of random ground-truth subsets against a class-matched reference (the noise floor)."""

    size: int
    repeats: int
    minimum: float
    median: float
    maximum: float
    interval_width_median: float  # median width of each subset's bootstrap 95 % interval


def fid_subset_spread(
    items: np.ndarray,
    item_labels: np.ndarray,
    ref: np.ndarray,
    ref_labels: np.ndarray,
    size: int,
    repeats: int = 30,
    bootstrap: int = 200,
    seed: int = 0,
) -> SubsetSpread:
    """How far FID moves between equally good sets: ``repeats`` random subsets of ``size``
    ground-truth ``items`` (without replacement), each against a reference resampled to its
    own class mix (:func:`class_matched_indices`, seed = the subset's number), with each
    subset's bootstrap interval. Two rows of a table on ``size`` items whose FIDs differ by less
    than ``maximum - minimum`` are not told apart by FID."""
    x = _features(items, "items", 2)
    r = _features(ref, "ref", 2)
    _same_dim(x, r, "items and ref")
    labels = _labels(item_labels, len(x), "item_labels")
    size = _positive_int(size, "size", 2)
    if size > len(x):
        raise EvaluationError(f"size {size} is larger than the {len(x)} items; use a smaller size")
    repeats = _positive_int(repeats, "repeats")
    rng = np.random.default_rng(seed)
    values, widths = [], []
    for k in range(repeats):
        sel = rng.choice(len(x), size, replace=False)
        matched = r[class_matched_indices(np.asarray(ref_labels), labels[sel], k)]
        f, _ = bootstrap_fid_kid(x[sel], matched, bootstrap, k)
        values.append(f.value)
        widths.append(f.high - f.low)
    return SubsetSpread(
        size,
        repeats,
        float(np.min(values)),
        float(np.median(values)),
        float(np.max(values)),
        float(np.median(widths)),
    )
