"""Shared fixtures: the installed console scripts and the shared flight logs."""

import subprocess
import sys
from pathlib import Path

import pytest

BIN = Path(sys.executable).parent
REPO = Path(__file__).resolve().parents[1]


def script(name: str) -> str:
    """Path of a console script installed beside the running interpreter."""
    path = BIN / name
    if not path.exists():
        pytest.fail(f"console script '{name}' is not installed in {BIN}: run the README's install step")
    return str(path)


@pytest.fixture
def run_cli():
    """Run an installed console script: run_cli("companion", "design", "paper", timeout=60)."""

    def run(name: str, *args: str, timeout: float = 120.0, cwd: Path | None = None, input: str | None = None):
        return subprocess.run([script(name), *args], capture_output=True, text=True, timeout=timeout, cwd=cwd,
                              input=input)

    return run


@pytest.fixture(scope="session")
def shared_data() -> Path:
    """The real flight logs in ../shared/data beside the repository."""
    folder = REPO.parent / "shared" / "data"
    if not folder.is_dir():
        pytest.fail(f"shared data folder {folder} is missing (it sits beside the repository)")
    return folder
