"""The one local ``smoke`` run of the session: the smoke tests read it, and the Ray test compares
its own run against it (one run of the profile fewer on a 2-core CI machine)."""

from __future__ import annotations

from pathlib import Path

import pytest

from server.experiment.config import profile
from server.experiment.runner import ExperimentRunner, Ledger

SMOKE_METHODS = ("blendagger", "hg_dagger")


@pytest.fixture(scope="session")
def smoke_run(tmp_path_factory: pytest.TempPathFactory) -> tuple[Path, Ledger]:
    out = tmp_path_factory.mktemp("smoke")
    config = profile("smoke", "lift", SMOKE_METHODS)
    db = f"sqlite:///{out / 'experiment.db'}"
    ExperimentRunner(config, out, database_url=db, command="pytest smoke").run()
    return out, Ledger.open(out / "ledger.json")
