"""The paper-claims table of ``bench paper``: labels from constructed metrics tables, and the claims'
line numbers and quotes against the paper's text (when this machine has it)."""
from __future__ import annotations

import os
from pathlib import Path

import pandas as pd
import pytest

from bench.paper import PAPER_CLAIMS, SEED_TEXT, _claims_table, _example, _judge, _paper_cases
from controllers.registry import PAPER_AGENT

#: the paper's text as the project was given it; a clone usually does not have it (those tests skip)
SEED = Path(os.environ.get("PAPER_SEED_TEXT", f"/work/shared/seeds/{SEED_TEXT}"))


def _case(example: int):
    """The registered case of the paper's "Case N" (names come from the registry, not typed here)."""
    return next(c for c in _paper_cases() if _example(c) == example)


def _claim(example: int, reward: str):
    return next(c for c in PAPER_CLAIMS if c.example == example and c.reward == reward)


def _metrics(case, **per_seed: list[float]) -> pd.DataFrame:
    """Nominal metrics of the paper's agent on ``case``: one value per seed for each metric."""
    rows = [{"case": case.name, "controller": PAPER_AGENT, "seed": s, "metric": m, "value": v, "scenario": "nominal"}
            for m, vals in per_seed.items() for s, v in enumerate(vals)]
    return pd.DataFrame(rows)


def test_a_positive_claim_is_met_or_missed():
    case, claim = _case(1), _claim(1, "linear")
    label, cell = _judge(_metrics(case, offset_over_eps=[1.0, 1.5, 2.0]), case, claim, "paper", {})
    assert label == "agrees" and "eq. 17 tracks" in cell and "(3 seeds)" in cell
    label, cell = _judge(_metrics(case, offset_over_eps=[5.0]), case, claim, "paper", {})
    assert label == "disagrees" and "leaves an offset" in cell and "(1 seed)" in cell
    assert _judge(None, case, claim, "paper", {})[0] == "not run"
    assert _judge(_metrics(case, iae=[1.0]), case, claim, "paper", {})[0] == "not run"


def test_case3_eq17_tracking_disagrees_with_the_papers_negative_result():
    """The paper: eq. 17 leaves an offset on case 3.  A run with eq. 17 that tracks contradicts it,
    whatever its settings; one that leaves an offset agrees; a run with eq. 18 does not test it."""
    case, neg, pos = _case(3), _claim(3, "linear"), _claim(3, "polar")
    assert not neg.tracks and pos.tracks
    tracks = _metrics(case, offset_over_eps=[1.8, 1.9, 2.0])
    label, cell = _judge(tracks, case, neg, "standard", {"reward": "linear"})
    assert label == "disagrees" and "eq. 17 tracks" in cell
    assert "**agrees**" not in cell and "reproduced" not in cell
    assert _judge(tracks, case, pos, "standard", {"reward": "linear"})[0] == "not tested"
    assert _judge(_metrics(case, offset_over_eps=[9.0]), case, neg, "standard", {"reward": "linear"})[0] == "agrees"
    # the table: the eq. 17 row's standard column and its reasons
    table = _claims_table(tracks, {"profile": "standard", "overrides": {"reward": "linear"}})
    row = next(r for r in table.splitlines() if f"(`{case.name}`)" in r and neg.says in r)
    standard = row.split(" | ")[3]
    assert standard.startswith("**disagrees**") and "**agrees**" not in standard and "reproduced" not in row
    assert "does not appear with these settings" in row


def test_case3_eq18_with_the_papers_settings_that_fails_disagrees():
    case = _case(3)
    fails = _metrics(case, offset_over_eps=[49.5])
    label, cell = _judge(fails, case, _claim(3, "polar"), "paper", {})
    assert label == "disagrees" and "eq. 18 leaves an offset" in cell and "49.50 > 2" in cell
    assert _judge(fails, case, _claim(3, "linear"), "paper", {})[0] == "not tested"
    assert _judge(_metrics(case, offset_over_eps=[1.2]), case, _claim(3, "polar"), "paper", {})[0] == "agrees"


def test_plant_change_times_are_judged_against_the_papers():
    case, claim = _case(4), _claim(4, "linear")
    assert case.events and (claim.t_learn, claim.t_recover) == (2700.0, 1500.0)

    def label(t_learn, t_recover):
        df = _metrics(case, offset_over_eps=[0.5] * len(t_learn), t_learn=t_learn, t_recover=t_recover)
        return _judge(df, case, claim, "paper", {})

    got, cell = label([1400.0, 1600.0], [700.0, 900.0])
    assert got == "agrees" and "t_learn 1500 (2/2) ≤ 2700 s" in cell and "t_recover 800 (2/2) ≤ 1500 s" in cell
    assert label([2600.0, 2900.0], [700.0, 900.0])[0] == "disagrees"        # mean t_learn 2750 > 2700
    assert label([1400.0, 1600.0], [1400.0, 1700.0])[0] == "disagrees"      # mean t_recover 1550 > 1500
    got, cell = label([1400.0, float("nan")], [700.0, 900.0])               # a seed that never learned
    assert got == "disagrees" and "(1/2)" in cell


def test_the_table_has_a_row_per_claim_and_both_settings():
    frames = [_metrics(c, offset_over_eps=[1.0]) for c in _paper_cases()]
    df = pd.concat(frames, ignore_index=True)
    table = _claims_table(df, {"profile": "standard"}, df, {"profile": "paper", "ddpg_profile": "paper"})
    rows = [r for r in table.splitlines() if r.startswith("| Case ")]
    assert len(rows) == len([c for c in PAPER_CLAIMS if any(_example(k) == c.example for k in _paper_cases())])
    assert "`paper` profile" in table and "`standard` profile" in table
    assert "not run" in _claims_table(df)                                    # no run with the paper's settings
    # a bench profile that gives its controllers another profile's budgets is judged by those
    assert "`standard` profile" in _claims_table(df, {"profile": "reference", "budgets": "standard"})


def test_every_claim_names_a_registered_case_and_its_quote_states_the_claim():
    examples = {_example(c) for c in _paper_cases()}
    for claim in PAPER_CLAIMS:
        assert claim.example in examples, claim
        q = claim.quote
        eq = {"linear": ("(17)", "linear reward"), "polar": ("(18)", "polar reward")}[claim.reward]
        assert any(s in q for s in eq), claim
        if not claim.tracks:
            assert "offset" in q, claim
        for t in (claim.t_learn, claim.t_recover):
            if t is not None:
                assert f"{t:.0f} seconds" in q, claim


@pytest.mark.skipif(not SEED.exists(), reason=f"the paper's text {SEED} is not on this machine")
def test_every_claim_line_holds_its_quote():
    lines = SEED.read_text(encoding="utf-8").splitlines()
    for claim in PAPER_CLAIMS:
        text = lines[claim.line - 1]
        for fragment in claim.quote.split(" … "):
            assert fragment in text, (claim.example, claim.reward, claim.line, fragment)
        eq = {"linear": ("(17)", "linear reward"), "polar": ("(18)", "polar reward")}[claim.reward]
        assert any(s in text for s in eq) or "offset" in text, claim
