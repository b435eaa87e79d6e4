"""Coverage of a reconstruction: which photos were left out and why, from the view graph."""

from __future__ import annotations

import numpy as np

from core.sfm.coverage import coverage, coverage_warnings
from core.sfm.matching import ViewGraph


def _graph(names, pairs):
    idx = {n: k for k, n in enumerate(names)}
    p = np.array([(idx[a], idx[b]) for a, b in pairs], np.int64).reshape(-1, 2)
    return ViewGraph(np.arange(len(names)), names, p, np.full(len(p), 100))


def test_left_out_photos_are_split_by_cause_and_groups_counted():
    names = [f"{c}{k}" for c in "ab" for k in range(4)] + ["lonely", "weak"]
    chain = [(f"{c}{k}", f"{c}{k + 1}") for c in "ab" for k in range(3)] + [("weak", "a0")]
    cov = coverage(_graph(names, chain), names, registered={f"a{k}" for k in range(4)})
    assert cov["photos"] == 10 and cov["registered"] == 4
    assert cov["no_verified_pair"] == ["lonely"]  # in no verified pair at all
    assert set(cov["weak_pairs"]) == {"b0", "b1", "b2", "b3", "weak"}
    assert cov["groups"] == [5, 4]  # a* + weak, b*; the lone photo is no group
    lines = coverage_warnings(cov)
    assert lines[0].startswith("only 4/10 photos registered: 1 has no verified pair")
    assert "5 have pairs too weak" in lines[0]
    assert lines[1].startswith("the photos form 2 groups") and "sizes 5, 4" in lines[1]


def test_a_covered_run_says_nothing():
    names = [f"p{k}" for k in range(10)]
    cov = coverage(_graph(names, [(f"p{k}", f"p{k + 1}") for k in range(9)]), names, set(names[:9]))
    assert cov["registered"] == 9 and coverage_warnings(cov) == []  # 90 %: no warning


def test_priors_along_a_line_warn_that_they_leave_the_roll_loose():
    from core.sfm.pipeline import roll_warning

    assert roll_warning({}) == [] and roll_warning({"prior_roll_uncertainty_deg": 0.4}) == []
    (text,) = roll_warning({"prior_roll_uncertainty_deg": 31.0})
    assert "near a line" in text and "31 deg" in text
