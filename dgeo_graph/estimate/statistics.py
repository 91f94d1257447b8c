"""Statistics of a Gauss-Helmert adjustment: Baarda's data snooping and the global test.

Generic over the model: the functions take per-group arrays (a group is the few
observations one condition links, e.g. one photo's three photogrammetric and three INS
angles), never a calibration problem. For group i with observations a_i (covariance Q_a,i)
and b_i (Q_b,i), the linearised condition is a_i - f(b_i, x) = 0 with the misclosure
d_i = a_i - f(b_i, x), G_i = df/db_i, H_i = df/dx and M_i = Q_a,i + G_i Q_b,i G_i^T. Then
(Gauss-Helmert model) Q_xx = (sum H^T M^-1 H)^-1, k = M^-1 d, Q_kk = M^-1 - M^-1 H Q_xx H^T
M^-1; the observations' P-weighted residuals are k (a) and -G^T k (b) with cofactors Q_kk
and G^T Q_kk G, so Baarda's normalised residual is w = k_j / sqrt(Q_kk,jj) and
w = -(G^T k)_j / sqrt((G^T Q_kk G)_jj). Chi-square quantiles come from scipy.special.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

#: Baarda's critical value of |w| for a significance level alpha0 = 0.1 % (two-sided)
BAARDA_THRESHOLD = 3.29

#: the levels data snooping tests at (setting ``snooping_level``):
#: ``per-test``: each normalised residual at alpha0 = :data:`PER_TEST_ALPHA` (Baarda's
#: 3.29); on m tests of a clean block m * alpha0 false alarms are expected (6 observations
#: per photo: 10 000 photos are 60 000 tests, 60 expected, ~42 photos flagged).
#: ``block``: Sidak's level for the whole block, alpha_test = 1 - (1 - alpha_block)^(1/m)
#: with m the number of observations tested and alpha_block = :data:`BLOCK_ALPHA`: the
#: probability of any false alarm on a clean block is at most alpha_block whatever its
#: size (the tests of one photo are correlated, which makes it smaller still).
SNOOPING_LEVELS = ("per-test", "block")
PER_TEST_ALPHA = 0.001
BLOCK_ALPHA = 0.001

#: the one significance level of the global (chi-square) test of the variance factor, two-sided,
#: in every result (RESULT.json, COMPARE.json, BUNDLE.json and their ``quality`` verdict)
GLOBAL_TEST_ALPHA = 0.05


def critical_normalised_residual(alpha_test: float) -> float:
    """Two-sided critical |w| of a standard normal test at ``alpha_test``: Phi^-1(1 -
    alpha/2), as ``scipy.stats.norm.isf(alpha/2)``, computed by scipy.special.ndtri (as
    -ndtri(alpha/2), exact for tiny alpha; scipy.stats costs 0.7 s to import)."""
    from scipy.special import ndtri  # imported on use: no scipy cost for the linear method

    return float(-ndtri(0.5 * float(alpha_test)))


def alpha_of_critical(critical: float) -> float:
    """The two-sided level alpha = 2 Phi(-c) of a critical |w| c."""
    from scipy.special import ndtr

    return float(2.0 * ndtr(-float(critical)))


def sidak_alpha(alpha_block: float, tests: int) -> float:
    """Per-test level 1 - (1 - alpha_block)^(1/m) that keeps the probability of any false
    alarm among ``tests`` = m independent tests at ``alpha_block`` (computed with expm1/log1p:
    exact for m in the millions)."""
    m = max(int(tests), 1)
    return float(-math.expm1(math.log1p(-float(alpha_block)) / m))


@dataclass(frozen=True)
class SnoopingLevel:
    """The level data snooping tested at on one block.

    ``level``: ``per-test``, ``block`` or ``threshold`` (a critical |w| given directly);
    ``tests``: m, the observations tested (finite w); ``alpha_test``: each test's two-sided
    level; ``critical``: the critical |w|; ``alpha_block``: the block's level (``block``),
    else None. ``expected_false_alarms`` = m * alpha_test, the number of tests a clean block
    exceeds on average (the photos flagged are at most that many, as one photo's tests are
    correlated).
    """

    level: str
    tests: int
    alpha_test: float
    critical: float
    alpha_block: float | None = None

    @property
    def expected_false_alarms(self) -> float:
        return self.tests * self.alpha_test


def snooping_level(level: str, tests: int, alpha_block: float = BLOCK_ALPHA, threshold: float | None = None) -> SnoopingLevel:
    """The :class:`SnoopingLevel` of ``level`` (:data:`SNOOPING_LEVELS`) on ``tests``
    observations; ``threshold`` (a critical |w|) overrides the level."""
    if threshold is not None:
        return SnoopingLevel("threshold", int(tests), alpha_of_critical(threshold), float(threshold))
    if level == "per-test":
        return SnoopingLevel("per-test", int(tests), PER_TEST_ALPHA, BAARDA_THRESHOLD)
    if level == "block":
        alpha = sidak_alpha(alpha_block, tests)
        return SnoopingLevel("block", int(tests), alpha, critical_normalised_residual(alpha), float(alpha_block))
    raise ValueError(f"unknown snooping level {level!r}; expected one of {', '.join(SNOOPING_LEVELS)}")


def tests_of(snooping: Snooping) -> int:
    """m: the observations data snooping tested (finite normalised residuals)."""
    return int(np.count_nonzero(np.isfinite(snooping.w_a)) + np.count_nonzero(np.isfinite(snooping.w_b)))


@dataclass(frozen=True)
class GaussHelmertTerms:
    """Per-group pieces of the linearised model at one point (module docstring).

    ``d`` (N, p) misclosures; ``g`` (N, p, q) df/db; ``h`` (N, p, u) df/dx; ``q_a`` (N, p, p)
    and ``q_b`` (N, q, q) the observations' covariances; ``m_inv`` (N, p, p)
    (Q_a + G Q_b G^T)^-1.
    """

    d: np.ndarray
    g: np.ndarray
    h: np.ndarray
    q_a: np.ndarray
    q_b: np.ndarray
    m_inv: np.ndarray

    def __len__(self) -> int:
        return len(self.d)


def gauss_helmert_terms(d, g, h, q_a, q_b) -> GaussHelmertTerms:
    """:class:`GaussHelmertTerms` of these arrays (computes M^-1 per group)."""
    d, g, h, q_a, q_b = (np.asarray(a, dtype=float) for a in (d, g, h, q_a, q_b))
    m_inv = np.linalg.inv(q_a + g @ q_b @ np.swapaxes(g, -1, -2))
    return GaussHelmertTerms(d, g, h, q_a, q_b, m_inv)


@dataclass(frozen=True)
class Snooping:
    """Normalised residuals and redundancy numbers of every observation, per group.

    ``w_a`` (N, p), ``w_b`` (N, q): w = (observation - adjusted value) / its standard
    deviation, in the P-weighted form that holds for correlated observations (NaN where an
    observation has no redundancy and cannot be tested). ``redundancy_a``/``redundancy_b``:
    redundancy numbers (diagonal of Q_vv P), summing to the redundancy. ``cofactor`` (u, u):
    the a-priori covariance Q_xx of the unknowns. ``misclosure`` (N, p): the residual d used
    (re-estimated ones with ``reestimate``); ``chi2``: sum of d^T M^-1 d.
    """

    w_a: np.ndarray
    w_b: np.ndarray
    redundancy_a: np.ndarray
    redundancy_b: np.ndarray
    cofactor: np.ndarray
    misclosure: np.ndarray
    chi2: float

    @property
    def w_max(self) -> np.ndarray:
        """Largest |w| of each group's observations, (N,)."""
        return np.maximum(np.max(np.abs(self.w_a), axis=1), np.max(np.abs(self.w_b), axis=1))


