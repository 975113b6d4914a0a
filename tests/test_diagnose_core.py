"""The residual loop's selection rules (sim_harness.diagnose.core.run_loop) on a fake problem whose
validation residual per structure is set by hand: the single-step rule, the pair search, its
two-step bar and the report bookkeeping."""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np
import pytest

from sim_harness.diagnose.core import (
    ALPHA,
    excess_improvement,
    improvement,
    per_record_gain,
    relative_choice,
    report_dict,
    run_loop,
)

N = 2000
SIGNAL = np.sin(2 * np.pi * np.arange(N) / 20.0) * np.sqrt(2.0)  # RMSE 1, not white


@dataclass(frozen=True)
class FakeFit:
    effects: tuple[str, ...]
    n_params: int


class FakeProblem:
    """Structure → validation RMSE factor (``rmse``, by effect set) and parameter count."""

    unit = "u"
    scale = 1.0
    model_name = "fake"

    def __init__(self, rmse: dict[frozenset[str], float], extra_params: dict[str, int],
                 default_rmse: float = 1.0) -> None:
        self.rmse = rmse
        self.extra = extra_params
        self.default = default_rmse
        self.fits: list[tuple[str, ...]] = []

    def candidates(self) -> Sequence[str]:
        return tuple(self.extra)

    def fit(self, effects: tuple[str, ...], start: Any | None) -> FakeFit:
        self.fits.append(effects)
        return FakeFit(effects, 2 + sum(self.extra[e] for e in effects))

    def residual(self, fitted: FakeFit) -> np.ndarray:
        return self.rmse.get(frozenset(fitted.effects), self.default) * SIGNAL

    def regressors(self, fitted: FakeFit) -> dict[str, np.ndarray]:
        return {"r": SIGNAL}

    def controls(self, fitted: FakeFit) -> list[np.ndarray]:
        return []

    def effect_regressor(self, effect: str) -> str:
        return "r"

    def effect_params(self, fitted: FakeFit, effect: str) -> dict[str, float]:
        return {f"{effect}_in_a_structure_of": float(len(fitted.effects))}

    def export(self, fitted: FakeFit) -> dict[str, Any]:
        return {}

    def sample_period_s(self) -> float:
        return 1.0


def test_offsetting_pair_is_added_as_two_steps_with_the_pair_fit_parameters() -> None:
    rmse = {frozenset(): 1.0, frozenset("a"): 1.10, frozenset("b"): 1.05, frozenset("c"): 0.98,
            frozenset("ab"): 0.50}
    res = run_loop(FakeProblem(rmse, {"a": 1, "b": 1, "c": 1}), max_steps=3, min_gain=0.10)
    assert [s.effect for s in res.steps] == ["b", "a"]  # b: the better of the two alone
    first, second = res.steps
    assert first.rmse_before == 1.0 and abs(first.rmse_after - 1.05) < 1e-9  # honest: worse
    assert "added with a as a pair" in first.evidence and "+5.0 %" in first.evidence
    assert first.params == {"b_in_a_structure_of": 2.0}  # from the pair's fit, the kept one
    assert abs(second.rmse_after - 0.5) < 1e-9 and set(res.final.effects) == {"a", "b"}
    assert [s.effect for s in res.rounds[1]] == ["c + b", "c + a", "b + a"]  # pairs, a round


def test_two_small_effects_do_not_pass_as_a_pair() -> None:
    """Each gains under 10 %; together 15 % < the two-step bar 19 %: nothing is added."""
    rmse = {frozenset(): 1.0, frozenset("a"): 0.93, frozenset("b"): 0.92, frozenset("ab"): 0.85}
    res = run_loop(FakeProblem(rmse, {"a": 1, "b": 1}), max_steps=3, min_gain=0.10)
    assert res.steps == []
    rmse[frozenset("ab")] = 0.80  # 20 % > 19 %: now it passes
    res = run_loop(FakeProblem(rmse, {"a": 1, "b": 1}), max_steps=3, min_gain=0.10)
    assert [s.effect for s in res.steps] == ["b", "a"]


