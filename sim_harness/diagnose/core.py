"""The residual loop shared by the battery, thermal and vehicle diagnoses.

A :class:`Problem` knows its model: it fits a structure (a tuple of effect names) on the
calibration data, returns the residual (measured − model) on the validation data, the named
regressors computed from the inputs, and the parameters to save. :func:`run_loop`:

1. fits the baseline on CAL, scores it on VAL;
2. characterises the residual: bias, RMSE, lag autocorrelation, correlation and partial
   correlation (given the baseline's own sensitivities) with every regressor;
3. fits every remaining candidate effect on CAL (baseline parameters refitted with it), scores
   it on VAL and ranks by the validation BIC  n_eff ln(SSE/n) + k ln(n_eff), where n_eff is the
   number of effectively independent residual samples (lag-1 autocorrelation);
4. adds, of the candidates that pass, the one with the lowest BIC; repeats. A candidate passes
   when the validation error it leaves is **significantly** lower, against the residual's own
   noise: with its change of the validation residual δ = r_now − r_cand, the regression
   r_now ≈ β δ + e gives SSE_cand − SSE_now = (1 − 2β) Σδ², and t = (β − ½) / se(β), se from
   ``BATCHES`` batch sums of δ·e (:func:`improvement`: the residual's autocorrelation and
   uneven noise are counted), must exceed the Student-t point of ``ALPHA`` divided by the
   number of candidates of the round (Bonferroni) — **and** it must cut the validation RMSE by
   more than ``min_gain`` (a fraction: the practical-relevance floor). Passing candidates the
   best one is not significantly better than (the same test from each to the best, at
   ``ALPHA``) are **indistinguishable** from it: the step names the best and lists them. With
   ``choose_by="per-record"`` (problems with several validation records) the cut is the mean
   over the records of each record's relative RMSE cut, so every record counts equally whatever
   its error, and the best passing candidate is the one with the largest such cut; the pooled
   test must still pass, so an effect that helps the small-error records by making the
   large-error ones worse is refused;
4b. when no single candidate passes, tries the pairs of the ``PAIR_POOL`` candidates with the
   lowest validation RMSE (two effects that offset each other — a heat source and a heat path
   — can each make the fit worse alone); of the pairs that earn two steps' worth (an RMSE cut
   above 1 − (1 − ``min_gain``)²) and pass the test (Bonferroni over the pairs), the lowest-BIC
   one is added as two steps;
4c. with ``control`` (the same records without the fault looked for, e.g. a clean drive of the
   same cell): every candidate is also fitted on the control from the control's model of the
   same structure, and it passes only when its validation gain on the records exceeds its gain
   on the control by the paired test (:func:`excess_improvement`): an effect that improves the
   control as much is the records' own effect, not what sets them apart;
5. with ``swap``, once no candidate passes (at least two steps taken): each step but the last
   is refitted with each of the ``SWAP_POOL`` best other candidates of its round (lowest
   validation RMSE) in its place (the others kept) and replaced when the validation error is
   significantly lower (the test of step 4, Bonferroni over the alternatives tried; with
   ``control``, its excess too); repeated until no swap (at most ``SWAP_PASSES`` passes). The
   last step is not swapped: the structures with an alternative in its place are the ones its
   own round fitted. After a swap the swapped step and the later ones get the error and
   parameters of their own structure, refitted (:func:`_refit_prefixes`), and every later step
   is tested again from its new predecessor by the rule of its round, its ties refitted; a
   step that no longer passes is dropped, and a swap whose remainder is no longer
   significantly better than the greedy structure is not made (:func:`_retest_later`);
6. reports the structure that remains (autocorrelation, strongest remaining regressor).
"""

from __future__ import annotations

import math
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field, replace
from typing import Any, Protocol

import numpy as np
from numpy.typing import NDArray

FloatArray = NDArray[np.float64]

#: A candidate must cut the validation RMSE by more than this fraction to be added (beside the
#: significance test: the practical-relevance floor). The default of the loop (thermal, vehicle:
#: on their clean synthetic records a baseline fitted on CAL leaves out-of-sample gains of a
#: few per cent that are significant), and the battery's (``diagnose battery``, the blind
#: harness: the bar that lets a 20 mV offset under a 48 mV model error be named).
MIN_GAIN = 0.10
MIN_GAIN_BATTERY = 0.02
#: Significance of a candidate's validation improvement: the test's level (one-sided; divided by
#: the number of candidates of a round) and the number of batch means its standard error uses.
ALPHA = 0.05
BATCHES = 20
#: Most effects added by one run.
MAX_STEPS = 3
#: Remaining |correlation| above which a regressor is reported as unexplained structure.
UNEXPLAINED_R = 0.3
#: Remaining lag autocorrelation (at ``UNEXPLAINED_LAG_S``) above which the residual is not white.
UNEXPLAINED_ACF = 0.5
UNEXPLAINED_LAG_S = 10.0
#: No candidate is tried once the validation RMSE is within this factor of the noise floor.
NOISE_FACTOR = 1.3
#: When no single candidate passes, the pairs of this many best single candidates are tried.
PAIR_POOL = 4
#: How the validation RMSE cut of a candidate is measured (module docstring, step 4).
CHOOSE_BY = ("pooled", "per-record")
#: The step-swap pass (step 5): the alternatives tried per step and the most passes.
SWAP_POOL = 4
SWAP_PASSES = 3


class Fitted(Protocol):
    """A fitted model structure (problem-specific)."""

    effects: tuple[str, ...]
    n_params: int


class Problem(Protocol):
    """What the loop needs from a model (battery, thermal, vehicle)."""

    unit: str
    scale: float  # multiply residuals (SI) by this for reporting in ``unit``
    model_name: str

    def candidates(self) -> Sequence[str]: ...

    def fit(self, effects: tuple[str, ...], start: Any | None) -> Any: ...

    def residual(self, fitted: Any) -> FloatArray: ...

    def regressors(self, fitted: Any) -> dict[str, FloatArray]: ...

    def controls(self, fitted: Any) -> list[FloatArray]: ...

    def effect_regressor(self, effect: str) -> str: ...

    def effect_params(self, fitted: Any, effect: str) -> dict[str, float]: ...

    def export(self, fitted: Any) -> dict[str, Any]: ...

    def sample_period_s(self) -> float: ...


@dataclass(frozen=True)
class ErrorStats:
    """RMSE, MAE, max |error|, bias in the report unit."""

    rmse: float
    mae: float
    max: float
    bias: float

    def to_dict(self, unit: str) -> dict[str, Any]:
        """JSON form (contract keys rmse, mae, max, unit; plus bias)."""
        return {"rmse": _r(self.rmse), "mae": _r(self.mae), "max": _r(self.max),
                "bias": _r(self.bias), "unit": unit}


def _r(x: float, digits: int = 6) -> float | None:
    return None if not math.isfinite(x) else float(round(x, digits))


def error_stats(residual: FloatArray, scale: float) -> ErrorStats:
    """Statistics of a residual (SI) scaled to the report unit."""
    e = residual * scale
    return ErrorStats(rmse=float(np.sqrt(np.mean(e**2))), mae=float(np.mean(np.abs(e))),
                      max=float(np.max(np.abs(e))), bias=float(np.mean(e)))


def autocorrelation(x: FloatArray, lag: int) -> float:
    """Sample autocorrelation of ``x`` at ``lag`` samples (0 for a constant)."""
    x = x - x.mean()
    if lag <= 0:
        return 1.0
    if lag >= x.size:
        return 0.0
    den = float(np.dot(x, x))
    return float(np.dot(x[:-lag], x[lag:]) / den) if den > 0 else 0.0


