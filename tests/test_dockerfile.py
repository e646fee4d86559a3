"""What can be checked of the Dockerfile without a Docker engine (the image itself is built by CI elsewhere).

Static checks read the Dockerfile; the slow test runs its install command in a fresh virtualenv and starts
its CMD, which must answer /healthz.
"""

from __future__ import annotations

import os
import re
import shlex
import shutil
import socket
import subprocess
import time
import tomllib
import venv
from pathlib import Path

import httpx
import pytest

from tests.conftest import ROOT

DOCKERFILE = (ROOT / "Dockerfile").read_text()


def instructions() -> list[tuple[str, str]]:
    """(INSTRUCTION, arguments) pairs, continuation lines joined, comments dropped."""
    joined = re.sub(r"\\\n", " ", DOCKERFILE)
    out = []
    for line in joined.splitlines():
        line = line.strip()
        if line and not line.startswith("#"):
            word, _, rest = line.partition(" ")
            out.append((word.upper(), rest.strip()))
    return out


def one(name: str) -> str:
    found = [args for word, args in instructions() if word == name]
    assert len(found) == 1, f"expected one {name}, found {found}"
    return found[0]


def test_base_image_is_slim_python_with_exact_version() -> None:
    assert re.fullmatch(r"python:3\.11\.\d+-slim(-\w+)?(@sha256:[0-9a-f]{64})?", one("FROM"))


def test_dependencies_install_in_a_layer_before_the_source() -> None:
    steps = [(w, a) for w, a in instructions() if w in ("COPY", "RUN")]
    first_install = next(i for i, (w, a) in enumerate(steps) if w == "RUN" and "pip install" in a)
    copies_before = [a for w, a in steps[:first_install] if w == "COPY"]
    assert copies_before and all("planner" not in c and "service" not in c for c in copies_before)
    assert any("pyproject.toml" in c for c in copies_before)


def test_no_dev_tools_non_root_port_volume_healthcheck_and_cmd() -> None:
    commands = "\n".join(f"{word} {args}" for word, args in instructions())
    extras = [group.split(",") for group in re.findall(r"\.\[([\w,]+)\]", commands)]
    assert extras and not any("dev" in group or "bench" in group for group in extras)
    assert "bench" not in commands and "COPY tests" not in commands and "pytest" not in commands
    user = one("USER")
    assert user not in ("root", "0")
    assert one("EXPOSE") == "8000"
    assert "/data" in one("VOLUME")
    assert "/healthz" in one("HEALTHCHECK")
    assert shlex.split(one("CMD").strip("[]").replace(",", " ")) == ["catplan", "serve", "--host", "0.0.0.0"]


def application_copies() -> list[str]:
    """The directories the Dockerfile copies into /app after its dependency layer."""
    return [
        args.split()[0]
        for word, args in instructions()
        if word == "COPY" and (ROOT / args.split()[0]).is_dir()
    ]


def test_the_image_copies_every_installed_package() -> None:
    """Each package pyproject.toml installs (``packages.find`` ``include``) is copied into the image."""
    include = tomllib.loads((ROOT / "pyproject.toml").read_text())["tool"]["setuptools"]["packages"]["find"]
    packages = {pattern.rstrip("*") for pattern in include["include"]}
    assert packages <= set(application_copies()), packages - set(application_copies())


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


@pytest.mark.slow
def test_install_command_works_in_a_fresh_venv_and_cmd_answers_healthz(tmp_path: Path) -> None:
    """Runs the Dockerfile's two pip installs in a fresh venv, then its CMD (on a free port)."""
    env_dir = tmp_path / "venv"
    venv.EnvBuilder(with_pip=True).create(env_dir)
    pip = env_dir / "bin" / "pip"
    app = tmp_path / "app"
    app.mkdir()
    for name in ("pyproject.toml", "README.md"):
        shutil.copy(ROOT / name, app / name)
    for name in application_copies():
        shutil.copytree(ROOT / name, app / name, symlinks=True, ignore=shutil.ignore_patterns("__pycache__"))
    run_steps = [a for w, a in instructions() if w == "RUN" and "pip install" in a]
    assert len(run_steps) == 2, "expected a dependency layer and an application install"
    for step in run_steps:  # exactly the image's commands, with the venv's pip
        command = re.sub(r"\bpip\b", str(pip), step)
        done = subprocess.run(command, shell=True, cwd=app, capture_output=True, text=True, timeout=900)
        assert done.returncode == 0, done.stderr[-2000:]
    port = free_port()
    cmd = shlex.split(one("CMD").strip("[]").replace(",", " "))
    assert cmd[0] == "catplan"
    env = {**os.environ, "CATPLAN_DATA_DIR": str(tmp_path / "data")}
    env.pop("DATABASE_URL", None)
    server = subprocess.Popen(
        [str(env_dir / "bin" / "catplan"), *cmd[1:], "--port", str(port), "--workers", "0"],
        cwd=tmp_path,
        env=env,
        stdout=subprocess.DEVNULL,
        stderr=subprocess.PIPE,
    )
    try:
        deadline = time.monotonic() + 60
        while True:
            try:
                response = httpx.get(f"http://127.0.0.1:{port}/healthz", timeout=2)
                break
            except httpx.TransportError:
                if server.poll() is not None or time.monotonic() > deadline:
                    raise AssertionError(
                        server.stderr.read().decode() if server.stderr else "no output"
                    ) from None
                time.sleep(0.3)
        assert response.status_code == 200
    finally:
        server.terminate()
        server.wait(timeout=30)
        if server.stderr is not None:
            server.stderr.close()
