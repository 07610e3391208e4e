"""The docker files: docker/docker-compose.yml as Debian's `docker-compose config` (1.29) reads
it, docker/Dockerfile and .dockerignore.

No Docker engine runs here, so the image is not built; `docker-compose config` parses the
compose file, interpolates the variables and validates it against the compose schema, and the
tests check what it prints. `make setup` installs docker-compose (Makefile APT_PACKAGES).
"""

from __future__ import annotations

import fnmatch
import os
import re
import shutil
import subprocess
from pathlib import Path

import pytest
import yaml

REPO = Path(__file__).resolve().parents[1]
COMPOSE_FILE = REPO / "docker" / "docker-compose.yml"
DOCKERFILE = REPO / "docker" / "Dockerfile"
DOCKERIGNORE = REPO / ".dockerignore"

COMPOSE_TIMEOUT_S = 60.0
"""Upper bound for one `docker-compose config` call, seconds (a hang guard, not a timing test)."""

API_KEY = "test-api-key-0123456789abcdef"
REDIS_PASSWORD = "0123456789abcdef0123456789abcdef"
SECRETS = {"TROUPE_API_KEY": API_KEY, "TROUPE_REDIS_PASSWORD": REDIS_PASSWORD}
"""The required secrets (`${VAR:?...}` in the compose file) and the values the tests give."""

DEFAULT_WORKERS = 2
DEFAULT_HTTP_PORT = 8000
CONTAINER_PORT = 8000
REDIS_URL = f"redis://:{REDIS_PASSWORD}@redis:6379/0"

BUILD_INPUTS = (
    "Makefile",
    "pyproject.toml",
    "README.md",
    "api/__init__.py",
    "server/app.py",
    "worker/capture/driver.py",
    "worker/cli/main.py",
    "client/viewer/package.json",
    "client/viewer/package-lock.json",
    "client/viewer/index.html",
)
"""Files `make setup` and the running service need inside the image (not docker-ignored)."""

LOCAL_OUTPUTS = (".venv/bin/python", ".git/HEAD", "client/viewer/node_modules/three/package.json")
"""Local build outputs that must stay out of the build context."""


def _docker_compose() -> str:
    path = shutil.which("docker-compose")
    if path is None:
        pytest.fail("docker-compose not installed: run `make setup` (Makefile APT_PACKAGES)")
    return path


def _compose_config(**env: str) -> subprocess.CompletedProcess[str]:
    """`docker-compose -f docker/docker-compose.yml config` with only ``env`` set (plus PATH
    and HOME), so variables of the calling shell do not leak in."""
    clean = {k: os.environ[k] for k in ("PATH", "HOME") if k in os.environ}
    return subprocess.run(
        [_docker_compose(), "-f", str(COMPOSE_FILE), "config"],
        cwd=REPO,
        capture_output=True,
        text=True,
        timeout=COMPOSE_TIMEOUT_S,
        env={**clean, **env},
    )


def _parsed_config(**env: str) -> dict:
    result = _compose_config(**env)
    assert result.returncode == 0, result.stderr
    return yaml.safe_load(result.stdout)


@pytest.fixture(scope="module")
def config() -> dict:
    """The compose file as `docker-compose config` resolves it with the secrets set."""
    return _parsed_config(**SECRETS)


def test_compose_has_redis_api_worker_and_two_volumes(config: dict) -> None:
    assert set(config["services"]) == {"redis", "api", "worker"}
    assert set(config["volumes"]) == {"troupe-data", "redis-data"}


def test_redis_has_aof_a_healthcheck_a_password_and_no_published_port(config: dict) -> None:
    redis = config["services"]["redis"]
    assert redis["image"].split(":")[0] == "redis"
    command = " ".join(redis["command"])
    assert re.search(r"redis-server .*--appendonly yes", command), command
    assert "--requirepass" in command
    assert REDIS_PASSWORD not in command  # from the environment, not on the command line
    assert redis["environment"]["REDIS_PASSWORD"] == REDIS_PASSWORD
    assert "redis-cli ping" in " ".join(redis["healthcheck"]["test"])
    assert "ports" not in redis
    assert "redis-data:/data:rw" in redis["volumes"]


@pytest.mark.parametrize(("name", "command"), [("api", "serve"), ("worker", "worker")])
def test_api_and_worker_share_the_image_volume_and_redis(
    config: dict, name: str, command: str
) -> None:
    service = config["services"][name]
    assert service["command"] == [command]
    assert service["build"]["dockerfile"] == "docker/Dockerfile"
    assert Path(service["build"]["context"]) == REPO
    assert service["depends_on"]["redis"]["condition"] == "service_healthy"
    assert "troupe-data:/data:rw" in service["volumes"]
    assert service["environment"]["TROUPE_DATA_DIR"] == "/data"
    assert service["environment"]["REDIS_URL"] == REDIS_URL