def test_a_passing_single_wins_over_a_lower_bic_candidate_that_misses_the_gain_bar() -> None:
    """a cuts 20 % (4 more parameters, still a lower BIC than now), b cuts 9.5 % with the lowest
    BIC: a is added; b alone would have stopped the loop."""
    rmse = {frozenset(): 1.0, frozenset("a"): 0.80, frozenset("b"): 0.905,
            frozenset("ab"): 0.80}
    res = run_loop(FakeProblem(rmse, {"a": 4, "b": 0}), max_steps=1, min_gain=0.10)
    scores = {s.effect: s for s in res.rounds[0]}
    assert scores["b"].bic < scores["a"].bic  # the quirk the rule must not fall for
    assert [s.effect for s in res.steps] == ["a"]


def test_no_pair_search_without_room_for_two_steps() -> None:
    rmse = {frozenset(): 1.0, frozenset("ab"): 0.3}
    prob = FakeProblem(rmse, {"a": 1, "b": 1}, default_rmse=1.2)
    res = run_loop(prob, max_steps=1, min_gain=0.10)
    assert res.steps == [] and ("a", "b") not in prob.fits


def _unit_white(n: int, seed: int) -> np.ndarray:
    x = np.random.default_rng(seed).standard_normal(n)
    return np.asarray(x / np.sqrt(np.mean(x**2)))


