"""robomimic files without a simulator: the optional ``sim_state`` column, what the export writes for
episodes without one, and the clear errors for files the import cannot use. No robosuite needed."""

from __future__ import annotations

import json
from dataclasses import replace
from pathlib import Path

import h5py
import numpy as np
import pytest

from server.cli.main import main
from server.core.episode_columns import SIM_STATE_COLUMN
from server.core.episode_format import (
    EpisodeFooter,
    EpisodeFormatError,
    EpisodeSource,
    header_from_wire,
    header_to_wire,
)
from server.core.episode_metadata import SIM_ENV
from server.core.episode_reader import read_episode
from server.core.episode_writer import EpisodeWriter
from server.interop.robomimic_hdf5 import EpisodeLabels, RobomimicExportError, export_episodes
from server.interop.robomimic_import import ImportConfig, RobomimicImportError, import_robomimic
from tests.server.lab.standins import header, synthetic_tick, write_synthetic_episode

STATE_DIM = 5
SIM = {"env_name": "Lift", "env_version": "1.5.2", "env_kwargs": {"robots": ["Panda"], "control_freq": 30}}


def _sim_episode(path: Path, n: int = 6) -> Path:
    base = header(path.stem, EpisodeSource.DEMO, seed=1)
    sim_header = replace(
        base,
        sim_state_dim=STATE_DIM,
        sim_model_xml="<mujoco/>",
        metadata={**base.metadata, SIM_ENV: SIM},
    )
    writer = EpisodeWriter(path, sim_header)
    rng = np.random.default_rng(0)
    for i in range(n):
        writer.append(replace(synthetic_tick(i, rng, False), sim_state=np.full(STATE_DIM, float(i))))
        if i == 2:
            writer.flush()  # two blocks
    writer.close(EpisodeFooter(n, 1.0, reason="success", success=True))
    return path


def test_the_state_column_is_optional_and_checked(tmp_path: Path) -> None:
    episode = read_episode(_sim_episode(tmp_path / "sim.episode"))
    assert episode.header.sim_state_dim == STATE_DIM and episode.header.sim_model_xml == "<mujoco/>"
    np.testing.assert_array_equal(episode.columns[SIM_STATE_COLUMN][:, 0], np.arange(6.0))
    plain = read_episode(write_synthetic_episode(tmp_path / "plain.episode", 4, seed=2))
    assert SIM_STATE_COLUMN not in plain.columns and plain.header.sim_state_dim == 0
    wire = header_to_wire(plain.header)
    assert "sim_state_dim" not in wire and "sim_model_xml" not in wire  # written as before
    assert header_from_wire(wire) == plain.header
    rng = np.random.default_rng(0)
    with pytest.raises(EpisodeFormatError, match="declares none"):
        EpisodeWriter(tmp_path / "a.episode", plain.header).append(
            replace(synthetic_tick(0, rng, False), sim_state=np.zeros(3))
        )
    with pytest.raises(EpisodeFormatError, match=r"sim_state must be finite with shape \(5,\), got none"):
        EpisodeWriter(tmp_path / "b.episode", episode.header).append(synthetic_tick(0, rng, False))
    with pytest.raises(EpisodeFormatError, match="sim_state_dim must be in"):
        EpisodeWriter(tmp_path / "c.episode", replace(plain.header, sim_state_dim=-1))


def test_episodes_without_a_simulator_export_with_null_env_type(tmp_path: Path) -> None:
    plain = read_episode(write_synthetic_episode(tmp_path / "plain.episode", 4, seed=2))
    out = tmp_path / "plain.hdf5"
    export_episodes([(plain, EpisodeLabels())], out, {})
    with h5py.File(out) as file:
        env_args = json.loads(file["data"].attrs["env_args"])
        assert env_args["type"] is None and "states" not in file["data/demo_0"]
        assert "model_file" not in file["data/demo_0"].attrs
        assert [n.decode() for n in file["mask/train"][()]] == ["demo_0"] and len(file["mask/valid"]) == 0
    sim = read_episode(_sim_episode(tmp_path / "sim.episode"))
    with pytest.raises(RobomimicExportError, match="some episodes have a simulator"):
        export_episodes([(plain, EpisodeLabels()), (sim, EpisodeLabels())], tmp_path / "mixed.hdf5", {})
    other = replace(sim, header=replace(sim.header, metadata={SIM_ENV: {**SIM, "env_name": "Door"}}))
    with pytest.raises(RobomimicExportError, match="different environments"):
        export_episodes([(sim, EpisodeLabels()), (other, EpisodeLabels())], tmp_path / "two.hdf5", {})


