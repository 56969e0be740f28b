"""The ``smoke`` profile end to end, through the real pieces: scripted demos, the cpu-small
diffusion policy, the server's control loop and recorder with the simulated operator, IWR
fine-tuning, parallel autonomous evaluation, the analysis and the database. Asserts the
pipeline's invariants rather than any success rate (tiny training cannot be expected to work).
"""

from __future__ import annotations

import json
from pathlib import Path

import pytest

from server.core.episode_format import EpisodeSource
from server.core.episode_reader import iter_episodes
from server.experiment.config import SeedPlan, profile
from server.experiment.runner import ExperimentRunner, Ledger, Paths

pytestmark = pytest.mark.slow


def _checkpoint_params(path: Path) -> dict[str, object]:

    from policy_worker.checkpoint import load_checkpoint

    model = load_checkpoint(path).model
    return {name: p.detach().clone() for name, p in model.encoder.named_parameters()}


def test_each_round_only_grows_its_own_lineage(smoke_run):
    out, ledger = smoke_run
    config = profile("smoke", "lift", ("blendagger", "hg_dagger"))
    paths = Paths(out)
    for method in config.methods:
        for r in range(1, config.rounds + 1):
            step = ledger.steps[f"{method.name}/round_{r}/seed_0/fine_tune"]["result"]
            expected = [str(paths.demos)] + [str(paths.episodes(method, k)) for k in range(1, r + 1)]
            assert step["data_dirs"] == expected
        for episode in iter_episodes(out / "methods" / method.name):
            assert episode.header.metadata["method"] == method.name
            if episode.header.source is EpisodeSource.COLLECTION:
                assert episode.header.mode == method.mode


def test_fine_tuning_starts_from_the_base_checkpoint_and_keeps_the_encoder(smoke_run):
    out, ledger = smoke_run
    base_id = ledger.steps["base/train"]["result"]["checkpoint_id"]
    base = _checkpoint_params(Paths(out).base_checkpoint)
    for key, step in ledger.steps.items():
        if key.endswith("/fine_tune"):
            assert step["result"]["base_checkpoint_id"] == base_id
            tuned = _checkpoint_params(Path(step["result"]["checkpoint"]))
            assert tuned.keys() == base.keys() and base
            for name, value in base.items():
                assert bool((tuned[name] == value).all()), f"encoder parameter {name} changed"


def test_evaluation_seeds_are_disjoint_from_collection_and_demo_seeds(smoke_run):
    out, _ledger = smoke_run
    seeds: dict[EpisodeSource, set[int]] = {s: set() for s in EpisodeSource}
    for episode in iter_episodes(out):
        assert episode.header.seed is not None
        seeds[episode.header.source].add(episode.header.seed)
    assert seeds[EpisodeSource.EVALUATION] and seeds[EpisodeSource.COLLECTION] and seeds[EpisodeSource.DEMO]
    assert not seeds[EpisodeSource.EVALUATION] & seeds[EpisodeSource.COLLECTION]
    assert not seeds[EpisodeSource.EVALUATION] & seeds[EpisodeSource.DEMO]
    assert seeds[EpisodeSource.EVALUATION] == set(SeedPlan().evaluation_seeds(2))


def test_collection_went_through_the_arbitration_and_was_recorded(smoke_run):
    out, _ledger = smoke_run
    collection = [e for e in iter_episodes(out / "methods") if e.header.source is EpisodeSource.COLLECTION]
    assert len(collection) == 2 * 2  # two methods, two episodes
    assert all(e.footer is not None and e.n_ticks > 0 for e in collection)
    assert all(e.columns["policy_available"].all() for e in collection)
    # The simulated operator streams every tick (zeros while hands are off), as a browser does:
    # in every episode, not only a round's first (a stale-seq bug once silenced the rest).
    assert all(e.columns["human_present"].all() for e in collection)


def test_report_results_and_database(smoke_run):
    out, ledger = smoke_run
    report = Path(ledger.steps["report"]["result"])
    assert report.exists() and "Bayes" in report.read_text()
    # every checkpoint's losses.csv is plotted: the base policy and each method's fine-tunes
    assert "## Training loss" in report.read_text() and "| base |" in report.read_text()
    assert (report.parent / "training_loss.png").stat().st_size > 1000
    results = json.loads((report.parent / "results.json").read_text())
    assert results
    from sqlalchemy import func, select

    from server.lab.db import Database, EpisodeRow, Lineage, Round

    database = Database(f"sqlite:///{out / 'experiment.db'}")
    with database.session() as session:
        assert session.scalar(select(func.count()).select_from(Lineage)) == 2
        assert session.scalar(select(func.count()).select_from(Round)) == 2
        assert session.scalar(select(func.count()).select_from(EpisodeRow)) > 0
    database.dispose()


def test_resume_skips_finished_steps(smoke_run, capsys):
    out, ledger = smoke_run
    before = dict(ledger.steps)
    config = profile("smoke", "lift", ("blendagger", "hg_dagger"))
    messages: list[str] = []
    ExperimentRunner(config, out, progress=messages.append).run()
    assert not any("fine_tune ..." in m or "collect ..." in m for m in messages)
    assert Ledger.open(out / "ledger.json").steps.keys() >= before.keys()