def effective_samples(residual: FloatArray) -> float:
    """n (1 − ρ1) / (1 + ρ1), at least 10: the count of effectively independent samples."""
    rho = min(max(autocorrelation(residual, 1), 0.0), 0.999)
    return max(10.0, residual.size * (1.0 - rho) / (1.0 + rho))


def noise_floor(residual: FloatArray) -> float:
    """White-noise level of a residual: 1.4826 MAD(Δr) / √2 (robust to steps and spikes)."""
    d = np.diff(residual)
    if d.size < 2:
        return 0.0
    mad = float(np.median(np.abs(d - np.median(d))))
    return 1.4826 * mad / math.sqrt(2.0)


def correlation(a: FloatArray, b: FloatArray) -> float:
    """Pearson correlation (0 when either is constant)."""
    a = a - a.mean()
    b = b - b.mean()
    den = math.sqrt(float(np.dot(a, a)) * float(np.dot(b, b)))
    return float(np.dot(a, b) / den) if den > 0 else 0.0


def partial_correlation(a: FloatArray, b: FloatArray, controls: Sequence[FloatArray]) -> float:
    """Correlation of a and b after removing (least squares) a constant and ``controls``."""
    cols = [np.ones(a.size), *[c for c in controls if c.size == a.size]]
    z = np.column_stack(cols)
    ra = a - z @ np.linalg.lstsq(z, a, rcond=None)[0]
    rb = b - z @ np.linalg.lstsq(z, b, rcond=None)[0]
    return correlation(ra, rb)


def bic(residual: FloatArray, n_params: int, n_eff: float) -> float:
    """Validation BIC with the effective sample count: n_eff ln(SSE/n) + k ln(n_eff)."""
    mse = max(float(np.mean(residual**2)), 1e-30)
    return n_eff * math.log(mse) + n_params * math.log(n_eff)


@dataclass(frozen=True)
class Improvement:
    """A candidate's change of the validation residual, δ = before − after, tested against the
    residual's own noise: the regression of ``before`` on δ, before ≈ β δ + e (β = 1: the change
    is exactly what the residual holds; 0: none of it), β's standard error from batch sums of
    δ·e (heteroscedasticity- and autocorrelation-consistent: batches of a few hundred samples
    are nearly independent even when the residual is strongly autocorrelated), its degrees of
    freedom (batches − 1) and the critical t it is judged against."""

    beta: float
    se: float
    df: int
    critical: float

    @property
    def t(self) -> float:
        """(β − ½) / se: the change lowers the squared error beyond the noise (SSE_after −
        SSE_before = (1 − 2β) Σδ², so β > ½ is an improvement; 0 for no change)."""
        return _ratio(self.beta - 0.5, self.se) if self.se > 0.0 or self.beta != 0.0 else 0.0

    @property
    def t_signature(self) -> float:
        """β / se: the change's shape is in the residual (whatever its size)."""
        return _ratio(self.beta, self.se)

    @property
    def significant(self) -> bool:
        """t above the critical point."""
        return self.t > self.critical

    def to_dict(self) -> dict[str, Any]:
        """JSON form: beta, t, t_signature, df, critical_t, significant."""
        return {"beta": _r(self.beta, 4), "t": _r(self.t, 3),
                "t_signature": _r(self.t_signature, 3), "df": self.df,
                "critical_t": _r(self.critical, 3), "significant": self.significant}


def _ratio(num: float, se: float) -> float:
    if se > 0.0:
        return num / se
    return 0.0 if num == 0.0 else math.copysign(math.inf, num)


def critical_t(alpha: float, df: int) -> float:
    """The one-sided Student-t point of level ``alpha`` with ``df`` degrees of freedom."""
    from scipy.stats import t as student_t

    return float(student_t.ppf(1.0 - alpha, max(df, 1)))


