"""The one verdict rule of every comparison the project prints: the policy tables' paired
comparisons, two policies paired (`compare`) and the paper's claims (`tagrl.reproduce.claims`).

    decide(ahead, decisive, same=False, margin=None, words=("better", "worse")) -> str

A verdict names a side (`words`) only when its test is decisive and the effect has a side;
"same" when it is not decisive but equivalence is shown (two one-sided tests within the
margin); both: "better, within ±m"; neither: "inconclusive". Each caller brings its test: a
paired difference's crossed 95% interval on one side of 0 (`paired_verdict`), a Holm-adjusted
p below the level (the claims).
"""

from __future__ import annotations

from typing import Any

# the margins of "the same as" (two one-sided tests on the crossed 90% interval): a found rate
# within 0.02 and a time to find within 2 steps
EQUIVALENCE = {"found_rate": 0.02, "mean_time_to_find": 2.0}


def decide(ahead: int, decisive: bool, same: bool = False, margin: float | None = None,
           words: tuple[str, str] = ("better", "worse")) -> str:
    """The verdict of a test: `ahead` the effect's side (+1 for the first, -1 against, 0
    none), `decisive` whether the test rejects no difference, `same` whether equivalence
    within `margin` is shown."""
    if decisive and ahead:
        word = words[0] if ahead > 0 else words[1]
        return f"{word}, within ±{margin:g}" if same else word
    return "same" if same else "inconclusive"


def paired_side(paired: dict[str, Any]) -> int:
    """+1 / -1: the crossed 95% interval of a `paired_difference` wholly above / below 0 (a
    two-sided test at 0.05); 0 otherwise."""
    ci = paired["crossed"]
    if ci is None:
        return 0
    return 1 if ci[1] > 0 else -1 if ci[2] < 0 else 0


def paired_verdict(paired: dict[str, Any], higher_is_better: bool) -> str:
    """better / worse / inconclusive of a paired difference (the side of its interval)."""
    side = paired_side(paired) * (1 if higher_is_better else -1)
    return decide(side, side != 0)


def equivalent(paired: dict[str, Any], margin: float) -> bool:
    """Two one-sided tests at 0.05 (TOST): the crossed 90% interval of `paired_difference`
    lies within (-margin, +margin)."""
    ci = paired["crossed_90"]
    return ci is not None and -margin < ci[0] and ci[1] < margin


def verdict_words(p: dict[str, Any], measure: str) -> str:
    """A stored comparison's verdict on `measure` ("found_rate" or "time"; a suite row's
    `paired` entry), with its equivalence."""
    side = {"better": 1, "worse": -1}.get(p[f"{measure}_verdict"], 0)
    margin = EQUIVALENCE["found_rate" if measure == "found_rate" else "mean_time_to_find"]
    return decide(side, side != 0, bool(p.get(f"{measure}_equivalent")), margin)