def snoop(t: GaussHelmertTerms, index=None, reestimate: bool = False) -> Snooping:
    """Data snooping of the groups ``index`` (default all) at the linearisation point's x,
    or (``reestimate``) with x re-estimated by least squares from these groups alone, to
    first order (module docstring)."""
    if index is None:
        index = np.arange(len(t))
    d, g, h, m_inv, q_a, q_b = (a[index] for a in (t.d, t.g, t.h, t.m_inv, t.q_a, t.q_b))
    ht = np.swapaxes(h, -1, -2)
    gt = np.swapaxes(g, -1, -2)
    mh = m_inv @ h
    q_xx = np.linalg.inv(np.einsum("nij,njk->ik", ht, mh))
    if reestimate:  # the Gauss-Newton update of x for this group set
        r = d - np.einsum("nij,j->ni", h, q_xx @ np.einsum("nji,nj->i", mh, d))
    else:
        r = d
    k = np.einsum("nij,nj->ni", m_inv, r)
    q_kk = m_inv - mh @ q_xx @ np.swapaxes(mh, -1, -2)
    gk = -np.einsum("nij,nj->ni", gt, k)
    q_gg = gt @ q_kk @ g
    var_k = np.diagonal(q_kk, axis1=-2, axis2=-1)
    var_g = np.diagonal(q_gg, axis1=-2, axis2=-1)
    # an observation without redundancy (its residual's variance vanishes against its
    # total) cannot be tested: w is undefined there (NaN), e.g. with a single group
    testable_k = var_k > 1e-9 * np.diagonal(m_inv, axis1=-2, axis2=-1)
    testable_g = var_g > 1e-9 * np.diagonal(gt @ m_inv @ g, axis1=-2, axis2=-1)
    with np.errstate(invalid="ignore", divide="ignore"):
        w_a = np.where(testable_k, k / np.sqrt(np.abs(var_k)), np.nan)
        w_b = np.where(testable_g, gk / np.sqrt(np.abs(var_g)), np.nan)
    r_a = np.diagonal(q_a @ q_kk, axis1=-2, axis2=-1)
    r_b = np.diagonal(q_b @ q_gg, axis1=-2, axis2=-1)
    chi2 = float(np.einsum("ni,ni->", r, k)) if len(r) else 0.0
    return Snooping(w_a, w_b, r_a, r_b, q_xx, r, chi2)