def improvement(before: FloatArray, after: FloatArray, alpha: float = ALPHA,
                batches: int = BATCHES) -> Improvement:
    """The test of ``after`` against ``before`` (:class:`Improvement`), conditional on the
    change δ (fitted elsewhere, fixed here: the only random part is the residual e): ``batches``
    consecutive batches (fewer for short residuals, at least 2 samples each); var(Σ δe) is
    B/(B−1) Σ_b (Σ_{t∈b} δ_t e_t)², se(β) = √var / Σδ². No change (δ = 0) is β = 0, t = 0."""
    r0 = np.asarray(before, dtype=float)
    delta = r0 - np.asarray(after, dtype=float)
    sdd = float(np.dot(delta, delta))
    n_b = max(2, min(batches, delta.size // 2))
    crit = critical_t(alpha, n_b - 1)
    if sdd <= 1e-30 * max(float(np.dot(r0, r0)), 1e-300):
        return Improvement(0.0, 0.0, n_b - 1, crit)
    beta = float(np.dot(r0, delta)) / sdd
    e = r0 - beta * delta
    sums = np.array([float(np.dot(dp, ep)) for dp, ep in
                     zip(np.array_split(delta, n_b), np.array_split(e, n_b), strict=True)])
    se = math.sqrt(n_b / (n_b - 1) * float(np.dot(sums, sums))) / sdd
    return Improvement(beta, se, n_b - 1, crit)



@dataclass(frozen=True)
class Excess:
    """A candidate's validation gain on the records against its gain on control records of the
    same samples (the same records without the fault): ``total`` the squared-error cut on the
    records less the cut on the control [SI²], its standard error, degrees of freedom and the
    critical t (one-sided). :func:`improvement`'s test extended to two changes: with no change
    on the control it is that test exactly."""

    total: float
    se: float
    df: int
    critical: float

    @property
    def t(self) -> float:
        """total / se (positive: the candidate helps the records more than the control)."""
        return _ratio(self.total, self.se)

    @property
    def significant(self) -> bool:
        """t above the critical point."""
        return self.t > self.critical

    def to_dict(self) -> dict[str, Any]:
        """JSON form: t, df, critical_t, significant."""
        return {"t": _r(self.t, 3), "df": self.df, "critical_t": _r(self.critical, 3),
                "significant": self.significant}


def _noise_part(before: FloatArray, after: FloatArray) -> tuple[FloatArray, FloatArray]:
    """The change δ = before − after and the residual's part e = before − β δ it leaves
    (:class:`Improvement`; e = before for no change)."""
    delta = before - after
    sdd = float(np.dot(delta, delta))
    if sdd <= 1e-30 * max(float(np.dot(before, before)), 1e-300):
        return np.zeros_like(before), before
    return delta, before - float(np.dot(before, delta)) / sdd * delta


def excess_improvement(before: FloatArray, after: FloatArray, before_ctrl: FloatArray,
                       after_ctrl: FloatArray, alpha: float = ALPHA,
                       batches: int = BATCHES) -> Excess:
    """The paired test of a candidate's gain on the records (residual ``before`` → ``after``)
    against its gain on the control records (``before_ctrl`` → ``after_ctrl``, the same
    samples), conditional on both changes δ, δ_c as :func:`improvement` is: the statistic is
    Σ(before² − after²) − Σ(before_ctrl² − after_ctrl²) = 2⟨r, δ⟩ − |δ|² − (the same on the
    control); its noise is 2 Σ (e δ − e_c δ_c), e and e_c the residuals' parts the changes
    leave, var from B/(B−1) Σ_b W_b², W_b the ``batches`` batch sums of e δ − e_c δ_c."""
    arrays = [np.asarray(x, dtype=float) for x in (before, after, before_ctrl, after_ctrl)]
    if len({x.size for x in arrays}) != 1 or arrays[0].size < 4:
        raise ValueError(f"control residuals of {arrays[2].size} and {arrays[3].size} samples "
                         f"against {arrays[0].size} and {arrays[1].size}: the control must be "
                         "the same samples (at least 4)")
    r0, r1, c0, c1 = arrays
    total = float(np.dot(r0, r0) - np.dot(r1, r1) - np.dot(c0, c0) + np.dot(c1, c1))
    delta, e = _noise_part(r0, r1)
    delta_c, e_c = _noise_part(c0, c1)
    w = e * delta - e_c * delta_c
    n_b = max(2, min(batches, w.size // 2))
    sums = np.array([float(p.sum()) for p in np.array_split(w, n_b)])
    se = 2.0 * math.sqrt(n_b / (n_b - 1) * float(np.dot(sums, sums)))
    return Excess(total, se, n_b - 1, critical_t(alpha, n_b - 1))

#: Profile likelihood: the 95 % point of χ² with one degree of freedom, the first step (a
#: fraction of the parameter's search range, in its fitted coordinate) and the most refits a side.
PROFILE_CHI2 = 3.841
PROFILE_STEP = 0.001
PROFILE_TRIES = 7


def profile_interval(refit_sse: Callable[[float], float], value: float, lo: float, hi: float,
                     log: bool, sse0: float, n_eff: float) -> tuple[float, float]:
    """95 % profile-likelihood interval of one parameter fitted at ``value`` within [lo, hi]:
    where Δ(θ) = n_eff ln(SSE(θ)/SSE(θ̂)) reaches ``PROFILE_CHI2`` on each side (``refit_sse``:
    the CAL SSE with the parameter held at θ and every other one refitted; ``sse0`` = SSE(θ̂);
    n_eff the CAL residual's effective sample count). √Δ is interpolated linearly between the
    last two points; steps in the fitted coordinate (ln θ when ``log``) grow ×3 from
    ``PROFILE_STEP`` of the search range; a side that stays below after ``PROFILE_TRIES``
    refits ends at the search bound ("not bounded by the data")."""
    sse0 = max(sse0, 1e-30)

    def coord(v: float) -> float:
        return math.log(v) if log else v

    def value_of(x: float) -> float:
        return math.exp(x) if log else x

    x_hat, x_lo, x_hi = coord(value), coord(lo), coord(hi)

    def delta(x: float) -> float:
        return max(0.0, n_eff * math.log(max(refit_sse(value_of(x)), 1e-30) / sse0))

    ends = []
    for side, bound in ((-1.0, x_lo), (1.0, x_hi)):
        step, t_prev, r_prev, end = PROFILE_STEP * (x_hi - x_lo), 0.0, 0.0, bound
        for _ in range(PROFILE_TRIES):
            t = min(step, abs(bound - x_hat) * (1.0 - 1e-9))
            r = math.sqrt(delta(x_hat + side * t))
            if r >= math.sqrt(PROFILE_CHI2):
                frac = (math.sqrt(PROFILE_CHI2) - r_prev) / max(r - r_prev, 1e-12)
                end = x_hat + side * (t_prev + frac * (t - t_prev))
                break
            if t >= abs(bound - x_hat) * (1.0 - 1e-9):
                break
            t_prev, r_prev, step = t, r, 3.0 * t
        ends.append(value_of(min(max(end, x_lo), x_hi)))
    return float(ends[0]), float(ends[1])


@dataclass
class Characterisation:
    """Residual summary: stats, autocorrelation and regressor correlations."""

    stats: ErrorStats
    acf: dict[str, float]
    correlations: dict[str, tuple[float, float]]  # name → (r, partial r)
    unit: str = ""
    quantity: str = "residual"

    def to_dict(self, unit: str) -> dict[str, Any]:
        """JSON form (``unit``: the report unit, used when the summary has none of its own)."""
        return {
            "quantity": self.quantity,
            "stats": self.stats.to_dict(self.unit or unit),
            "autocorrelation": {k: _r(v, 3) for k, v in self.acf.items()},
            "correlations": {k: {"r": _r(r, 3), "partial_r": _r(p, 3)}
                             for k, (r, p) in self.correlations.items()},
        }


def characterise(problem: Problem, fitted: Any, residual: FloatArray) -> Characterisation:
    """Bias, RMSE, autocorrelation at 1 sample / 10 s / 100 s, regressor (partial) correlations."""
    dt = problem.sample_period_s()
    diag = getattr(problem, "diagnostic_residual", None)
    if diag is not None:  # e.g. the vehicle: power balance per window, not the speed error
        residual = diag(fitted)
        dt = float(problem.diagnostic_period_s())  # type: ignore[attr-defined]
    acf = {"1_sample": autocorrelation(residual, 1)}
    for lag_s in (10.0, 100.0):
        acf[f"{lag_s:g}_s"] = autocorrelation(residual, max(1, round(lag_s / dt)))
    ctrl = problem.controls(fitted)
    corr = {}
    for name, reg in problem.regressors(fitted).items():
        corr[name] = (correlation(residual, reg), partial_correlation(residual, reg, ctrl))
    if diag is not None:
        return Characterisation(error_stats(residual, 1.0), acf, corr,
                                unit=getattr(problem, "diagnostic_unit", ""),
                                quantity=getattr(problem, "diagnostic_quantity", "residual"))
    return Characterisation(error_stats(residual, problem.scale), acf, corr, unit=problem.unit,
                            quantity="measured − model")


@dataclass
class Step:
    """One accepted effect."""

    effect: str
    evidence: str
    rmse_before: float
    rmse_after: float
    params: dict[str, float]
    stats_after: ErrorStats
    residual_after: FloatArray
    fitted: Any = field(default=None, repr=False)
    params_fit: Any = field(default=None, repr=False)  # the fit ``params`` come from
    #: name → (low, high) 95 % interval of each of ``params`` (problems that size them)
    intervals: dict[str, tuple[float, float]] = field(default_factory=dict)
    #: the significance test of the step's validation improvement
    test: Improvement | None = None
    #: passing candidates whose validation error is not significantly worse than this one's
    #: (name → the test of this step against it): the data cannot tell them from it
    indistinguishable: dict[str, Improvement] = field(default_factory=dict)


@dataclass
class CandidateScore:
    """One candidate tried in one round."""

    effect: str
    rmse: float
    bic: float
    n_params: int
    fitted: Any = field(repr=False)
    residual: FloatArray = field(repr=False)
    #: validation RMSE of each validation record (problems that have several), SI
    record_rmse: tuple[float, ...] = ()
    #: the significance test of its validation improvement on the round's current model
    test: Improvement | None = None
    #: with control records: the paired test of its gain there against its gain here
    excess: Excess | None = None


@dataclass
class LoopResult:
    """Everything the report needs."""

    baseline: Any
    baseline_residual: FloatArray
    baseline_stats: ErrorStats
    baseline_char: Characterisation
    steps: list[Step]
    final: Any
    final_residual: FloatArray
    final_char: Characterisation
    rounds: list[list[CandidateScore]]
    unexplained: str | None
    noise_floor: float = 0.0
    #: untouched score records (problems that have them): baseline and final statistics
    score_baseline: ErrorStats | None = None
    score_final: ErrorStats | None = None
    #: the final structure's effect parameters with their intervals (problems that size them)
    final_params: dict[str, float] = field(default_factory=dict)
    final_intervals: dict[str, tuple[float, float]] = field(default_factory=dict)
    #: effects the CAL records cannot tell apart (problems that check it)
    identifiability: list[str] = field(default_factory=list)
    #: how the validation RMSE cut was measured (one of ``CHOOSE_BY``)
    choose_by: str = "pooled"
    #: the step-swap pass: one line per swap made (old → new, the validation RMSE, the test)
    swaps: list[str] = field(default_factory=list)


def _evidence(problem: Problem, effect: str, char: Characterisation) -> str:
    reg = problem.effect_regressor(effect)
    r, pr = char.correlations.get(reg, (float("nan"), float("nan")))
    ranked = sorted(char.correlations.items(), key=lambda kv: -abs(kv[1][1]))
    rank = 1 + [k for k, _ in ranked].index(reg) if reg in char.correlations else 0
    return (f"residual vs {reg}: r = {r:.2f}, partial r = {pr:.2f} "
            f"(rank {rank} of {len(ranked)} regressors)")


def record_rmses(problem: Problem, residual: FloatArray) -> tuple[float, ...]:
    """RMSE of each validation record's part of ``residual`` (SI; empty when the problem does
    not say how its validation residual splits into records)."""
    sizes_of = getattr(problem, "validation_record_sizes", None)
    if sizes_of is None:
        return ()
    sizes = list(sizes_of())
    if sum(sizes) != residual.size:
        raise ValueError(f"validation record sizes {sizes} do not add up to the residual's "
                         f"{residual.size} samples")
    parts = np.split(residual, np.cumsum(sizes)[:-1])
    return tuple(float(np.sqrt(np.mean(p**2))) if p.size else 0.0 for p in parts)


def per_record_gain(before: Sequence[float], after: Sequence[float]) -> float:
    """Mean over the records of (RMSE before − after) / before (records at zero error skipped)."""
    cuts = [(b - a) / b for b, a in zip(before, after, strict=True) if b > 0]
    return float(np.mean(cuts)) if cuts else 0.0


def _score(problem: Problem, effects: tuple[str, ...], start: Any, n_eff: float,
           say: Callable[[str], None]) -> CandidateScore | None:
    """Fit a structure on CAL and score it on VAL (None when the fit fails or diverges)."""
    name = " + ".join(effects[len(start.effects):])
    try:
        cand = problem.fit(effects, start)
    except (ValueError, FloatingPointError, np.linalg.LinAlgError) as exc:
        say(f"  {name}: fit failed ({exc})")
        return None
    res = problem.residual(cand)
    if not np.all(np.isfinite(res)):
        return None
    rmse = float(np.sqrt(np.mean(res**2)))
    per = record_rmses(problem, res)
    each = (" (per record " + ", ".join(f"{r * problem.scale:.4g}" for r in per) + ")"
            if len(per) > 1 else "")
    say(f"  {name}: validation RMSE {rmse * problem.scale:.4g} {problem.unit}{each}")
    return CandidateScore(name, rmse, bic(res, cand.n_params, n_eff), cand.n_params, cand, res,
                          per)


def _pairs(problem: Problem, scores: list[CandidateScore], current: Any, n_eff: float,
           say: Callable[[str], None]) -> list[CandidateScore]:
    """Every pair of the ``PAIR_POOL`` lowest-RMSE single candidates, fitted and scored; each
    ``effect`` is "A + B", A the better of the two alone."""
    pool = [sc.effect for sc in sorted(scores, key=lambda sc: sc.rmse)[:PAIR_POOL]]
    pairs = [_score(problem, (*current.effects, a, b), current, n_eff, say)
             for k, a in enumerate(pool) for b in pool[k + 1:]]
    return [p for p in pairs if p is not None]


def _step(problem: Problem, effect: str, score: CandidateScore, rmse_before: float,
          char: Characterisation, note: str, params_of: CandidateScore | None = None,
          ties: dict[str, Improvement] | None = None) -> Step:
    """The report step of adding ``effect`` (the structure of ``score``; its parameters from
    ``params_of`` when given — the pair fit the model keeps, for a pair's first step)."""
    stats = error_stats(score.residual, problem.scale)
    params = problem.effect_params((params_of or score).fitted, effect)
    return Step(effect=effect, evidence=_evidence(problem, effect, char) + note,
                rmse_before=rmse_before * problem.scale, rmse_after=stats.rmse,
                params=params, stats_after=stats, residual_after=score.residual,
                fitted=score.fitted, params_fit=(params_of or score).fitted, test=score.test,
                indistinguishable=dict(ties or {}))


def _test_all(scores: list[CandidateScore], res_now: FloatArray, alpha: float) -> None:
    """Each score's significance test against ``res_now`` (Bonferroni over the scores)."""
    for sc in scores:
        sc.test = improvement(res_now, sc.residual, alpha / max(len(scores), 1))


def _excess_all(scores: list[CandidateScore], res_now: FloatArray,
                ctrl: dict[str, CandidateScore], res_ctrl_now: FloatArray, alpha: float) -> None:
    """Each score's paired test against the control's score of the same name (Bonferroni over
    the scores; no control score: no test, the candidate cannot pass)."""
    for sc in scores:
        other = ctrl.get(sc.effect)
        sc.excess = (None if other is None else
                     excess_improvement(res_now, sc.residual, res_ctrl_now, other.residual,
                                        alpha / max(len(scores), 1)))


def _passes(sc: CandidateScore, gain: float, bar: float, relative: bool) -> bool:
    """The gain above ``bar``, the improvement significant and (``relative``) its excess over
    the control significant."""
    return (gain > bar and sc.test is not None and sc.test.significant
            and (not relative or (sc.excess is not None and sc.excess.significant)))


def relative_choice(scores: list[CandidateScore], res_now: FloatArray,
                    ctrl_scores: Sequence[CandidateScore], res_ctrl_now: FloatArray,
                    min_gain: float = MIN_GAIN, alpha: float = ALPHA) -> CandidateScore | None:
    """Of one round's candidates (fitted from the model whose validation residual is
    ``res_now``), the one ``run_loop`` with control records adds: the lowest validation BIC of
    those that cut the RMSE by more than ``min_gain``, significantly, and whose gain exceeds
    their gain on the control (``ctrl_scores``, the same candidates fitted on the control from
    its model of validation residual ``res_ctrl_now``) by the paired test; None when none
    does. Sets each score's ``test`` and ``excess``."""
    if not scores:
        return None
    _test_all(scores, res_now, alpha)
    _excess_all(scores, res_now, {c.effect: c for c in ctrl_scores}, res_ctrl_now, alpha)
    rmse_now = float(np.sqrt(np.mean(res_now**2)))
    passing = [sc for sc in scores
               if _passes(sc, (rmse_now - sc.rmse) / rmse_now if rmse_now > 0 else 0.0,
                          min_gain, True)]
    return min(passing, key=lambda sc: sc.bic) if passing else None


def _control_scores(control: Problem, names: Sequence[str], ctrl_cur: Any, n_eff: float
                    ) -> dict[str, CandidateScore]:
    """The candidates ``names`` ("A" or "A + B") fitted on the control from ``ctrl_cur``."""
    out = {}
    for name in names:
        sc = _score(control, (*ctrl_cur.effects, *name.split(" + ")), ctrl_cur, n_eff,
                    lambda _m: None)
        if sc is not None:
            out[name] = sc
    return out


@dataclass(frozen=True)
class _Choice:
    """How the greedy loop chose a step, kept to retest it after a swap (step 5): the
    candidates of its round (the Bonferroni count), the gain bar it had to clear, the round's
    passing candidates (names as scored, "A" or "A + B"), its place in a pair (0 single, 1 the
    pair's first step, 2 its second), the singles round it was chosen in (the swap pass's
    alternatives; dropped with the step) and the control's model after it (None without
    control)."""

    tests: int
    bar: float
    passing: tuple[str, ...]
    pair: int
    singles: tuple[CandidateScore, ...]
    control_fit: Any = None


def _gain(problem: Problem, per_record: bool, before: FloatArray, sc: CandidateScore) -> float:
    """The validation RMSE cut of ``sc`` from the model of residual ``before``: pooled, or the
    mean per-record cut (module docstring, step 4)."""
    if per_record:
        return per_record_gain(record_rmses(problem, before), sc.record_rmse)
    rmse_now = float(np.sqrt(np.mean(before**2)))
    return (rmse_now - sc.rmse) / rmse_now if rmse_now > 0 else 0.0


def _as_score(problem: Problem, name: str, fitted: Any, residual: FloatArray) -> CandidateScore:
    """A refitted step's structure as a round's score (its test and excess to be set)."""
    return CandidateScore(name, float(np.sqrt(np.mean(residual**2))), math.nan,
                          fitted.n_params, fitted, residual, record_rmses(problem, residual))


@dataclass
class _Retest:
    """What a retest needs besides the steps: the loop's settings and the two starts."""

    problem: Problem
    base: Any
    n_eff: float
    alpha: float
    min_gain: float
    per_record: bool
    control: Problem | None
    ctrl_base: Any


def _control_prefixes(rt: _Retest, steps: list[Step], ctrl_fits: list[Any], start: int,
                      last: CandidateScore | None) -> None:
    """The control's model of each prefix of ``steps`` from ``start`` on, refitted from the one
    before (``last``: the control's fit of the whole structure, when known); in place, None
    where a fit fails. A missing model before ``start`` (a pair's first step, whose control
    model the greedy loop does not fit) is fitted first."""
    assert rt.control is not None
    for j in range(max(start - 1, 0), len(steps)):
        if j < start and ctrl_fits[j] is not None:
            continue
        if j == len(steps) - 1 and last is not None:
            ctrl_fits[j] = last.fitted
            continue
        prev_c = ctrl_fits[j - 1] if j > 0 else rt.ctrl_base
        structure = (*rt.base.effects, *(s.effect for s in steps[:j + 1]))
        c = (None if prev_c is None else
             _score(rt.control, structure, prev_c, rt.n_eff, lambda _m: None))
        ctrl_fits[j] = None if c is None else c.fitted


def _retest_later(rt: _Retest, steps: list[Step], choices: list[_Choice], k: int,
                  ctrl_last: CandidateScore | None, swap: str) -> list[str]:
    """After the swap ``swap`` at step ``k`` (``steps`` already refitted,
    :func:`_refit_prefixes`): every later step (a pair of later steps: the two together) gets
    the test of its greedy round — the loop's own :func:`improvement` (with control records
    :func:`excess_improvement` too) at its round's Bonferroni level and gain bar — from its
    **new** predecessor, and its tie list from the round's passing candidates, refitted from
    that predecessor (one fit each; a candidate that did not pass in the greedy round is not
    refitted). A step that no longer passes is **dropped** and the steps after it refitted
    without it (and retested). ``steps`` and ``choices`` are updated in place; returns one line
    per dropped step. A step whose structure or predecessor could not be refitted is kept
    untested (``test`` None) and says so."""
    problem, quiet = rt.problem, (lambda _m: None)
    relative = rt.control is not None
    ctrl_fits = [c.control_fit for c in choices]
    if rt.control is not None:
        _control_prefixes(rt, steps, ctrl_fits, k, ctrl_last)
    dropped: list[str] = []
    j = k + 1
    while j < len(steps):
        last = j + 1 if choices[j].pair == 1 and j + 1 < len(steps) else j
        before_fit, after_fit = steps[j - 1].fitted, steps[last].fitted
        before = steps[j - 1].residual_after
        name = " + ".join(s.effect for s in steps[j:last + 1])
        ctrl_before = ctrl_fits[j - 1]
        if before_fit is None or after_fit is None or (relative and (
                ctrl_before is None or ctrl_fits[last] is None)):
            for i in range(j, last + 1):
                steps[i] = replace(steps[i], test=None, indistinguishable={},
                                   evidence=steps[i].evidence + "; untested after the swap "
                                   f"{swap}: a refit failed")
            j = last + 1
            continue
        level = rt.alpha / max(choices[j].tests, 1)
        unit = _as_score(problem, name, after_fit, steps[last].residual_after)
        unit.test = improvement(before, unit.residual, level)
        r_ctrl = None
        if rt.control is not None:
            r_ctrl = rt.control.residual(ctrl_before)
            c_after = _as_score(rt.control, name, ctrl_fits[last],
                                rt.control.residual(ctrl_fits[last]))
            _excess_all([unit], before, {name: c_after}, r_ctrl, level)
        bar = choices[j].bar
        if not _passes(unit, _gain(problem, rt.per_record, before, unit), bar, relative):
            dropped.append(
                f"{name} dropped: it no longer passes from its new predecessor (validation "
                f"RMSE {float(np.sqrt(np.mean(before**2))) * problem.scale:.4g} → "
                f"{unit.rmse * problem.scale:.4g} {problem.unit}, t = {unit.test.t:.2f}, "
                f"critical {unit.test.critical:.2f})")
            del steps[j:last + 1], choices[j:last + 1], ctrl_fits[j:last + 1]
            if j < len(steps):
                _refit_prefixes(problem, steps, j, rt.base, None, rt.n_eff,
                                f"{swap} and the drop of {name}")
                if rt.control is not None:
                    _control_prefixes(rt, steps, ctrl_fits, j, None)
            continue
        held = {e for s in steps[:j] for e in s.effect.split(" + ")}  # its predecessors
        others = [n for n in choices[j].passing
                  if n != name and not set(n.split(" + ")) & held]
        refitted = [sc for n in others
                    if (sc := _score(problem, (*before_fit.effects, *n.split(" + ")),
                                     before_fit, rt.n_eff, quiet)) is not None]
        for sc in refitted:
            sc.test = improvement(before, sc.residual, level)
        if rt.control is not None and r_ctrl is not None:
            # each at ``level`` (already its round's Bonferroni level), as the unit above
            _excess_all(refitted, before,
                        _control_scores(rt.control, [sc.effect for sc in refitted],
                                        ctrl_before, rt.n_eff), r_ctrl,
                        level * max(len(refitted), 1))
        kept = [sc for sc in refitted
                if _passes(sc, _gain(problem, rt.per_record, before, sc), bar, relative)]
        ties = _ties(unit, [unit, *kept], rt.alpha)
        for i in range(j, last + 1):
            steps[i] = replace(steps[i], test=unit.test, indistinguishable=ties,
                               evidence=steps[i].evidence + "; test and ties from its new "
                               f"predecessor after the swap {swap}")
        j = last + 1
    for j in range(len(steps)):
        choices[j] = replace(choices[j], control_fit=ctrl_fits[j])
    return dropped


def _refit_prefixes(problem: Problem, steps: list[Step], k: int, base: Any,
                    final: CandidateScore | None, n_eff: float, swap: str) -> None:
    """After the swap ``swap`` at step ``k``: each step from ``k`` on gets the figures of its
    own structure (the base and the effects up to it), refitted with the loop's fit (the last
    step: ``final``, the swapped structure's fit, when given); its error before is the previous
    step's error after. A refit that fails leaves NaN figures and says so in the step's
    evidence."""
    pair_first = [s.params_fit is not s.fitted for s in steps]  # params from the pair's fit
    fits: list[Any] = [s.fitted for s in steps]
    prev = steps[k - 1].fitted if k > 0 else base
    for j in range(k, len(steps)):
        structure = (*base.effects, *(s.effect for s in steps[:j + 1]))
        sc = (final if final is not None and j == len(steps) - 1
              else None if prev is None
              else _score(problem, structure, prev, n_eff, lambda _m: None))
        before = steps[j - 1].rmse_after if j > 0 else steps[0].rmse_before
        if sc is None:
            nan = float("nan")
            size = steps[j].residual_after.size
            steps[j] = replace(steps[j], rmse_before=before, rmse_after=nan,
                               stats_after=ErrorStats(nan, nan, nan, nan),
                               residual_after=np.full(size, nan), params={}, fitted=None,
                               params_fit=None,
                               evidence=steps[j].evidence + f"; the refit after the swap {swap} "
                                        "failed: no error figures")
            fits[j] = None
            continue
        stats = error_stats(sc.residual, problem.scale)
        steps[j] = replace(steps[j], rmse_before=before, rmse_after=stats.rmse,
                           stats_after=stats, residual_after=sc.residual, fitted=sc.fitted)
        fits[j] = prev = sc.fitted
    for j in range(k, len(steps)):
        src = fits[j + 1] if pair_first[j] and j > k and j + 1 < len(steps) else fits[j]
        steps[j] = replace(steps[j], params_fit=src,
                           params={} if src is None
                           else problem.effect_params(src, steps[j].effect))


def _swap_pass(rt: _Retest, steps: list[Step], choices: list[_Choice], current: Any,
               res_cur: FloatArray,
               say: Callable[[str], None], ctrl_cur: Any, res_ctrl: FloatArray | None
               ) -> tuple[Any, FloatArray, Any, FloatArray | None, list[str]]:
    """The step-swap pass (module docstring, step 5); returns the final fit and residual, the
    control's, and one line per swap. ``steps`` are updated in place (the swapped step's effect
    and test; its and every later step's figures, :func:`_refit_prefixes`; every later step's
    test and ties, :func:`_retest_later`). Of the alternatives that pass, the lowest-RMSE one
    whose later steps all still pass is swapped in."""
    problem, control, n_eff = rt.problem, rt.control, rt.n_eff
    swaps: list[str] = []
    for _ in range(SWAP_PASSES):
        swapped = False
        for k, step in enumerate(steps[:-1]):  # the last one's alternatives were its round
            chosen = {s.effect for s in steps}
            alts = [sc.effect for sc in sorted(choices[k].singles, key=lambda sc: sc.rmse)
                    if " + " not in sc.effect and sc.effect not in chosen][:SWAP_POOL]
            if not alts:
                continue
            structure = {a: tuple(a if e == step.effect else e for e in current.effects)
                         for a in alts}
            tried = []
            ctrl: dict[str, CandidateScore] = {}
            for alt in alts:
                sc = _score(problem, structure[alt], current, n_eff, lambda _m: None)
                if sc is not None:
                    sc.effect = alt
                    tried.append(sc)
            _test_all(tried, res_cur, rt.alpha)
            if control is not None and res_ctrl is not None:
                for sc in tried:
                    c = _score(control, structure[sc.effect], ctrl_cur, n_eff, lambda _m: None)
                    if c is not None:
                        c.effect = sc.effect
                        ctrl[sc.effect] = c
                _excess_all(tried, res_cur, ctrl, res_ctrl, rt.alpha)
            rmse_old = float(np.sqrt(np.mean(res_cur**2))) * problem.scale
            for best in sorted((sc for sc in tried if _passes(sc, 1.0, 0.0, control is not None)),
                               key=lambda sc: sc.rmse):
                line = (f"{step.effect} → {best.effect}: validation RMSE {rmse_old:.4g} → "
                        f"{best.rmse * problem.scale:.4g} {problem.unit}"
                        + (f" (t = {best.test.t:.2f} > {best.test.critical:.2f})"
                           if best.test is not None else ""))
                swap = f"{step.effect} → {best.effect}"
                trial = list(steps)
                trial[k] = replace(step, effect=best.effect,
                                   evidence=f"swapped in for {step.effect} after the greedy loop",
                                   test=best.test, indistinguishable={})
                new_choices = list(choices)
                if choices[k].pair:  # a swapped pair member: the two are singles from now on
                    mate = k + 1 if choices[k].pair == 1 else k - 1
                    new_choices[mate] = replace(choices[mate], pair=0, bar=rt.min_gain,
                                                passing=(),
                                                tests=max(len(choices[mate].singles), 1))
                new_choices[k] = replace(choices[k], pair=0, bar=rt.min_gain, passing=())
                _refit_prefixes(problem, trial, k, rt.base, best, n_eff, swap)
                dropped = _retest_later(rt, trial, new_choices, k, ctrl.get(best.effect), swap)
                new_fit, new_res = best.fitted, best.residual
                new_ctrl = ctrl[best.effect].fitted if best.effect in ctrl else ctrl_cur
                if dropped:  # what remains must still beat the greedy structure
                    new_fit, new_res = trial[-1].fitted, trial[-1].residual_after
                    new_ctrl = new_choices[-1].control_fit
                    kept = (None if new_fit is None or (control is not None and new_ctrl is None)
                            else _as_score(problem, best.effect, new_fit, new_res))
                    level = rt.alpha / len(tried)  # the swap's own test, on what remains
                    if kept is not None:
                        kept.test = improvement(res_cur, new_res, level)
                        if control is not None and res_ctrl is not None:
                            kept.excess = excess_improvement(res_cur, new_res, res_ctrl,
                                                             control.residual(new_ctrl), level)
                    if kept is None or not _passes(kept, 1.0, 0.0, control is not None):
                        say(f"swap {line} not made: {'; '.join(dropped)}, and what remains is "
                            "not significantly better than the greedy structure")
                        continue
                    line += "; " + "; ".join(dropped)
                    trial[k] = replace(trial[k], test=kept.test)
                say(f"swap {line}")
                swaps.append(line)
                steps[:], choices[:] = trial, new_choices
                current, res_cur = new_fit, new_res
                if control is not None:
                    ctrl_cur = new_ctrl
                    res_ctrl = control.residual(new_ctrl) if best.effect in ctrl or dropped \
                        else res_ctrl
                swapped = True
                break
            if swapped:
                break
        if not swapped:
            break
    return current, res_cur, ctrl_cur, res_ctrl, swaps


def _ties(best: CandidateScore, passing: list[CandidateScore], alpha: float,
          name_of: Callable[[CandidateScore], str] = lambda sc: sc.effect
          ) -> dict[str, Improvement]:
    """The passing candidates the best one is not significantly better than (name → the test
    of the best against it)."""
    out = {}
    for sc in passing:
        if sc is best:
            continue
        test = improvement(sc.residual, best.residual, alpha)
        if not test.significant:
            out[name_of(sc)] = test
    return out


def run_loop(problem: Problem, min_gain: float = MIN_GAIN, max_steps: int = MAX_STEPS,
             progress: Callable[[str], None] | None = None,
             intervals: bool = True, choose_by: str = "pooled",
             alpha: float = ALPHA, control: Problem | None = None,
             swap: bool = False) -> LoopResult:
    """The greedy add-refit-repeat loop (module docstring); ``intervals``: size the named
    effects with their intervals (problems that can); ``choose_by``: one of ``CHOOSE_BY``;
    ``alpha``: the significance test's level (one-sided, before Bonferroni); ``control``: the
    same problem on control records (the same validation samples without the fault looked
    for; step 4c); ``swap``: the step-swap pass after the greedy loop (step 5)."""
    if choose_by not in CHOOSE_BY:
        raise ValueError(f"choose_by {choose_by!r}: expected one of {', '.join(CHOOSE_BY)}")
    if control is not None and choose_by != "pooled":
        raise ValueError("control records need choose_by 'pooled'")
    say = progress or (lambda _m: None)
    base = problem.fit((), None)
    res0 = problem.residual(base)
    char0 = characterise(problem, base, res0)
    stats0 = error_stats(res0, problem.scale)
    say(f"baseline: validation RMSE {stats0.rmse:.4g} {problem.unit}")
    current, res_cur, char_cur = base, res0, char0
    n_eff = effective_samples(res0)
    steps: list[Step] = []
    rounds: list[list[CandidateScore]] = []
    choices: list[_Choice] = []  # how each step was chosen (its retest after a swap)
    ctrl_base = ctrl_cur = control.fit((), None) if control is not None else None
    res_ctrl = control.residual(ctrl_cur) if control is not None else None
    relative = control is not None
    sigma = noise_floor(res0)
    per_record = choose_by == "per-record"
    if per_record and len(record_rmses(problem, res0)) < 1:
        raise ValueError("choose_by 'per-record' needs a problem that splits its validation "
                         "residual into records")
    while len(steps) < max_steps:
        rmse_cur = float(np.sqrt(np.mean(res_cur**2)))
        if rmse_cur <= NOISE_FACTOR * sigma:
            say(f"stop: RMSE {rmse_cur * problem.scale:.4g} {problem.unit} is at the noise floor "
                f"({sigma * problem.scale:.4g} {problem.unit})")
            break
        scores: list[CandidateScore] = []
        for effect in problem.candidates():
            if effect in current.effects:
                continue
            score = _score(problem, (*current.effects, effect), current, n_eff, say)
            if score is not None:
                scores.append(score)
        rounds.append(scores)
        if not scores:
            break
        def gain(sc: CandidateScore, res_now: FloatArray = res_cur) -> float:
            return _gain(problem, per_record, res_now, sc)

        def rank(sc: CandidateScore) -> float:  # lower is better
            return -gain(sc) if per_record else sc.bic

        def passes(sc: CandidateScore, bar: float) -> bool:
            return _passes(sc, gain(sc), bar, relative)

        _test_all(scores, res_cur, alpha)
        ctrl_by: dict[str, CandidateScore] = {}
        if control is not None and res_ctrl is not None:
            ctrl_by = _control_scores(control, [sc.effect for sc in scores], ctrl_cur, n_eff)
            _excess_all(scores, res_cur, ctrl_by, res_ctrl, alpha)
        passing = [sc for sc in scores if passes(sc, min_gain)]
        if passing:
            best = min(passing, key=rank)
            ties = _ties(best, passing, alpha)
            steps.append(_step(problem, best.effect, best, rmse_cur, char_cur, "", ties=ties))
            chosen_as = [sc.effect for sc in passing]
            if best.effect in ctrl_by:
                ctrl_cur, res_ctrl = ctrl_by[best.effect].fitted, ctrl_by[best.effect].residual
            choices.append(_Choice(len(scores), min_gain, tuple(chosen_as), 0, tuple(scores),
                                   ctrl_cur))
            say(f"add {best.effect}: RMSE {rmse_cur * problem.scale:.4g} → "
                f"{steps[-1].rmse_after:.4g}"
                + (f" (indistinguishable: {', '.join(ties)})" if ties else ""))
            current, res_cur = best.fitted, best.residual
            char_cur = characterise(problem, current, res_cur)
            continue
        best = min(scores, key=rank)
        test = best.test
        why = (f"needs > {100 * min_gain:.0f} %" if gain(best) <= min_gain
               else "not tested" if test is None
               else f"not significant: t = {test.t:.2f} ≤ {test.critical:.2f}"
               if not test.significant
               else "no control fit" if best.excess is None
               else f"no more than on the control: t = {best.excess.t:.2f} ≤ "
                    f"{best.excess.critical:.2f}")
        say(f"best candidate {best.effect} gains {100 * gain(best):.1f} % "
            f"({'mean per record; ' if per_record else ''}{why})")
        pairs = (_pairs(problem, scores, current, n_eff, say)
                 if len(steps) + 2 <= max_steps else [])
        if pairs:
            rounds.append(pairs)  # the pairs tried, as one more round of the report
            _test_all(pairs, res_cur, alpha)
            if control is not None and res_ctrl is not None:
                ctrl_by = _control_scores(control, [pr.effect for pr in pairs], ctrl_cur, n_eff)
                _excess_all(pairs, res_cur, ctrl_by, res_ctrl, alpha)
        # two effects must earn two steps' worth: 1 − (1 − min_gain)² (19 % for 10 %)
        pair_bar = 1.0 - (1.0 - min_gain) ** 2
        passing = [pr for pr in pairs if passes(pr, pair_bar)]
        if not passing:
            say("stop: no candidate and no pair of candidates passes")
            break
        pair = min(passing, key=rank)
        first, second = pair.effect.split(" + ")
        alone = next(sc for sc in scores if sc.effect == first)
        note = (f"; added with {second} as a pair: alone it changes the validation RMSE by "
                f"{100 * (alone.rmse - rmse_cur) / rmse_cur:+.1f} % (parameters: the pair's fit)")
        ties = _ties(pair, passing, alpha)
        steps.append(_step(problem, first, alone, rmse_cur, char_cur, note, params_of=pair,
                           ties=ties))
        steps.append(_step(problem, second, pair, alone.rmse, char_cur,
                           f"; added with {first} as a pair", ties=ties))
        steps[-2].test = steps[-1].test = pair.test
        if pair.effect in ctrl_by:
            ctrl_cur, res_ctrl = ctrl_by[pair.effect].fitted, ctrl_by[pair.effect].residual
        pair_names = tuple(pr.effect for pr in passing)
        # the control's model after the pair's first step alone: fitted only when a retest
        # needs it (_retest_later)
        choices += [_Choice(len(pairs), pair_bar, pair_names, 1, tuple(scores), None),
                    _Choice(len(pairs), pair_bar, pair_names, 2, tuple(scores), ctrl_cur)]
        say(f"add the pair {pair.effect}: RMSE {rmse_cur * problem.scale:.4g} → "
            f"{steps[-1].rmse_after:.4g}")
        current, res_cur = pair.fitted, pair.residual
        char_cur = characterise(problem, current, res_cur)
    swaps: list[str] = []
    if swap and len(steps) >= 2:
        rt = _Retest(problem, base, n_eff, alpha, min_gain, per_record, control, ctrl_base)
        current, res_cur, ctrl_cur, res_ctrl, swaps = _swap_pass(
            rt, steps, choices, current, res_cur, say, ctrl_cur, res_ctrl)
        if swaps:
            char_cur = characterise(problem, current, res_cur)
    unexplained = describe_unexplained(problem, char_cur)
    sizes = getattr(problem, "effect_intervals", None) if intervals else None
    final_params: dict[str, float] = {}
    final_intervals: dict[str, tuple[float, float]] = {}
    if sizes is not None:
        for s in steps:
            say(f"interval of {s.effect}")
            s.intervals = sizes(s.params_fit, s.effect)
        for effect in current.effects:
            final_params.update(problem.effect_params(current, effect))
            last = next((s for s in steps if s.params_fit is current and s.effect == effect),
                        None)
            final_intervals.update(last.intervals if last is not None
                                   else sizes(current, effect))
    check = getattr(problem, "identifiability", None)
    notes: list[str] = check(current) if check is not None else []
    score_of = getattr(problem, "score_residual", None)
    score_base = score_final = None
    if score_of is not None:
        r_base, r_final = score_of(base), score_of(current)
        if r_base is not None and r_final is not None:
            score_base = error_stats(r_base, problem.scale)
            score_final = error_stats(r_final, problem.scale)
    return LoopResult(base, res0, stats0, char0, steps, current, res_cur, char_cur,
                      rounds, unexplained, sigma, score_base, score_final, final_params,
                      final_intervals, notes, choose_by, swaps)


def describe_unexplained(problem: Problem, char: Characterisation) -> str | None:
    """Text naming the structure left in the final residual, or None when it looks white."""
    parts = []
    strong = [(k, r, p) for k, (r, p) in char.correlations.items() if abs(p) >= UNEXPLAINED_R]
    strong.sort(key=lambda t: -abs(t[2]))
    for k, r, p in strong[:3]:
        parts.append(f"residual still correlates with {k} (r = {r:.2f}, partial r = {p:.2f})")
    acf_key = f"{UNEXPLAINED_LAG_S:g}_s"
    if char.acf.get(acf_key, 0.0) >= UNEXPLAINED_ACF:
        parts.append(f"residual autocorrelation at {UNEXPLAINED_LAG_S:g} s is "
                     f"{char.acf[acf_key]:.2f} (slow structure no candidate explains)")
    if abs(char.stats.bias) > 0.5 * char.stats.rmse and char.stats.rmse > 0:
        parts.append(f"{char.quantity}: bias {char.stats.bias:.3g} {char.unit} is "
                     f"{100 * abs(char.stats.bias) / char.stats.rmse:.0f} % of the RMSE")
    return "; ".join(parts) if parts else None


def report_dict(problem: Problem, result: LoopResult) -> dict[str, Any]:
    """OUT.json (its documented layout): model, baseline, steps, final, unexplained (+ details)."""
    unit = problem.unit
    final_stats = error_stats(result.final_residual, problem.scale)

    def per_record(residual: FloatArray) -> dict[str, Any]:
        each = record_rmses(problem, residual)
        return {"record_rmse": [_r(r * problem.scale) for r in each]} if len(each) > 1 else {}

    base_rmse = result.baseline_stats.rmse
    steps = []
    for s in result.steps:
        steps.append({
            "effect": s.effect,
            "evidence": s.evidence,
            "rmse_before": _r(s.rmse_before),
            "rmse_after": _r(s.rmse_after),
            "params": {k: _r(v, 9) for k, v in s.params.items()},
            **per_record(s.residual_after),
            "mae_after": _r(s.stats_after.mae),
            "max_after": _r(s.stats_after.max),
            **({"params_interval": {k: [_r(lo, 9), _r(hi, 9)]
                                    for k, (lo, hi) in s.intervals.items()}}
               if s.intervals else {}),
            **({"significance": s.test.to_dict()} if s.test is not None else {}),
            "indistinguishable": {k: t.to_dict() for k, t in s.indistinguishable.items()},
        })
    score = ({"baseline": result.score_baseline.to_dict(unit),
              "final": result.score_final.to_dict(unit)}
             if result.score_baseline is not None and result.score_final is not None else None)
    return {
        "model": problem.model_name,
        "choose_by": result.choose_by,
        "baseline": result.baseline_stats.to_dict(unit),
        "steps": steps,
        "final": {
            **final_stats.to_dict(unit),
            "rmse_change_pct": _r(100.0 * (final_stats.rmse - base_rmse) / base_rmse, 2)
            if base_rmse > 0 else None,
            "effects": list(result.final.effects),
            **({"params": {k: _r(v, 9) for k, v in result.final_params.items()},
                "params_interval": {k: [_r(lo, 9), _r(hi, 9)]
                                    for k, (lo, hi) in result.final_intervals.items()}}
               if result.final_intervals else {}),
            "model": problem.export(result.final),
            "residual": result.final_char.to_dict(unit),
        },
        **({"score": score} if score is not None else {}),
        **({"identifiability": result.identifiability} if result.identifiability else {}),
        **({"swaps": result.swaps} if result.swaps else {}),
        "unexplained": result.unexplained,
        "noise_floor": _r(result.noise_floor * problem.scale),
        "baseline_model": problem.export(result.baseline),
        "baseline_residual": result.baseline_char.to_dict(unit),
        "candidates": [
            [{"effect": c.effect, "rmse": _r(c.rmse * problem.scale), "bic": _r(c.bic, 2),
              "n_params": c.n_params,
              **({"significance": c.test.to_dict()} if c.test is not None else {}),
              **({"excess_over_control": c.excess.to_dict()} if c.excess is not None else {}),
              **({"record_rmse": [_r(r * problem.scale) for r in c.record_rmse]}
                 if len(c.record_rmse) > 1 else {})}
             for c in sorted(rnd, key=lambda c: c.bic)]
            for rnd in result.rounds
        ],
    }


def format_table(problem: Problem, result: LoopResult) -> str:
    """The before/after table (RMSE, MAE, max in the unit and in % of the baseline RMSE)."""
    u = problem.unit
    rows = [("baseline", result.baseline_stats)] + [(f"+ {s.effect}", s.stats_after)
                                                     for s in result.steps]
    base = result.baseline_stats.rmse
    out = [f"{'step':<32} {'RMSE':>10} {'MAE':>10} {'max':>10} {'RMSE %':>8}   [{u}]"]
    for name, st in rows:
        pct = 100.0 * st.rmse / base if base > 0 else float("nan")
        out.append(f"{name:<32} {st.rmse:10.4g} {st.mae:10.4g} {st.max:10.4g} {pct:7.1f}%")
    for s in result.steps:
        out.append(f"  {s.effect}: {s.evidence}")
        if s.test is not None:
            out.append(f"    validation error lower beyond the noise: β = {s.test.beta:.3g}, "
                       f"t = {s.test.t:.2f} > {s.test.critical:.2f} ({s.test.df} df, Bonferroni "
                       "over the round)")
        if s.indistinguishable:
            out.append("    indistinguishable on the validation records (not significantly "
                       "worse): " + ", ".join(f"{k} (t = {t.t:.2f})"
                                              for k, t in s.indistinguishable.items()))
        for k, v in s.params.items():
            if k in s.intervals:
                lo, hi = s.intervals[k]
                out.append(f"    {k} = {v:.4g}  (95 % interval {lo:.4g} … {hi:.4g})")
    if result.final_intervals and len(result.steps) > 1:
        out.append("final model (every effect refitted together):")
        for k, v in result.final_params.items():
            if k in result.final_intervals:
                lo, hi = result.final_intervals[k]
                out.append(f"    {k} = {v:.4g}  (95 % interval {lo:.4g} … {hi:.4g})")
    for note in result.identifiability:
        out.append(f"identifiability: {note}")
    for line in result.swaps:
        out.append(f"swapped after the greedy loop: {line}")
    if result.score_baseline is not None and result.score_final is not None:
        b, f = result.score_baseline, result.score_final
        out.append(f"score records (never fitted on nor used to choose): RMSE {b.rmse:.4g} → "
                   f"{f.rmse:.4g} {u}, MAE {b.mae:.4g} → {f.mae:.4g}, max {b.max:.4g} → "
                   f"{f.max:.4g}")
    out.append(f"unexplained: {result.unexplained or 'none'}")
    return "\n".join(out)
