"""The user study's questionnaires: definitions, answer validation and scoring. Pure: no I/O.

- Weighted NASA-TLX as Hart & Staveland (1988) define it: six subscales rated 0-100; the 15
  pairwise comparisons of the subscales give each subscale a weight, the number of times it was
  chosen as the larger contributor to workload (0-5, summing to 15); the weighted score is
  ``sum(weight * rating) / 15``. The raw TLX (Hart 2006, "NASA-TLX 20 years later") is the
  unweighted mean of the six ratings.
- The paper's four Likert scales (three 7-point items each; names from the paper, Section "User
  study"). The paper names the scales but not their items: the item texts below are ours, one
  reverse-coded item per scale (scored ``min + max - value``), so that acquiescence shows up in
  Cronbach's alpha instead of inflating it.
- A study's own items (any integer range, optionally reverse-coded).

The lab (``server.lab.study``) stores the answers; the study analysis reads the same scoring
from here, so there is one definition of every score.
"""

from __future__ import annotations

import itertools
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from typing import Any, Final


class QuestionnaireError(ValueError):
    """An answer set that does not fit the questionnaire; the message names the item and the rule."""


# ----------------------------------------------------------------------------- NASA-TLX


@dataclass(frozen=True)
class TlxSubscale:
    id: str
    name: str
    question: str
    low: str = "Very Low"
    high: str = "Very High"


TLX_SUBSCALES: Final = (
    TlxSubscale("mental", "Mental Demand", "How mentally demanding was the task?"),
    TlxSubscale("physical", "Physical Demand", "How physically demanding was the task?"),
    TlxSubscale("temporal", "Temporal Demand", "How hurried or rushed was the pace of the task?"),
    TlxSubscale(
        "performance",
        "Performance",
        "How successful were you in accomplishing what you were asked to do?",
        low="Perfect",
        high="Failure",
    ),
    TlxSubscale("effort", "Effort", "How hard did you have to work to accomplish your level of performance?"),
    TlxSubscale(
        "frustration", "Frustration", "How insecure, discouraged, irritated, stressed, and annoyed were you?"
    ),
)
TLX_IDS: Final = tuple(s.id for s in TLX_SUBSCALES)
TLX_PAIRS: Final = tuple(itertools.combinations(TLX_IDS, 2))  # the 15 comparisons, fixed order
TLX_MIN: Final = 0
TLX_MAX: Final = 100
TLX_STEP: Final = 5  # the paper form's 21 tick marks; any integer in range is accepted


def tlx_weights(choices: Mapping[tuple[str, str], str]) -> dict[str, int]:
    """Weights from the 15 comparisons: ``{pair: chosen}`` with every pair of TLX_PAIRS once."""
    _check_pairs(choices)
    weights = dict.fromkeys(TLX_IDS, 0)
    for chosen in choices.values():
        weights[chosen] += 1
    return weights


def weighted_tlx(ratings: Mapping[str, float], weights: Mapping[str, int]) -> float:
    """Hart & Staveland's overall workload: sum(weight * rating) / 15, in [0, 100]."""
    _check_ratings(ratings)
    if set(weights) != set(TLX_IDS) or sum(weights.values()) != len(TLX_PAIRS):
        raise QuestionnaireError(f"weights must cover {', '.join(TLX_IDS)} and sum to {len(TLX_PAIRS)}")
    return sum(weights[k] * float(ratings[k]) for k in TLX_IDS) / len(TLX_PAIRS)


def raw_tlx(ratings: Mapping[str, float]) -> float:
    """The raw TLX: the mean of the six ratings."""
    _check_ratings(ratings)
    return sum(float(ratings[k]) for k in TLX_IDS) / len(TLX_IDS)


def _check_ratings(ratings: Mapping[str, float]) -> None:
    missing = [k for k in TLX_IDS if k not in ratings]
    extra = [k for k in ratings if k not in TLX_IDS]
    if missing or extra:
        raise QuestionnaireError(
            f"TLX ratings need exactly {', '.join(TLX_IDS)}; missing {missing}, unknown {extra}"
        )
    for key in TLX_IDS:
        value = ratings[key]
        if isinstance(value, bool) or not isinstance(value, int | float) or not TLX_MIN <= value <= TLX_MAX:
            raise QuestionnaireError(
                f"TLX rating {key} must be a number in {TLX_MIN}..{TLX_MAX}, got {value!r}"
            )


def _check_pairs(choices: Mapping[tuple[str, str], str]) -> None:
    wanted = {frozenset(p) for p in TLX_PAIRS}
    given = [frozenset(p) for p in choices]
    if len(given) != len(TLX_PAIRS) or set(given) != wanted:
        raise QuestionnaireError(
            f"the TLX needs each of the {len(TLX_PAIRS)} pairs of {', '.join(TLX_IDS)} compared exactly once"
        )
    for pair, chosen in choices.items():
        if chosen not in pair:
            raise QuestionnaireError(
                f"comparison {pair[0]} vs {pair[1]}: chose {chosen!r}, not one of the two"
            )


# ----------------------------------------------------------------------------- Likert and own items


