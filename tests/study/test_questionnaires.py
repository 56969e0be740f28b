"""NASA-TLX and Likert scoring against hand computation; answers out of scale are refused."""

from __future__ import annotations

from typing import Any

import pytest

from server.analysis.questionnaires import (
    TLX_IDS,
    TLX_PAIRS,
    Questionnaire,
    QuestionnaireError,
    StudyItem,
    raw_tlx,
    score_answers,
    tlx_weights,
    weighted_tlx,
)

RATINGS = {"mental": 70, "physical": 20, "temporal": 50, "performance": 30, "effort": 60, "frustration": 40}
# Hand-made tally: mental wins all 5, effort 4, temporal 3, frustration 2, performance 1, physical 0.
RANK = ["mental", "effort", "temporal", "frustration", "performance", "physical"]


def choices() -> dict[tuple[str, str], str]:
    return {(a, b): a if RANK.index(a) < RANK.index(b) else b for a, b in TLX_PAIRS}


def answers(**override: Any) -> dict[str, Any]:
    pairwise = [{"pair": [a, b], "chosen": c} for (a, b), c in choices().items()]
    likert = {f"{s}_{i}": 5 for s in ("knew_when", "willing", "helped", "smoothness") for i in (1, 2, 3)}
    return {"tlx": {"ratings": RATINGS, "pairwise": pairwise}, "likert": likert, **override}


def test_tlx_weights_and_weighted_score_match_hand_computation() -> None:
    weights = tlx_weights(choices())
    assert weights == {
        "mental": 5,
        "effort": 4,
        "temporal": 3,
        "frustration": 2,
        "performance": 1,
        "physical": 0,
    }
    assert sum(weights.values()) == 15
    # (5*70 + 0*20 + 3*50 + 1*30 + 4*60 + 2*40) / 15 = 850 / 15
    assert weighted_tlx(RATINGS, weights) == pytest.approx(850 / 15)
    assert raw_tlx(RATINGS) == pytest.approx(270 / 6)


def test_score_answers_reverse_codes_likert_items() -> None:
    body = answers()
    body["likert"]["knew_when_3"] = 2  # reverse-coded: 1 + 7 - 2 = 6
    scored = score_answers(Questionnaire(), body)
    assert scored.scores["likert:knew_when"] == pytest.approx((5 + 5 + 6) / 3)
    assert scored.scores["likert:willing"] == pytest.approx((5 + 5 + 3) / 3)
    assert scored.scores["tlx_weighted"] == pytest.approx(850 / 15)
    assert len([r for r in scored.rows if r.questionnaire == "tlx_pairwise"]) == 15
    assert len([r for r in scored.rows if r.questionnaire == "likert"]) == 12


def test_study_items_are_scored_and_checked() -> None:
    q = Questionnaire(
        tlx=False, likert_scales=(), items=(StudyItem("trust", "I trusted it", 1, 5, reverse=True),)
    )
    assert score_answers(q, {"items": {"trust": 2}}).scores == {"item:trust": 4.0}
    with pytest.raises(QuestionnaireError, match="trust"):
        score_answers(q, {"items": {"trust": 6}})


@pytest.mark.parametrize(
    "mutate",
    [
        lambda b: b["tlx"]["ratings"].update(mental=101),
        lambda b: b["tlx"]["ratings"].pop("effort"),
        lambda b: b["tlx"]["pairwise"].pop(),
        lambda b: b["tlx"]["pairwise"].append(dict(b["tlx"]["pairwise"][0])),
        lambda b: b["tlx"]["pairwise"][0].update(chosen="effort"),
        lambda b: b["likert"].update(knew_when_1=8),
        lambda b: b["likert"].update(knew_when_1=True),
        lambda b: b["likert"].pop("helped_2"),
        lambda b: b["likert"].update(unknown_1=3),
        lambda b: b.update(extra={}),
    ],
)
def test_bad_answers_are_refused(mutate: Any) -> None:
    body = answers()
    body["tlx"]["ratings"] = dict(RATINGS)
    mutate(body)
    with pytest.raises(QuestionnaireError):
        score_answers(Questionnaire(), body)


def test_spec_lists_every_item() -> None:
    spec = Questionnaire().spec()
    assert [s["id"] for s in spec["tlx"]["subscales"]] == list(TLX_IDS)
    assert len(spec["tlx"]["pairs"]) == 15
    assert all(len(s["items"]) == 3 and any(i["reverse"] for i in s["items"]) for s in spec["likert"])
