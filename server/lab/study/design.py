"""A study's design, frozen and validated: what the staff's ``POST /api/studies`` describes.

Stored as JSON on the ``studies`` row (:meth:`StudyDesign.to_json` / :meth:`StudyDesign.from_json`).
Blinded labels: the methods get "Method A", "Method B", ... in an order permuted by the seed (the
same for every participant of a study), the policies "robot 1", "robot 2", ... in design order.
"""

from __future__ import annotations

import random
import string
from dataclasses import asdict, dataclass, field
from typing import Any, Final

from server.analysis.questionnaires import Questionnaire, StudyItem
from server.core.arbitration import MODE_FROM_NAME
from server.lab.study.schedule import TELEOP_MODE, PracticePlan, SetKind, TrialSetDesign

NOT_STUDY_METHODS: Final = frozenset({TELEOP_MODE, "autonomous"})
MAX_TRIAL_TIMEOUT_S: Final = 3600.0


@dataclass(frozen=True)
class PolicyChoice:
    """A policy of the study: a label and the lab checkpoint to serve (None: whatever runs now)."""

    label: str
    checkpoint_id: int | None = None


@dataclass(frozen=True)
class StudyDesign:
    task: str
    methods: tuple[str, ...]
    policies: tuple[PolicyChoice, ...]
    trials_per_set: int = 5
    practice: PracticePlan = field(default_factory=PracticePlan)
    questionnaire: Questionnaire = field(default_factory=Questionnaire)
    blinded: bool = True
    seed: int = 0
    trial_timeout_s: float = 60.0
    consent_text: str = "I agree to take part in this study."
    consent_version: str = "v1"

    def __post_init__(self) -> None:
        if not 1 <= len(self.methods) <= 4 or len(set(self.methods)) != len(self.methods):
            raise ValueError("methods: 1 to 4 distinct arbitration mode names")
        for method in self.methods:
            if method not in MODE_FROM_NAME or method in NOT_STUDY_METHODS:
                valid = ", ".join(sorted(set(MODE_FROM_NAME) - NOT_STUDY_METHODS))
                raise ValueError(f"methods: {method!r} is not a shared-control method; valid: {valid}")
        labels = [p.label for p in self.policies]
        if not 1 <= len(labels) <= 4 or len(set(labels)) != len(labels):
            raise ValueError("policies: 1 to 4 with distinct labels")
        if any("|" in label for label in labels):
            raise ValueError("policies: a label may not contain '|'")
        if not 1 <= self.trials_per_set <= 50:
            raise ValueError("trials_per_set must be in 1..50")
        if not 0 < self.trial_timeout_s <= MAX_TRIAL_TIMEOUT_S:
            raise ValueError(f"trial_timeout_s must be in (0, {MAX_TRIAL_TIMEOUT_S:.0f}]")

    @property
    def trial_sets(self) -> tuple[TrialSetDesign, ...]:
        return tuple(TrialSetDesign(m, p.label) for m in self.methods for p in self.policies)

    def policy(self, label: str) -> PolicyChoice:
        return next(p for p in self.policies if p.label == label)

    def method_labels(self) -> dict[str, str]:
        """Blinded method names: a seeded permutation, the same for the whole study."""
        order = list(self.methods)
        random.Random(self.seed + 1).shuffle(order)
        return {m: f"Method {string.ascii_uppercase[i]}" for i, m in enumerate(order)}

    def label(self, kind: SetKind, method: str, policy: str, *, blinded: bool | None = None) -> str:
        """What the participant sees for a set."""
        hide = self.blinded if blinded is None else blinded
        if kind is SetKind.PRACTICE_DEVICE:
            return "Device practice"
        if kind is SetKind.PRACTICE_TELEOP:
            return "Full teleoperation"
        if not hide:
            return method if kind is SetKind.PRACTICE_METHOD else f"{method}, {policy}"
        name = self.method_labels()[method]
        if kind is SetKind.PRACTICE_METHOD:
            return name
        robot = [p.label for p in self.policies].index(policy) + 1
        return f"{name}, robot {robot}"

    def to_json(self) -> dict[str, Any]:
        value = asdict(self)
        value["methods"] = list(self.methods)
        value["questionnaire"]["likert_scales"] = list(self.questionnaire.likert_scales)
        return value

    @classmethod
    def from_json(cls, value: dict[str, Any]) -> StudyDesign:
        q = value["questionnaire"]
        return cls(
            task=value["task"],
            methods=tuple(value["methods"]),
            policies=tuple(PolicyChoice(**p) for p in value["policies"]),
            trials_per_set=value["trials_per_set"],
            practice=PracticePlan(**value["practice"]),
            questionnaire=Questionnaire(
                tlx=q["tlx"],
                likert_scales=tuple(q["likert_scales"]),
                items=tuple(StudyItem(**i) for i in q["items"]),
            ),
            blinded=value["blinded"],
            seed=value["seed"],
            trial_timeout_s=value["trial_timeout_s"],
            consent_text=value["consent_text"],
            consent_version=value["consent_version"],
        )