def test_api_gets_the_key_listens_on_all_interfaces_and_is_health_checked(config: dict) -> None:
    api = config["services"]["api"]
    env = api["environment"]
    assert env["TROUPE_API_KEY"] == API_KEY
    assert env["TROUPE_ENVIRONMENT"] == "production"  # placeholder keys refused
    assert env["TROUPE_HOST"] == "0.0.0.0"
    assert int(env["TROUPE_PORT"]) == CONTAINER_PORT
    assert api["ports"] == [{"published": DEFAULT_HTTP_PORT, "target": CONTAINER_PORT}]
    assert "/healthz" in " ".join(api["healthcheck"]["test"])


def test_worker_replicas_default_and_override(config: dict) -> None:
    assert config["services"]["worker"]["deploy"]["replicas"] == DEFAULT_WORKERS
    scaled = _parsed_config(**SECRETS, TROUPE_WORKERS="5", TROUPE_HTTP_PORT="9000")
    assert scaled["services"]["worker"]["deploy"]["replicas"] == 5
    assert scaled["services"]["api"]["ports"][0]["published"] == 9000


@pytest.mark.parametrize("missing", sorted(SECRETS))
def test_compose_refuses_to_run_without_each_secret(missing: str) -> None:
    env = {k: v for k, v in SECRETS.items() if k != missing}
    result = _compose_config(**env)
    assert result.returncode != 0
    assert missing in result.stderr


def test_compose_file_writes_secrets_as_required_variables() -> None:
    text = COMPOSE_FILE.read_text()
    for name in SECRETS:
        assert f"${{{name}:?" in text, name
        assert f"${{{name}:-" not in text, f"{name} must not have a default"


def _dockerfile_instructions() -> list[tuple[str, str]]:
    """(INSTRUCTION, arguments) of docker/Dockerfile, continuation lines joined."""
    joined = re.sub(r"\\\n", " ", DOCKERFILE.read_text())
    out = []
    for line in joined.splitlines():
        line = line.strip()
        if line and not line.startswith("#"):
            word, _, rest = line.partition(" ")
            out.append((word.upper(), " ".join(rest.split())))
    return out


def test_dockerfile_installs_with_make_setup_and_runs_the_venv_troupe() -> None:
    instructions = _dockerfile_instructions()
    assert instructions[0][0] == "FROM"
    assert instructions[0][1].startswith(("debian:bookworm", "python:3.11"))
    runs = [args for word, args in instructions if word == "RUN"]
    assert any("apt-get install" in run and " make" in run for run in runs)
    assert any(run.startswith("make setup") for run in runs)
    assert not any("pip install" in run for run in runs)  # only through the Makefile
    entry = [args for word, args in instructions if word == "ENTRYPOINT"]
    assert entry == ['["/app/.venv/bin/troupe"]']
    workdir = [args for word, args in instructions if word == "WORKDIR"]
    assert workdir == ["/app"]
    users = [args for word, args in instructions if word == "USER"]
    assert users and users[-1] != "root"
    assert "\nsetup:" in (REPO / "Makefile").read_text()


def test_make_setup_installs_docker_compose() -> None:
    line = next(
        line for line in (REPO / "Makefile").read_text().splitlines()
        if line.startswith("APT_PACKAGES")
    )  # fmt: skip
    assert "docker-compose" in line.split()


def _ignored(path: str, patterns: list[str]) -> bool:
    """Whether ``path`` (repository-relative, '/'-separated) or a folder above it matches a
    .dockerignore pattern (Go filepath.Match syntax plus a leading '**/'; enough for ours,
    which use no '!' exceptions)."""
    parts = path.split("/")
    prefixes = ["/".join(parts[: i + 1]) for i in range(len(parts))]
    for pattern in patterns:
        assert not pattern.startswith("!"), "exceptions are not handled by this check"
        for prefix in prefixes:
            if fnmatch.fnmatchcase(prefix, pattern):
                return True
            if pattern.startswith("**/") and fnmatch.fnmatchcase(prefix, "*/" + pattern[3:]):
                return True
            if pattern.startswith("**/") and fnmatch.fnmatchcase(prefix, pattern[3:]):
                return True
    return False


def test_dockerignore_keeps_build_outputs_out_and_build_inputs_in() -> None:
    patterns = [
        line.strip()
        for line in DOCKERIGNORE.read_text().splitlines()
        if line.strip() and not line.lstrip().startswith("#")
    ]
    for path in BUILD_INPUTS:
        assert (REPO / path).is_file(), path
        assert not _ignored(path, patterns), f"{path} is docker-ignored"
    for path in LOCAL_OUTPUTS:
        assert _ignored(path, patterns), f"{path} is sent to the build"
