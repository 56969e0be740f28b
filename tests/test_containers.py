"""The container files in docker/ agree with the tree and with the CLIs they call.

These run everywhere, without a container engine: every COPY source exists in the build context
and is not excluded by .dockerignore, every extra a Dockerfile installs exists in pyproject, the
entry-point scripts are valid sh and executable, the compose file references only services,
secrets and Dockerfiles that exist, every long-running service has a health check, and the
command lines that compose and the worker entry point build parse with the project's own
``serve`` and ``worker`` parsers. Where Debian's docker-compose is installed (``./dev test``
installs it as root) the compose file is also validated by it against the compose schema.
Building and running the images is ``docker/build-here.sh`` (podman; see docker/README.md).
"""

from __future__ import annotations

import fnmatch
import os
import re
import shlex
import shutil
import stat
import subprocess
import tomllib
from pathlib import Path

import pytest
import yaml

ROOT = Path(__file__).resolve().parents[1]
DOCKER = ROOT / "docker"
DOCKERFILES = sorted(DOCKER.glob("*.Dockerfile"))
COMPOSE = DOCKER / "compose.yaml"


def instructions(dockerfile: Path) -> list[tuple[str, str]]:
    """(INSTRUCTION, arguments) with continuation lines joined and comments dropped."""
    joined: list[str] = []
    pending = ""
    for raw in dockerfile.read_text(encoding="utf-8").splitlines():
        line = raw.strip()
        if not pending and (not line or line.startswith("#")):
            continue
        if line.startswith("#"):
            continue
        if line.endswith("\\"):
            pending += line[:-1] + " "
            continue
        joined.append(pending + line)
        pending = ""
    out = []
    for line in joined:
        word, _, rest = line.partition(" ")
        out.append((word.upper(), rest.strip()))
    return out


def dockerignore_patterns() -> list[str]:
    lines = (ROOT / ".dockerignore").read_text(encoding="utf-8").splitlines()
    return [line.strip() for line in lines if line.strip() and not line.startswith("#")]


def ignored(relative: str, patterns: list[str]) -> bool:
    for pattern in patterns:
        bare = pattern.lstrip("/")
        if fnmatch.fnmatch(relative, bare) or relative.startswith(bare.rstrip("/") + "/"):
            return True
        if bare.startswith("**/") and fnmatch.fnmatch(Path(relative).name, bare[3:]):
            return True
    return False


def test_there_are_server_and_worker_images() -> None:
    names = {path.name for path in DOCKERFILES}
    assert {"server.Dockerfile", "worker.Dockerfile", "worker-cuda.Dockerfile"} <= names


@pytest.mark.parametrize("dockerfile", DOCKERFILES, ids=lambda path: path.name)
def test_every_copy_source_is_in_the_build_context(dockerfile: Path) -> None:
    patterns = dockerignore_patterns()
    copies = [args for word, args in instructions(dockerfile) if word in ("COPY", "ADD")]
    assert copies, f"{dockerfile.name} copies nothing"
    for args in copies:
        parts = [part for part in shlex.split(args) if not part.startswith("--")]
        assert not any(part.startswith("--from") for part in shlex.split(args))
        for source in parts[:-1]:
            assert (ROOT / source).exists(), f"{dockerfile.name}: COPY {source}: not in the tree"
            assert not ignored(source, patterns), f"{dockerfile.name}: COPY {source} is .dockerignored"


@pytest.mark.parametrize("dockerfile", DOCKERFILES, ids=lambda path: path.name)
def test_every_installed_extra_exists(dockerfile: Path) -> None:
    extras = set(tomllib.loads((ROOT / "pyproject.toml").read_text())["project"]["optional-dependencies"])
    runs = " ".join(args for word, args in instructions(dockerfile) if word == "RUN")
    for group in re.findall(r'pip install "\.\[([^\]]+)\]"', runs):
        for extra in group.split(","):
            assert extra in extras, f"{dockerfile.name} installs unknown extra {extra!r}"


@pytest.mark.parametrize("dockerfile", DOCKERFILES, ids=lambda path: path.name)
def test_every_image_has_a_base_argument_and_an_unprivileged_user_or_health_check(dockerfile: Path) -> None:
    steps = instructions(dockerfile)
    words = [word for word, _ in steps]
    assert steps[0][0] == "ARG" and steps[0][1].startswith("BASE="), "BASE must be overridable"
    assert "FROM" in words
    if dockerfile.name != "postgres-local.Dockerfile":
        assert "HEALTHCHECK" in words
        user = [args for word, args in steps if word == "USER"]
        assert user and user[-1] not in ("root", "0")


def test_scripts_are_valid_and_executable() -> None:
    scripts = sorted(DOCKER.glob("*.sh"))
    assert scripts
    for script in scripts:
        assert script.stat().st_mode & stat.S_IXUSR, f"{script.name} is not executable"
        shebang = script.read_text(encoding="utf-8").splitlines()[0]
        shell = "bash" if "bash" in shebang else "sh"
        subprocess.run([shell, "-n", str(script)], check=True)


def load_compose() -> dict:
    return yaml.safe_load(COMPOSE.read_text(encoding="utf-8"))


