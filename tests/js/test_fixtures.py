"""The committed JavaScript fixtures must equal what the Python protocol produces now."""

from __future__ import annotations

from tests.js.make_fixtures import FIXTURE_DIR, build_fixtures


def test_committed_fixtures_match_the_python_protocol() -> None:
    for name, text in build_fixtures().items():
        path = FIXTURE_DIR / name
        assert path.exists(), f"{path} is missing: run python tests/js/make_fixtures.py"
        assert path.read_text() == text, f"{path} is stale: run python tests/js/make_fixtures.py"