WHITE = (_unit_white(N // 2, 1), _unit_white(N - N // 2, 2))  # RMSE 1 each, white


class TwoRecordProblem(FakeProblem):
    """Two validation records of N/2 samples each (white: the BIC counts every sample):
    structure → (RMSE of record 1, of record 2)."""

    def __init__(self, rmse: dict[frozenset[str], tuple[float, float]],
                 extra_params: dict[str, int]) -> None:
        super().__init__({}, extra_params)
        self.pair_rmse = rmse

    def residual(self, fitted: FakeFit) -> np.ndarray:
        big, small = self.pair_rmse.get(frozenset(fitted.effects), self.pair_rmse[frozenset()])
        return np.concatenate([big * WHITE[0], small * WHITE[1]])

    def validation_record_sizes(self) -> list[int]:
        return [N // 2, N - N // 2]


def test_per_record_choice_lets_the_small_error_record_count() -> None:
    """k halves the small record's error (the knee at 25 °C), leaving the large one (the cold
    records) alone: pooled it gains 2 % and is refused, per record 25 % and is added; b gains
    8 % on the large record only and is refused either way."""
    rmse = {frozenset(): (4.0, 1.0), frozenset("k"): (4.0, 0.5), frozenset("b"): (3.68, 1.0),
            frozenset("kb"): (3.68, 0.5)}
    pooled = run_loop(TwoRecordProblem(rmse, {"k": 1, "b": 1}), max_steps=1, min_gain=0.10)
    assert pooled.steps == []
    each = run_loop(TwoRecordProblem(rmse, {"k": 1, "b": 1}), max_steps=1,
                    choose_by="per-record", min_gain=0.10)
    assert [s.effect for s in each.steps] == ["k"] and each.choose_by == "per-record"
    k = next(c for c in each.rounds[0] if c.effect == "k")
    assert np.allclose(k.record_rmse, (4.0, 0.5), rtol=1e-3)
    report = report_dict(TwoRecordProblem(rmse, {"k": 1, "b": 1}), each)
    assert report["choose_by"] == "per-record"
    assert report["candidates"][0][0]["record_rmse"] is not None
    assert np.allclose(report["steps"][0]["record_rmse"], (4.0, 0.5), rtol=1e-3)


def test_per_record_choice_refuses_an_effect_that_makes_the_pooled_error_worse() -> None:
    """w halves the small record's error but adds 10 % to the large one: a per-record mean of
    +20 %, yet the pooled RMSE and BIC rise, so it is not added."""
    rmse = {frozenset(): (4.0, 1.0), frozenset("w"): (4.4, 0.5)}
    res = run_loop(TwoRecordProblem(rmse, {"w": 1}), max_steps=1,
                   choose_by="per-record", min_gain=0.10)
    assert res.steps == []
    w = res.rounds[0][0]
    assert abs(per_record_gain((4.0, 1.0), w.record_rmse) - 0.20) < 1e-3


def test_per_record_choice_ranks_by_the_mean_record_cut() -> None:
    """Both pass; b has the lower pooled BIC (it cuts the large record), k the larger mean cut
    per record: pooled adds b, per record adds k."""
    rmse = {frozenset(): (4.0, 1.0), frozenset("k"): (3.4, 0.3), frozenset("b"): (2.8, 1.0)}
    pooled = run_loop(TwoRecordProblem(rmse, {"k": 1, "b": 1}), max_steps=1, min_gain=0.10)
    each = run_loop(TwoRecordProblem(rmse, {"k": 1, "b": 1}), max_steps=1,
                    choose_by="per-record", min_gain=0.10)
    assert [s.effect for s in pooled.steps] == ["b"]
    assert [s.effect for s in each.steps] == ["k"]


def test_per_record_choice_needs_records() -> None:
    with pytest.raises(ValueError, match="per-record"):
        run_loop(FakeProblem({}, {"a": 1}), choose_by="per-record")
    with pytest.raises(ValueError, match="choose_by"):
        run_loop(FakeProblem({}, {"a": 1}), choose_by="median")


# ----------------------------------------------------------------------------- significance
RNG = np.random.default_rng(7)
SLOW = np.sin(2 * np.pi * np.arange(N) / 700.0)  # the effect's signature: slow, RMSE 0.71
NOISE = [0.3 * RNG.standard_normal(N) for _ in range(4)]


class ArrayProblem(FakeProblem):
    """Structure → validation residual given as an array (``residuals``, by effect set)."""

    def __init__(self, residuals: dict[frozenset[str], np.ndarray],
                 extra_params: dict[str, int]) -> None:
        super().__init__({}, extra_params)
        self.residuals = residuals

    def residual(self, fitted: FakeFit) -> np.ndarray:
        return self.residuals.get(frozenset(fitted.effects), self.residuals[frozenset()])


def test_improvement_counts_the_residuals_own_noise() -> None:
    """Removing the signature the residual holds is significant (β ≈ 1); a change of the same
    size that is only noise is not; a slow (autocorrelated) residual widens the interval."""
    before = SLOW + NOISE[0]
    right = improvement(before, NOISE[0])
    assert right.beta == pytest.approx(1.0, abs=0.05) and right.significant
    noise_only = improvement(before, before - NOISE[1])  # the error grows: t < 0
    assert not noise_only.significant and noise_only.t < 0 and abs(noise_only.t_signature) < 3
    assert improvement(before, before).t == 0.0
    walk = np.cumsum(RNG.standard_normal(N)) * 0.05  # strongly autocorrelated model error
    small = 0.02 * SLOW
    iid_se = float(np.std(walk) / np.sqrt(np.dot(small, small)))  # as if every sample counted
    assert improvement(walk + small, walk).se > 3.0 * iid_se


def _ar1(rho: float, seed: int) -> np.ndarray:
    """An AR(1) model error of unit RMSE (not white: the noise floor stop does not fire)."""
    w = np.random.default_rng(seed).standard_normal(N)
    x = np.empty(N)
    x[0] = w[0]
    for k in range(1, N):
        x[k] = rho * x[k - 1] + w[k]
    return np.asarray(x / np.sqrt(np.mean(x**2)))


def test_a_small_cut_is_added_when_significant_and_refused_when_it_is_noise() -> None:
    """Both cut the validation RMSE by ~3 % (above a 2 % --min-gain, below the old 10 %): s
    removes a small slow signature the residual holds, n swaps one model error for another."""
    error = _ar1(0.7, 3)
    base = 0.35 * SLOW + error
    now = float(np.sqrt(np.mean(base**2)))
    other = _ar1(0.7, 4) * (0.97 * now)
    res = run_loop(ArrayProblem({frozenset(): base, frozenset("n"): other},
                                {"n": 1}), max_steps=1, min_gain=0.02)
    test = res.rounds[0][0].test
    assert res.steps == [] and test is not None and not test.significant
    res = run_loop(ArrayProblem({frozenset(): base, frozenset("s"): error},
                                {"s": 1}), max_steps=1, min_gain=0.02)
    assert [s.effect for s in res.steps] == ["s"] and res.steps[0].test is not None
    step = res.steps[0]
    assert 0.95 * step.rmse_before < step.rmse_after < 0.98 * step.rmse_before
    res = run_loop(ArrayProblem({frozenset(): base, frozenset("s"): error},
                                {"s": 1}), max_steps=1, min_gain=0.10)
    assert res.steps == []  # --min-gain still applies beside the test


def test_candidates_within_noise_of_the_best_are_listed_as_indistinguishable() -> None:
    """a and b both remove the signature and differ only by noise: a tie, reported; c removes
    half of it: it passes, but the best is significantly better than c."""
    base = SLOW + NOISE[0]
    residuals = {frozenset(): base, frozenset("a"): NOISE[0] + 0.02 * NOISE[1],
                 frozenset("b"): NOISE[0] + 0.02 * NOISE[2], frozenset("c"): 0.5 * SLOW + NOISE[0]}
    prob = ArrayProblem(residuals, {"a": 1, "b": 1, "c": 1})
    res = run_loop(prob, max_steps=1)
    (step,) = res.steps
    other = ({"a", "b"} - {step.effect}).pop()
    assert step.effect in {"a", "b"} and set(step.indistinguishable) == {other}
    rep = report_dict(prob, res)
    assert set(rep["steps"][0]["indistinguishable"]) == {other}
    assert rep["steps"][0]["significance"]["significant"] is True


# ----------------------------------------------------------------------------- step swap
#: a alone fits best (it carries part of b and of c); {c, b} is the true structure
SWAP_RESIDUALS = {frozenset(): SLOW + NOISE[0], frozenset("a"): 0.55 * SLOW + NOISE[0],
                  frozenset("b"): 0.75 * SLOW + NOISE[0], frozenset("c"): 0.8 * SLOW + NOISE[0],
                  frozenset("ab"): 0.4 * SLOW + NOISE[0], frozenset("ac"): 0.45 * SLOW + NOISE[0],
                  frozenset("bc"): NOISE[0]}


def test_swap_pass_replaces_a_step_the_greedy_order_chose_wrong() -> None:
    """a alone fits best, so the greedy loop adds a, then b; {c, b} fits far better: the swap
    pass puts c in a's place, and c's step reports c's own figures."""
    residuals = SWAP_RESIDUALS
    prob = ArrayProblem(residuals, {"a": 1, "b": 1, "c": 1})
    greedy = run_loop(prob, max_steps=2, min_gain=0.02)
    assert [s.effect for s in greedy.steps] == ["a", "b"] and greedy.swaps == []
    res = run_loop(prob, max_steps=2, min_gain=0.02, swap=True)
    assert set(res.final.effects) == {"b", "c"} and [s.effect for s in res.steps] == ["c", "b"]
    assert len(res.swaps) == 1 and res.swaps[0].startswith("a → c")
    assert "swapped in for a" in res.steps[0].evidence
    assert np.allclose(res.final_residual, NOISE[0])
    assert res.steps[-1].rmse_after == pytest.approx(float(np.sqrt(np.mean(NOISE[0] ** 2))))
    c_alone = float(np.sqrt(np.mean(residuals[frozenset("c")] ** 2)))  # not a's figure
    assert res.steps[0].rmse_after == pytest.approx(c_alone)
    assert np.allclose(res.steps[0].residual_after, residuals[frozenset("c")])
    assert res.steps[1].rmse_before == pytest.approx(c_alone)
    assert res.steps[0].rmse_before == pytest.approx(res.baseline_stats.rmse)
    assert res.steps[0].fitted.effects == ("c",) and res.steps[-1].params_fit is res.final
    assert report_dict(prob, res)["swaps"] == res.swaps


class FailingArrayProblem(ArrayProblem):
    """An :class:`ArrayProblem` whose fit of the structures ``fails`` raises."""

    def __init__(self, residuals: dict[frozenset[str], np.ndarray],
                 extra_params: dict[str, int], fails: set[frozenset[str]]) -> None:
        super().__init__(residuals, extra_params)
        self.fails = fails

    def fit(self, effects: tuple[str, ...], start: Any | None) -> FakeFit:
        if frozenset(effects) in self.fails:
            raise ValueError("no convergence")
        return super().fit(effects, start)


def test_swap_pass_refits_every_later_step_and_says_when_a_refit_fails() -> None:
    """Greedy a, d, b (d removes a second signature every structure without it holds); a → c.
    The middle step's structure {c, d} cannot be refitted: its figures are NaN and its evidence
    says so, the last step's error before is NaN too, its error after the final fit's."""
    second = 0.5 * np.sin(2 * np.pi * np.arange(N) / 230.0)
    residuals = {s | {"d"}: r for s, r in SWAP_RESIDUALS.items()}
    residuals.update({s: r + second for s, r in SWAP_RESIDUALS.items()})
    prob = FailingArrayProblem(residuals, {"a": 1, "b": 1, "c": 1, "d": 1}, {frozenset("cd")})
    greedy = run_loop(prob, max_steps=3, min_gain=0.02)
    assert [s.effect for s in greedy.steps] == ["a", "d", "b"]
    res = run_loop(prob, max_steps=3, min_gain=0.02, swap=True)
    assert [s.effect for s in res.steps] == ["c", "d", "b"]
    first, middle, last = res.steps
    c_alone = float(np.sqrt(np.mean(residuals[frozenset("c")] ** 2)))
    assert first.rmse_after == pytest.approx(c_alone) and middle.rmse_before == first.rmse_after
    assert np.isnan(middle.rmse_after) and np.isnan(middle.stats_after.max)
    assert "the refit after the swap a → c failed" in middle.evidence and middle.params == {}
    assert np.isnan(last.rmse_before) and np.allclose(last.residual_after, NOISE[0])
    rep = report_dict(prob, res)["steps"]
    assert rep[1]["rmse_after"] is None and rep[2]["rmse_after"] == pytest.approx(
        float(np.sqrt(np.mean(NOISE[0] ** 2))), abs=1e-6)


def test_after_a_swap_a_later_step_is_tested_from_its_new_predecessor() -> None:
    """Greedy a, b with d tied to b (from a, d removes as much as b); a → c. From c, b removes
    all of c's error while d removes less: b's test is now the test from c, and d is no longer
    indistinguishable (the greedy order's tie list and test are gone)."""
    residuals = {**SWAP_RESIDUALS, frozenset("ad"): 0.4 * SLOW + NOISE[0] + 0.02 * NOISE[2],
                 frozenset("cd"): 0.5 * SLOW + NOISE[0]}
    prob = ArrayProblem(residuals, {"a": 1, "b": 1, "c": 1, "d": 1})
    greedy = run_loop(prob, max_steps=2, min_gain=0.02)
    assert [s.effect for s in greedy.steps] == ["a", "b"]
    assert set(greedy.steps[1].indistinguishable) == {"d"}
    res = run_loop(prob, max_steps=2, min_gain=0.02, swap=True)
    assert [s.effect for s in res.steps] == ["c", "b"] and len(res.swaps) == 1
    later = res.steps[1]
    fresh = improvement(residuals[frozenset("c")], residuals[frozenset("bc")], ALPHA / 3)
    assert later.test == fresh and later.test != greedy.steps[1].test
    assert later.indistinguishable == {}
    assert "test and ties from its new predecessor after the swap a → c" in later.evidence


#: greedy a, d, b: d removes a second signature only beside a (with c it does nothing)
SECOND = 0.5 * np.sin(2 * np.pi * np.arange(N) / 230.0)
DROP_RESIDUALS = {frozenset(): SLOW + SECOND + NOISE[0],
                  frozenset("a"): 0.55 * SLOW + SECOND + NOISE[0],
                  frozenset("b"): 0.75 * SLOW + SECOND + NOISE[0],
                  frozenset("c"): 0.8 * SLOW + SECOND + NOISE[0],
                  frozenset("ab"): 0.4 * SLOW + SECOND + NOISE[0],
                  frozenset("ac"): 0.45 * SLOW + SECOND + NOISE[0],
                  frozenset("ad"): 0.55 * SLOW + NOISE[0],
                  frozenset("abd"): 0.4 * SLOW + NOISE[0],
                  frozenset("acd"): 0.45 * SLOW + NOISE[0],
                  frozenset("cd"): 0.8 * SLOW + SECOND + NOISE[0],
                  frozenset("bcd"): NOISE[0], frozenset("bc"): NOISE[0]}


def test_a_later_step_that_no_longer_passes_after_a_swap_is_dropped() -> None:
    """a → c: from c, d changes nothing, so it is dropped, b is refitted without it and
    retested from c, and what remains ({c, b}) still beats the greedy structure."""
    prob = ArrayProblem(DROP_RESIDUALS, {"a": 1, "b": 1, "c": 1, "d": 1})
    greedy = run_loop(prob, max_steps=3, min_gain=0.02)
    assert [s.effect for s in greedy.steps] == ["a", "d", "b"]
    res = run_loop(prob, max_steps=3, min_gain=0.02, swap=True)
    assert [s.effect for s in res.steps] == ["c", "b"] and set(res.final.effects) == {"b", "c"}
    assert len(res.swaps) == 1 and res.swaps[0].startswith("a → c")
    assert "d dropped: it no longer passes from its new predecessor" in res.swaps[0]
    assert np.allclose(res.final_residual, NOISE[0])
    later = res.steps[1]
    assert later.test == improvement(DROP_RESIDUALS[frozenset("c")], NOISE[0], ALPHA / 2)
    assert later.rmse_before == pytest.approx(res.steps[0].rmse_after)
    assert later.fitted.effects == ("c", "b")
    # a control that no structure changes: every excess is the plain test, the same result
    flat = ArrayProblem({frozenset(): SLOW + SECOND + NOISE[3]}, prob.extra)
    on_ctrl = run_loop(prob, max_steps=3, min_gain=0.02, swap=True, control=flat)
    assert [s.effect for s in on_ctrl.steps] == ["c", "b"] and on_ctrl.swaps == res.swaps
    assert on_ctrl.steps[1].test == later.test


def test_a_swap_whose_drops_leave_a_worse_structure_is_not_made() -> None:
    """As above, but without d, b from c removes only part of the error: {c, b} is worse than
    the greedy {a, d, b}, so the swap is not made and the greedy steps stay."""
    residuals = {**DROP_RESIDUALS, frozenset("bc"): 0.5 * SLOW + SECOND + NOISE[0]}
    said: list[str] = []
    res = run_loop(ArrayProblem(residuals, {"a": 1, "b": 1, "c": 1, "d": 1}), max_steps=3,
                   min_gain=0.02, swap=True, progress=said.append)
    assert [s.effect for s in res.steps] == ["a", "d", "b"] and res.swaps == []
    assert any(m.startswith("swap a → c") and "not made" in m and "d dropped" in m
               for m in said)


def test_swap_pass_keeps_the_steps_when_no_alternative_is_significantly_better() -> None:
    """The alternative in a's place differs from the greedy structure by noise only: no swap."""
    residuals = {frozenset(): SLOW + NOISE[0], frozenset("a"): 0.5 * SLOW + NOISE[0],
                 frozenset("b"): 0.8 * SLOW + NOISE[0], frozenset("c"): 0.8 * SLOW + NOISE[0],
                 frozenset("ab"): NOISE[0], frozenset("bc"): NOISE[0] + 0.01 * NOISE[1]}
    res = run_loop(ArrayProblem(residuals, {"a": 1, "b": 1, "c": 1}),
                   max_steps=2, min_gain=0.02, swap=True)
    assert [s.effect for s in res.steps] == ["a", "b"] and res.swaps == []


# ----------------------------------------------------------------------------- control records
def test_excess_test_tells_the_records_own_effect_from_the_injected_one() -> None:
    """The same cut on the records and on the control is no excess; a cut only the records
    have is; the control must be the same samples."""
    before, ctrl_before = SLOW + NOISE[0], SLOW + NOISE[1]
    same = excess_improvement(before, NOISE[0], ctrl_before, NOISE[1])
    assert not same.significant and abs(same.t) < 3
    only_here = excess_improvement(before, NOISE[0], ctrl_before, ctrl_before)
    assert only_here.significant and only_here.t > 5
    with pytest.raises(ValueError, match="same samples"):
        excess_improvement(before, NOISE[0], ctrl_before[:10], NOISE[1][:10])


def test_control_records_keep_the_loop_from_naming_the_records_own_effect() -> None:
    """own cuts the error of both the records and the control (it is the records' own effect),
    more than fault does; the plain loop names own, the loop with the control names fault,
    and ``relative_choice`` on the plain runs' first rounds gives the same answer."""
    fault = 0.6 * np.cos(2 * np.pi * np.arange(N) / 50.0)
    records = {frozenset(): SLOW + fault + NOISE[0], frozenset(["own"]): fault + NOISE[0],
               frozenset(["fault"]): SLOW + NOISE[0]}
    control = {frozenset(): SLOW + NOISE[1], frozenset(["own"]): NOISE[1],
               frozenset(["fault"]): SLOW + NOISE[1]}
    extra = {"own": 1, "fault": 1}
    plain = run_loop(ArrayProblem(records, extra), max_steps=1, min_gain=0.02)
    assert [s.effect for s in plain.steps] == ["own"]
    rel = run_loop(ArrayProblem(records, extra), max_steps=1, min_gain=0.02,
                   control=ArrayProblem(control, extra))
    assert [s.effect for s in rel.steps] == ["fault"]
    scores = {c.effect: c for c in rel.rounds[0]}
    assert scores["own"].excess is not None and not scores["own"].excess.significant
    assert scores["fault"].excess is not None and scores["fault"].excess.significant
    ctrl_run = run_loop(ArrayProblem(control, extra), max_steps=1, min_gain=0.02)
    chosen = relative_choice(plain.rounds[0], plain.baseline_residual, ctrl_run.rounds[0],
                             ctrl_run.baseline_residual, min_gain=0.02)
    assert chosen is not None and chosen.effect == "fault"
    same = relative_choice(ctrl_run.rounds[0], ctrl_run.baseline_residual, ctrl_run.rounds[0],
                           ctrl_run.baseline_residual, min_gain=0.02)
    assert same is None  # the clean control against itself: nothing, by construction
    with pytest.raises(ValueError, match="pooled"):
        run_loop(ArrayProblem(records, extra), choose_by="per-record",
                 control=ArrayProblem(control, extra))


def test_excess_test_without_a_change_on_the_control_is_the_loops_own_test() -> None:
    before = SLOW + NOISE[0]
    for after in (NOISE[0], 0.5 * SLOW + NOISE[0], before - NOISE[1]):
        plain = improvement(before, after)
        paired = excess_improvement(before, after, NOISE[2], NOISE[2])
        assert paired.t == pytest.approx(plain.t, rel=1e-9) and paired.df == plain.df