@dataclass(frozen=True)
class LikertItem:
    id: str
    text: str
    reverse: bool = False


@dataclass(frozen=True)
class LikertScale:
    id: str
    name: str
    items: tuple[LikertItem, ...]
    min: int = 1
    max: int = 7
    low_anchor: str = "Strongly disagree"
    high_anchor: str = "Strongly agree"


def _scale(scale_id: str, name: str, texts: Sequence[tuple[str, bool]]) -> LikertScale:
    items = tuple(LikertItem(f"{scale_id}_{i + 1}", text, rev) for i, (text, rev) in enumerate(texts))
    return LikertScale(scale_id, name, items)


PAPER_LIKERT_SCALES: Final = (
    _scale(
        "knew_when",
        "I knew when the robot needed to be corrected",
        (
            ("I knew when the robot needed to be corrected.", False),
            ("I could tell when the robot was about to make a mistake.", False),
            ("I was often unsure whether I should step in.", True),
        ),
    ),
    _scale(
        "willing",
        "I was willing to intervene",
        (
            ("I was willing to intervene when the robot needed help.", False),
            ("I felt comfortable taking over from the robot.", False),
            ("I hesitated to intervene even when the robot needed it.", True),
        ),
    ),
    _scale(
        "helped",
        "The robot helped me provide corrections",
        (
            ("The robot helped me provide corrections.", False),
            ("The robot's own motion made my corrections easier.", False),
            ("The robot worked against me while I was correcting it.", True),
        ),
    ),
    _scale(
        "smoothness",
        "Perceived smoothness",
        (
            ("The robot moved smoothly while I was correcting it.", False),
            ("Handing control back and forth felt seamless.", False),
            ("The robot's motion was jerky when I intervened or let go.", True),
        ),
    ),
)
LIKERT_FROM_ID: Final = {s.id: s for s in PAPER_LIKERT_SCALES}


@dataclass(frozen=True)
class StudyItem:
    """A study's own item: an integer answer in ``min..max``."""

    id: str
    text: str
    min: int = 1
    max: int = 7
    low_anchor: str = ""
    high_anchor: str = ""
    reverse: bool = False

    def __post_init__(self) -> None:
        if not self.id or not self.id.replace("_", "").isalnum():
            raise QuestionnaireError(f"item id {self.id!r}: use letters, digits and _")
        if not self.min < self.max:
            raise QuestionnaireError(f"item {self.id}: min {self.min} must be below max {self.max}")


def reverse_coded(value: int, low: int, high: int) -> int:
    """The reverse-coded value of an answer on ``low..high``."""
    return low + high - value


@dataclass(frozen=True)
class Questionnaire:
    """What is asked after each trial set."""

    tlx: bool = True
    likert_scales: tuple[str, ...] = tuple(LIKERT_FROM_ID)
    items: tuple[StudyItem, ...] = ()

    def __post_init__(self) -> None:
        unknown = [s for s in self.likert_scales if s not in LIKERT_FROM_ID]
        if unknown:
            raise QuestionnaireError(f"unknown Likert scales {unknown}; valid: {', '.join(LIKERT_FROM_ID)}")
        if len(set(self.likert_scales)) != len(self.likert_scales):
            raise QuestionnaireError("a Likert scale is listed twice")
        ids = [i.id for i in self.items]
        taken = {item.id for s in self.scales for item in s.items}
        if len(set(ids)) != len(ids) or taken & set(ids):
            raise QuestionnaireError("item ids must be unique and differ from the Likert items' ids")

    @property
    def scales(self) -> tuple[LikertScale, ...]:
        return tuple(LIKERT_FROM_ID[s] for s in self.likert_scales)

    def spec(self) -> dict[str, Any]:
        """The JSON definition the participant page renders (docs/user-study.md)."""
        return {
            "tlx": None
            if not self.tlx
            else {
                "subscales": [vars_of(s) for s in TLX_SUBSCALES],
                "min": TLX_MIN,
                "max": TLX_MAX,
                "step": TLX_STEP,
                "pairs": [list(p) for p in TLX_PAIRS],
            },
            "likert": [
                {
                    **{k: v for k, v in vars_of(s).items() if k != "items"},
                    "items": [vars_of(i) for i in s.items],
                }
                for s in self.scales
            ],
            "items": [vars_of(i) for i in self.items],
        }


def vars_of(obj: object) -> dict[str, Any]:
    return dict(vars(obj))


@dataclass(frozen=True)
class AnswerRow:
    """One answered item (one row of answers.csv)."""

    questionnaire: str  # tlx_rating | tlx_pairwise | likert | item
    scale: str
    item: str
    value: str
    reverse: bool = False


@dataclass(frozen=True)
class ScoredAnswers:
    rows: tuple[AnswerRow, ...]
    scores: dict[str, float] = field(default_factory=dict)  # measure -> value (scores.csv)


