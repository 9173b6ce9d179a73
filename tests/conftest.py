"""Shared fixtures: config files in a temporary directory and the CLI run in-process."""

from __future__ import annotations

from collections.abc import Callable, Sequence
from dataclasses import dataclass
from pathlib import Path

import pytest

from gpcd.cli import main


@dataclass(frozen=True)
class CliResult:
    """What ``gpcd.cli.main`` returned and printed."""

    status: int
    out: str
    err: str


@pytest.fixture
def write_config(tmp_path: Path) -> Callable[[str, str], Path]:
    """Write YAML text to ``tmp_path / name`` and return the path."""

    def write(text: str, name: str = "gpcd.yaml") -> Path:
        path = tmp_path / name
        path.write_text(text, encoding="utf-8")
        return path

    return write


@pytest.fixture
def cli(capsys: pytest.CaptureFixture[str]) -> Callable[[Sequence[str]], CliResult]:
    """Run ``gpcd ARGS`` in this process and capture its exit status, stdout and stderr."""

    def run(args: Sequence[str]) -> CliResult:
        capsys.readouterr()
        status = main([str(a) for a in args])
        captured = capsys.readouterr()
        return CliResult(status, captured.out, captured.err)

    return run