def test_a_synthetic_file_imports_with_its_states(tmp_path: Path) -> None:
    sim = read_episode(_sim_episode(tmp_path / "sim.episode"))
    out = tmp_path / "sim.hdf5"
    export_episodes([(sim, EpisodeLabels())], out, {})
    keys = ("robot0_eef_pos", "object-state")
    [path] = import_robomimic(out, tmp_path / "back", ImportConfig(obs_keys=keys))
    back = read_episode(path)
    assert back.header.task == "lift" and back.header.control_rate_hz == 30.0  # from env_args
    np.testing.assert_array_equal(back.columns[SIM_STATE_COLUMN], sim.columns[SIM_STATE_COLUMN])
    np.testing.assert_array_equal(back.observation["object-state"], sim.observation["object-state"])
    assert back.footer is not None and back.footer.success is True


def _file(path: Path, n: int = 4, actions: tuple[int, ...] = (4, 7), env: bool = True) -> Path:
    with h5py.File(path, "w") as file:
        data = file.create_group("data")
        if env:
            data.attrs["env_args"] = json.dumps(
                {"env_name": "Lift", "type": 1, "env_kwargs": {"control_freq": 20}}
            )
        demo = data.create_group("demo_0")
        demo.attrs["num_samples"] = n
        demo.create_dataset("actions", data=np.zeros(actions))
        obs = demo.create_group("obs")
        obs.create_dataset("robot0_eef_pos", data=np.zeros((n, 3)))
        obs.create_dataset("object", data=np.zeros((n, 10)))
    return path


@pytest.mark.parametrize(
    ("make", "message"),
    [
        (lambda p: p.write_text("not hdf5") and p, "is not an HDF5 file"),
        (lambda p: h5py.File(p, "w").close() or p, "has no 'data' group: not a robomimic dataset"),
        (lambda p: _file(p, actions=(4, 5)), r"actions must be \(T >= 1, 7\), got \(4, 5\)"),
        (lambda p: _file(p, n=3), r"obs/robot0_eef_pos must be \(T=4, D\)"),
        (lambda p: _file(p, env=False), "no env_args.env_name to name the task: pass --task"),
    ],
)
def test_bad_files_get_one_clear_error(tmp_path: Path, make, message: str) -> None:  # type: ignore[no-untyped-def]
    path = make(tmp_path / "bad.hdf5")
    config = ImportConfig(obs_keys=("robot0_eef_pos", "object-state"))
    with pytest.raises(RobomimicImportError, match=message):
        import_robomimic(path, tmp_path / "out", config)
    assert not (tmp_path / "out").exists()  # nothing written


def test_missing_keys_masks_and_the_cli_errors(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    path = _file(tmp_path / "small.hdf5")
    with pytest.raises(
        RobomimicImportError,
        match=r"no observation 'robot0_eef_quat' .*; the file has object, robot0_eef_pos",
    ):
        import_robomimic(path, tmp_path / "out")  # the MuJoCo adapter's keys by default
    with pytest.raises(RobomimicImportError, match="no mask 'train'; masks: none"):
        import_robomimic(path, tmp_path / "out", ImportConfig(obs_keys=("object-state",), filter_key="train"))
    assert main(["import-robomimic", str(tmp_path / "nothing.hdf5"), "--out", str(tmp_path / "o")]) == 2
    assert capsys.readouterr().err.strip().endswith("nothing.hdf5: no such file")
    args = ["import-robomimic", str(path), "--out", str(tmp_path / "o"), "--obs-keys", "object-state"]
    assert main([*args, "--control-rate-hz", "15"]) == 0
    assert read_episode(next((tmp_path / "o").glob("*.episode"))).header.control_rate_hz == 15.0
    (tmp_path / "empty").mkdir()
    assert main(["export-robomimic", str(tmp_path / "empty"), "--out", str(tmp_path / "x.hdf5")]) == 2
    assert "no demo, collection episodes with ticks" in capsys.readouterr().err
