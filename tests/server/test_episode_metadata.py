"""The one definition of the episode metadata keys: canonical keys, legacy aliases (with the lab's
0-based round index translated), None left out, and the method name of a mode and target."""

from __future__ import annotations

from server.core import episode_metadata as meta


def test_canonical_keys_win_over_legacy_aliases() -> None:
    data = {meta.ROUND: 3, "round_index": 0, meta.PARTICIPANT: "P01", meta.OPERATOR: "link label"}
    assert meta.read_int(data, meta.ROUND) == 3
    assert meta.read_str(data, meta.PARTICIPANT) == "P01"


def test_legacy_lab_keys_are_translated() -> None:
    legacy = {"round_index": 0, "operator": "P02", "lineage_id": 7, "lineage_training_target": "human"}
    assert meta.read_int(legacy, meta.ROUND) == 1  # the lab's round index 0 collects round 1's data
    assert meta.read_str(legacy, meta.PARTICIPANT) == "P02"
    assert meta.read_str(legacy, meta.LINEAGE) == "7"
    assert meta.read_str(legacy, meta.TRAINING_TARGET) == "human"


def test_values_of_the_wrong_kind_read_as_none() -> None:
    data = {meta.ROUND: "two", meta.TRIAL: True, meta.STUDY_SET: "4", meta.PARTICIPANT: ""}
    assert meta.read_int(data, meta.ROUND) is None
    assert meta.read_int(data, meta.TRIAL) is None  # a bool is not an index
    assert meta.read_int(data, meta.STUDY_SET) == 4
    assert meta.read_str(data, meta.PARTICIPANT) is None
    assert meta.read_int({}, meta.ROUND) is None


def test_provenance_writes_canonical_keys_and_drops_none() -> None:
    written = meta.provenance(
        round_index=2,
        lineage=5,
        participant="P03",
        study_set=None,
        more={meta.CHECKPOINT_ID: 9},
        policy="base",
    )
    assert written == {
        meta.ROUND: 2,
        meta.LINEAGE: "5",
        meta.PARTICIPANT: "P03",
        meta.CHECKPOINT_ID: 9,
        "policy": "base",
    }
    assert meta.read_int(written, meta.ROUND) == 2


def test_method_name() -> None:
    assert meta.method_name("hg_dagger", "blended") == "hg_dagger"
    assert meta.method_name("blendagger", "human") == "human_action_targets"
    assert meta.method_name("fixed_alpha", "human") == "fixed_alpha+human_action_targets"
    assert meta.method_name("blendagger", None) == "blendagger"
