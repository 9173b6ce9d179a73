"""``gpcd plot`` (gpcd.tools.plot): a PNG of the paper's Fig. 7 panels from one run, several
overlaid as in Fig. 8, and every bad input refused in one line with exit 2."""

from __future__ import annotations

import struct
from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np
import pytest

from gpcd.tools.runs import read_run

Cli = Callable[[list[Any]], Any]
"""The ``cli`` fixture of conftest.py: runs gpcd in-process, returns (status, out, err)."""

PNG_SIGNATURE = b"\x89PNG\r\n\x1a\n"


def png_size(path: Path) -> tuple[int, int]:
    """Width and height from the IHDR chunk, after checking the PNG signature."""
    data = path.read_bytes()
    assert data[:8] == PNG_SIGNATURE
    assert data[12:16] == b"IHDR"
    width, height = struct.unpack(">II", data[16:24])
    return width, height


@pytest.fixture(scope="module")
def runs(tmp_path_factory: pytest.TempPathFactory) -> list[Path]:
    """Telemetry of the nominal plant and of ΔI = 45 %, 2 s each, made by gpcd simulate."""
    from gpcd.cli import main

    base = tmp_path_factory.mktemp("runs")
    slow = base / "slow.yaml"
    slow.write_text("sim: {inertia_error: 0.45}\n")
    paths = [base / "nominal.csv", base / "di45.csv"]
    assert main(["simulate", "--duration", "2", "--out", str(paths[0])]) == 0
    assert main(["simulate", "--duration", "2", "--config", str(slow), "--out",
                 str(paths[1])]) == 0
    return paths


def test_read_run_gives_the_columns(runs: list[Path]) -> None:
    run = read_run(runs[0])
    assert run["t"].shape == (200,)
    assert run["t"][1] == pytest.approx(0.01)
    assert {"theta1", "theta1_dot", "theta2_dot", "voltage"} <= set(run)
    assert set(run["state"]) <= {"disarmed", "idle", "running", "fault", "stopping"}


def test_one_run(runs: list[Path], tmp_path: Path, cli: Cli) -> None:
    out = tmp_path / "fig7.png"
    r = cli(["plot", runs[0], "-o", out])
    assert r.status == 0 and r.err == ""
    assert out.stat().st_size > 10_000
    assert png_size(out) == (880, 990)


def test_several_runs_with_labels_and_title(runs: list[Path], tmp_path: Path, cli: Cli) -> None:
    """Fig. 8: the runs overlaid; the figure differs from the single-run one."""
    single, overlay = tmp_path / "one.png", tmp_path / "fig8.png"
    assert cli(["plot", runs[0], "-o", single]).status == 0
    r = cli(["plot", *runs, "-o", overlay, "--label", "nominal", "--label", "dI 45 %",
             "--title", "Fig. 8"])
    assert r.status == 0
    assert png_size(overlay) == (880, 990)
    assert overlay.read_bytes() != single.read_bytes()


def one_line_refusal(r: Any, *words: str) -> None:
    assert r.status == 2
    assert r.out == ""
    assert r.err.count("\n") == 1 and r.err.startswith("gpcd plot: error: ")
    for w in words:
        assert w in r.err


def test_missing_run(tmp_path: Path, cli: Cli) -> None:
    missing = tmp_path / "none.csv"
    one_line_refusal(cli(["plot", missing, "-o", tmp_path / "x.png"]), str(missing),
                     "no such file")
    assert not (tmp_path / "x.png").exists()


@pytest.mark.parametrize(("content", "words"), [
    (b"hello\nworld\n", "not a gpcd telemetry CSV"),
    (b"", "not a gpcd telemetry CSV"),
    (b"cycle,t,theta1,theta1_dot,theta2_dot,u\n0,0,0,0,0,0\n", "no column 'voltage'"),
    (b"\xff\xfe\x00\n", "not a gpcd telemetry CSV"),
])
def test_not_a_telemetry_csv(content: bytes, words: str, tmp_path: Path, cli: Cli) -> None:
    bad = tmp_path / "bad.csv"
    bad.write_bytes(content)
    one_line_refusal(cli(["plot", bad, "-o", tmp_path / "x.png"]), str(bad), words)