def iterative_snooping(t: GaussHelmertTerms, threshold: float = BAARDA_THRESHOLD, min_groups: int = 3) -> list:
    """Baarda's iterative data snooping on the linearised model.

    Removes the group with the largest max |w| above ``threshold``, re-estimates x and the
    normalised residuals of the rest (first order: no re-linearisation), and repeats until
    no group exceeds it or ``min_groups`` remain. Returns the removed groups' indices,
    worst first.
    """
    keep = np.arange(len(t))
    removed = []
    while len(keep) > min_groups:
        w_max = np.nan_to_num(snoop(t, keep, reestimate=True).w_max, nan=0.0)
        j = int(np.argmax(w_max))
        if w_max[j] <= threshold:
            break
        removed.append(int(keep[j]))
        keep = np.delete(keep, j)
    return removed


def redundancy(n_conditions: int, n_unknowns: int) -> int:
    """Redundancy r of a Gauss-Helmert model: independent conditions minus unknowns."""
    return int(n_conditions) - int(n_unknowns)


def unit_weight_std(chi2: float, r: int) -> float:
    """s0 = sqrt(chi^2 / r), the a-posteriori standard deviation of unit weight (NaN if r < 1)."""
    return math.sqrt(chi2 / r) if r > 0 else float("nan")


def chi2_quantile(p: float, dof: int) -> float:
    """Quantile of the chi-square distribution with ``dof`` degrees of freedom: what
    ``scipy.stats.chi2.ppf`` computes (2 P^-1(dof/2, p), the inverse regularised incomplete
    gamma), called in scipy.special, which imports in half the time of scipy.stats."""
    from scipy.special import gammaincinv  # imported on use: no scipy cost for the linear method

    return float(2.0 * gammaincinv(0.5 * dof, p))


@dataclass(frozen=True)
class GlobalTest:
    """The global (chi-square) test of the stochastic model: is s0^2 = chi^2 / r consistent
    with 1? ``interval`` is the two-sided acceptance interval of s0^2 at ``alpha``."""

    s0_squared: float
    alpha: float
    interval: tuple  # (lower, upper)
    passed: bool
    verdict: str  # "consistent", "sigmas too large", "sigmas too small (or blunders)"
    dof: int | None = None  # the redundancy r


def global_test(chi2: float, r: int, alpha: float = GLOBAL_TEST_ALPHA) -> GlobalTest | None:
    """:class:`GlobalTest` of chi^2 with redundancy ``r``, two-sided at ``alpha``; None
    without redundancy."""
    if r < 1:
        return None
    lo = chi2_quantile(alpha / 2.0, r) / r
    hi = chi2_quantile(1.0 - alpha / 2.0, r) / r
    s0_squared = chi2 / r
    passed = lo <= s0_squared <= hi
    verdict = "consistent" if passed else ("sigmas too large" if s0_squared < lo else "sigmas too small (or blunders)")
    return GlobalTest(s0_squared, alpha, (lo, hi), bool(passed), verdict, int(r))
