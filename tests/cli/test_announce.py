"""What ``blendagger serve``/``up`` prints once the station runs: the local staff token and an
operator link for a local run; never a token that a deployment supplied (logs travel further)."""

from __future__ import annotations

from pathlib import Path
from types import SimpleNamespace
from typing import Any

import pytest

from server.cli.commands import _announce
from server.lab.auth import load_or_create_staff_token

SUPPLIED = "supplied-token-0123456789abcdefghijklmnop"


class _Auth:
    def __init__(self) -> None:
        self.minted = 0

    def create_operator_session(self, station: str, ttl_s: float, label: str) -> Any:
        self.minted += 1
        return SimpleNamespace(link=f"/?token=minted-{station}")


def _printed(settings: Any, capsys: pytest.CaptureFixture[str]) -> tuple[str, _Auth]:
    auth = _Auth()
    app = SimpleNamespace(state=SimpleNamespace(ready=True, auth=auth, scene_view=None))
    _announce(app, settings, "station-1")
    return capsys.readouterr().out, auth


def test_a_local_run_prints_its_token_and_an_operator_link(tmp_path: Path, capsys: Any) -> None:
    token = load_or_create_staff_token(tmp_path, environ={})
    settings = SimpleNamespace(host="127.0.0.1", port=8080, var_dir=tmp_path, staff_token=token)
    out, auth = _printed(settings, capsys)
    assert token in out and "/?token=minted-station-1" in out and auth.minted == 1


@pytest.mark.parametrize("with_stale_local_file", [False, True])
def test_a_supplied_token_is_never_printed(tmp_path: Path, capsys: Any, with_stale_local_file: bool) -> None:
    if with_stale_local_file:  # an earlier local run left its own token behind
        load_or_create_staff_token(tmp_path, environ={})
    settings = SimpleNamespace(host="0.0.0.0", port=8080, var_dir=tmp_path, staff_token=SUPPLIED)
    out, auth = _printed(settings, capsys)
    assert SUPPLIED not in out and "not echoed" in out
    assert auth.minted == 0 and "POST http://0.0.0.0:8080/api/sessions" in out