def test_header_without_rows(runs: list[Path], tmp_path: Path, cli: Cli) -> None:
    """A CSV with only its header: refused, not an empty figure with a numpy warning."""
    empty = tmp_path / "empty.csv"
    empty.write_text(runs[0].read_text("ascii").splitlines()[0] + "\n")
    one_line_refusal(cli(["plot", empty, "-o", tmp_path / "x.png"]), str(empty), "no rows")


def test_a_ragged_row(runs: list[Path], tmp_path: Path, cli: Cli) -> None:
    broken = tmp_path / "broken.csv"
    broken.write_text(runs[0].read_text("ascii") + "1,2,3\n")
    one_line_refusal(cli(["plot", broken, "-o", tmp_path / "x.png"]), str(broken))


def test_label_count_must_match(runs: list[Path], tmp_path: Path, cli: Cli) -> None:
    one_line_refusal(cli(["plot", runs[0], "-o", tmp_path / "x.png", "--label", "a",
                          "--label", "b"]), "2 labels for 1 runs")


def test_unwritable_output(runs: list[Path], tmp_path: Path, cli: Cli) -> None:
    target = tmp_path / "no" / "such" / "dir" / "x.png"
    one_line_refusal(cli(["plot", runs[0], "-o", target]), str(target), "cannot write")


def test_a_directory_as_run(tmp_path: Path, cli: Cli) -> None:
    one_line_refusal(cli(["plot", tmp_path, "-o", tmp_path / "x.png"]), str(tmp_path),
                     "cannot read")


def test_output_is_required(runs: list[Path], cli: Cli) -> None:
    one_line_refusal(cli(["plot", runs[0]]), "-o")


def test_the_output_format_is_checked_before_matplotlib_loads(runs: list[Path],
                                                              tmp_path: Path) -> None:
    """``-o fig.xyz`` and a swapped ``-o run.csv``: exit 2 naming the formats, no matplotlib."""
    import subprocess
    import sys

    code = ("import sys; from gpcd.cli import main; s = main(sys.argv[1:]); "
            "assert 'matplotlib' not in sys.modules, 'matplotlib loaded'; sys.exit(s)")
    for output in (tmp_path / "fig.xyz", runs[1], tmp_path / "fig"):
        before = runs[1].read_bytes()
        r = subprocess.run([sys.executable, "-c", code, "plot", str(runs[0]), "-o", str(output)],
                           capture_output=True, text=True, timeout=60)
        assert r.returncode == 2, r.stderr
        assert r.stderr.count("\n") == 1 and "png, pdf, svg" in r.stderr, r.stderr
        assert "Traceback" not in r.stderr
        assert runs[1].read_bytes() == before
        assert not (tmp_path / "fig.xyz").exists()


def test_other_formats_by_suffix(runs: list[Path], tmp_path: Path, cli: Cli) -> None:
    out = tmp_path / "fig.svg"
    assert cli(["plot", runs[0], "-o", out]).status == 0
    assert out.read_text().lstrip().startswith("<?xml")


def test_panels_say_estimate_show_the_truth_and_mark_the_voltage_limit(runs: list[Path]
                                                                       ) -> None:
    import matplotlib.pyplot as plt

    from gpcd.tools.plot import figure

    run = read_run(runs[0])
    assert "theta1_dot_true" in run
    fig = figure([run], ["nominal"], voltage_limit=10.0)
    try:
        velocity, voltage = fig.axes[1], fig.axes[3]
        assert "estimat" in velocity.get_title(loc="left")
        labels = [line.get_label() for line in velocity.get_lines()]
        assert labels == ["nominal", "nominal, true"]
        true_y = np.asarray(velocity.get_lines()[1].get_ydata(), dtype=float)
        np.testing.assert_allclose(true_y, np.degrees(run["theta1_dot_true"]))
        levels = sorted(float(np.asarray(line.get_ydata(), dtype=float)[0])
                        for line in voltage.get_lines()[1:])
        assert levels == [-10.0, 10.0]
    finally:
        plt.close(fig)
    # A CSV without the truth (a rig's): the estimate alone.
    bare = {k: v for k, v in run.items() if not k.endswith("_true")}
    fig = figure([bare], ["rig"])
    try:
        assert [line.get_label() for line in fig.axes[1].get_lines()] == ["rig"]
        assert len(fig.axes[3].get_lines()) == 1
    finally:
        plt.close(fig)
