"""The station in a trial set's mode and policy: what ``server.lab.study.runner`` does between
sets and before each trial, so a participant never has to know which method runs.

The mode is set every time (cheap, idempotent); the policy's checkpoint is hot-loaded through a
:class:`PolicyLoader` (``server.lab.worker_loader.WorkerCheckpointLoader``) only when it differs
from the one this switch served last. A policy without a checkpoint (``checkpoint_id`` None)
leaves whatever the station runs.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any, Protocol

from server.lab.checkpoint_roots import confine_checkpoint_path
from server.lab.db import Checkpoint, Conflict, Database, fetch
from server.lab.study.design import StudyDesign


class PolicyLoader(Protocol):
    """Serves a checkpoint on the station's policy (``server.lab.worker_loader.WorkerCheckpointLoader``)."""

    def load(self, checkpoint_path: str) -> str: ...


class SetSwitch:
    def __init__(
        self,
        db: Database,
        station: Any,
        policy_loader: PolicyLoader | None,
        checkpoint_roots: tuple[Path, ...] = (),
    ) -> None:
        self.db = db
        self.station = station
        self.policy_loader = policy_loader
        self.checkpoint_roots = checkpoint_roots
        self.served_checkpoint: int | None = None

    def prepare(self, method: str, policy_label: str, design_json: dict[str, Any]) -> None:
        """The set's mode and policy on the station (the policy only when it changes)."""
        self.station.set_mode(method)
        self.station.set_training_target("blended")
        checkpoint_id = StudyDesign.from_json(design_json).policy(policy_label).checkpoint_id
        if checkpoint_id is None or checkpoint_id == self.served_checkpoint:
            return
        if self.policy_loader is None:
            raise Conflict(
                f"policy {policy_label!r} needs checkpoint {checkpoint_id} but no policy loader is configured"
            )
        with self.db.session() as session:
            path = fetch(session, Checkpoint, checkpoint_id, "checkpoint").path
        self.policy_loader.load(str(confine_checkpoint_path(path, self.checkpoint_roots)))
        self.served_checkpoint = checkpoint_id