def score_answers(  # noqa: PLR0912 - one check per rule, each with its own message
    questionnaire: Questionnaire, answers: Mapping[str, Any]
) -> ScoredAnswers:
    """Validate a ``QuestionnaireAnswers`` body and score it; :class:`QuestionnaireError` if wrong."""
    rows: list[AnswerRow] = []
    scores: dict[str, float] = {}
    unknown = set(answers) - {"tlx", "likert", "items"}
    if unknown:
        raise QuestionnaireError(f"unknown answer sections {sorted(unknown)}; valid: tlx, likert, items")
    if questionnaire.tlx:
        tlx = answers.get("tlx")
        if not isinstance(tlx, Mapping):
            raise QuestionnaireError("tlx: give {'ratings': {...}, 'pairwise': [...]}")
        ratings = tlx.get("ratings")
        if not isinstance(ratings, Mapping):
            raise QuestionnaireError("tlx.ratings: a map of the six subscales to 0..100")
        choices = _pairwise(tlx.get("pairwise"))
        weights = tlx_weights(choices)
        scores["tlx_weighted"] = weighted_tlx(ratings, weights)
        scores["tlx_raw"] = raw_tlx(ratings)
        for key in TLX_IDS:
            scores[f"tlx_weight:{key}"] = float(weights[key])
            rows.append(AnswerRow("tlx_rating", "tlx", key, _number_text(ratings[key])))
        for (a, b), chosen in choices.items():
            rows.append(AnswerRow("tlx_pairwise", "tlx", f"{a}|{b}", chosen))
    elif answers.get("tlx") is not None:
        raise QuestionnaireError("this study's questionnaire has no TLX")
    likert = answers.get("likert") or {}
    if not isinstance(likert, Mapping):
        raise QuestionnaireError("likert: a map of item id to an integer")
    expected = {item.id for s in questionnaire.scales for item in s.items}
    extra = sorted(set(likert) - expected)
    if extra:
        raise QuestionnaireError(f"likert: unknown items {extra}")
    for scale in questionnaire.scales:
        coded = []
        for item in scale.items:
            value = _integer(likert.get(item.id), f"likert.{item.id}", scale.min, scale.max)
            rows.append(AnswerRow("likert", scale.id, item.id, str(value), item.reverse))
            coded.append(reverse_coded(value, scale.min, scale.max) if item.reverse else value)
        scores[f"likert:{scale.id}"] = sum(coded) / len(coded)
    own = answers.get("items") or {}
    if not isinstance(own, Mapping):
        raise QuestionnaireError("items: a map of item id to an integer")
    extra = sorted(set(own) - {i.id for i in questionnaire.items})
    if extra:
        raise QuestionnaireError(f"items: unknown items {extra}")
    for study_item in questionnaire.items:
        value = _integer(own.get(study_item.id), f"items.{study_item.id}", study_item.min, study_item.max)
        rows.append(AnswerRow("item", "items", study_item.id, str(value), study_item.reverse))
        coded_value = reverse_coded(value, study_item.min, study_item.max) if study_item.reverse else value
        scores[f"item:{study_item.id}"] = float(coded_value)
    return ScoredAnswers(tuple(rows), scores)


def _pairwise(value: object) -> dict[tuple[str, str], str]:
    if not isinstance(value, list):
        raise QuestionnaireError("tlx.pairwise: a list of {'pair': [a, b], 'chosen': a}")
    choices: dict[tuple[str, str], str] = {}
    for index, entry in enumerate(value):
        pair = entry.get("pair") if isinstance(entry, Mapping) else None
        chosen = entry.get("chosen") if isinstance(entry, Mapping) else None
        if not (isinstance(pair, list) and len(pair) == 2 and all(isinstance(p, str) for p in pair)):
            raise QuestionnaireError(f"tlx.pairwise[{index}]: 'pair' must be two subscale ids")
        if not isinstance(chosen, str):
            raise QuestionnaireError(f"tlx.pairwise[{index}]: 'chosen' must be a subscale id")
        canonical = next((p for p in TLX_PAIRS if set(p) == set(pair)), None)
        if canonical is None or pair[0] == pair[1]:
            raise QuestionnaireError(f"tlx.pairwise[{index}]: {pair} is not a pair of {', '.join(TLX_IDS)}")
        if canonical in choices:
            raise QuestionnaireError(
                f"tlx.pairwise[{index}]: {canonical[0]} vs {canonical[1]} compared twice"
            )
        choices[canonical] = chosen
    return choices


def _integer(value: object, where: str, low: int, high: int) -> int:
    if isinstance(value, bool) or not isinstance(value, int) or not low <= value <= high:
        raise QuestionnaireError(f"{where} must be an integer in {low}..{high}, got {value!r}")
    return value


def _number_text(value: object) -> str:
    number = float(value)  # type: ignore[arg-type]
    return str(int(number)) if number.is_integer() else repr(number)


__all__ = [
    "LIKERT_FROM_ID",
    "PAPER_LIKERT_SCALES",
    "TLX_IDS",
    "TLX_PAIRS",
    "TLX_SUBSCALES",
    "AnswerRow",
    "LikertItem",
    "LikertScale",
    "Questionnaire",
    "QuestionnaireError",
    "ScoredAnswers",
    "StudyItem",
    "TlxSubscale",
    "raw_tlx",
    "reverse_coded",
    "score_answers",
    "tlx_weights",
    "weighted_tlx",
]