def test_compose_references_resolve() -> None:
    compose = load_compose()
    services = compose["services"]
    assert {"server", "worker", "postgres"} <= set(services)
    secrets = set(compose["secrets"])
    volumes = set(compose["volumes"])
    for name, service in services.items():
        assert "healthcheck" in service, f"service {name} has no health check"
        for secret in service.get("secrets", []):
            assert secret in secrets, f"service {name}: unknown secret {secret}"
        for mount in service.get("volumes", []):
            source = mount.split(":", 1)[0]
            assert source in volumes, f"service {name}: unknown volume {source}"
        build = service.get("build")
        if build:
            assert (DOCKER / build["context"] / build["dockerfile"]).exists()
        for dependency in service.get("depends_on", {}):
            assert dependency in services
    # PostgreSQL keeps its data in a named volume; the staff token comes from a secret.
    assert any(m.startswith("pgdata:") for m in services["postgres"]["volumes"])
    assert services["server"]["environment"]["BLENDAGGER_STAFF_TOKEN_FILE"] == "/run/secrets/staff_token"


def test_make_secrets_writes_every_secret_file_once(tmp_path: Path) -> None:
    copy = tmp_path / "docker"
    copy.mkdir()
    shutil.copy(DOCKER / "make-secrets.sh", copy)
    subprocess.run(["sh", str(copy / "make-secrets.sh")], check=True, capture_output=True)
    compose = load_compose()
    first = {}
    for name, secret in compose["secrets"].items():
        path = copy / secret["file"]
        assert path.is_file() and path.read_text().strip(), f"make-secrets.sh did not write {name}"
        first[name] = path.read_text()
    subprocess.run(["sh", str(copy / "make-secrets.sh")], check=True, capture_output=True)
    assert {name: (copy / s["file"]).read_text() for name, s in compose["secrets"].items()} == first
    password = first["db_password"].strip()
    assert f":{password}@postgres:5432/blendagger" in first["db_url"]
    assert stat.S_IMODE((copy / "secrets").stat().st_mode) == 0o700


def test_the_server_command_parses_with_serve(tmp_path: Path) -> None:
    from server.cli.commands import ServeCommand  # noqa: F401 - the module the entry point runs
    from server.cli.serve_args import ServeCommand as Command
    from server.cli.serve_args import parse_station_command

    key = tmp_path / "worker_api_key"
    key.write_text("k" * 40)
    argv = [
        re.sub(r"\$\{[A-Z_]+:-([^}]*)\}", r"\1", arg).replace("/run/secrets/worker_api_key", str(key))
        for arg in load_compose()["services"]["server"]["command"]
    ]
    assert argv[0] == "serve"
    # The install is read-only to the container's user: everything written goes to the volume.
    assert "--var-dir=/var/blendagger" in argv and "--recorder-dir=/var/blendagger/episodes" in argv
    command = parse_station_command(Command, argv[1:], "blendagger serve")
    assert command.setup.worker.url == "ws://worker:8001"
    assert command.setup.server.host == "0.0.0.0"


def test_the_worker_entrypoint_builds_a_command_worker_accepts(tmp_path: Path) -> None:
    from policy_worker.worker_command import parse_worker

    bin_dir = tmp_path / "bin"
    bin_dir.mkdir()
    record = tmp_path / "argv"
    fake = bin_dir / "blendagger"
    fake.write_text(f'#!/bin/sh\nprintf "%s\\n" "$@" > {record}\n')
    fake.chmod(0o755)
    key = tmp_path / "key"
    key.write_text("k" * 40)
    env = {
        **os.environ,
        "PATH": f"{bin_dir}:{os.environ['PATH']}",
        "WORKER_CHECKPOINT": str(tmp_path / "checkpoint"),
        "WORKER_API_KEY_FILE": str(key),
        "WORKER_VAR_DIR": str(tmp_path),
    }
    subprocess.run(["sh", str(DOCKER / "worker-entrypoint.sh")], check=True, env=env)
    argv = record.read_text().splitlines()
    assert argv[0] == "worker"
    command = parse_worker(argv[1:])
    assert command.config.host == "0.0.0.0" and command.config.api_key_file == key


@pytest.mark.skipif(shutil.which("docker-compose") is None, reason="Debian's docker-compose not installed")
def test_compose_file_validates_with_docker_compose(tmp_path: Path) -> None:
    copy = tmp_path / "docker"
    shutil.copytree(DOCKER, copy)
    subprocess.run(["sh", str(copy / "make-secrets.sh")], check=True, capture_output=True)
    result = subprocess.run(
        ["docker-compose", "-f", str(copy / "compose.yaml"), "--profile", "cuda", "config", "-q"],
        capture_output=True,
        text=True,
        check=False,
    )
    assert result.returncode == 0, result.stderr
    # The validator is real: a misspelt key is refused.
    broken = (copy / "compose.yaml").read_text().replace("    healthcheck:\n", "    healthcheks:\n", 1)
    (copy / "broken.yaml").write_text(broken)
    refused = subprocess.run(
        ["docker-compose", "-f", str(copy / "broken.yaml"), "config", "-q"],
        capture_output=True,
        text=True,
        check=False,
    )
    assert refused.returncode != 0 and "healthcheks" in refused.stderr
