"""gpcd.runtime.telemetry: the preallocated ring and the CSV writer — rows in order, none lost while
the ring holds them, losses counted when it does not, and size rotation that keeps ``keep`` old
files with every row exactly once across them."""

from __future__ import annotations

import csv
from pathlib import Path

import pytest

from gpcd.runtime.telemetry import BASE_COLUMNS, TRUTH_COLUMNS, CsvWriter, TelemetryRing
from gpcd.safety import FAULT, RUNNING


def put(ring: TelemetryRing, n: int) -> None:
    """Row n: cycle n, t = n/100, θ1 = n/7, u = −n, state running (fault every 10th)."""
    ring.put(n, n * 0.01, n / 7, 0.5, 1.0, 2.0, -float(n), -4.0 * n, 12.5, 30.0,
             FAULT if n % 10 == 9 else RUNNING, n % 3, n + 0.25, 0.75, 3.0)


def read_cycles(path: Path) -> list[int]:
    with open(path, newline="", encoding="ascii") as f:
        rows = list(csv.DictReader(f))
    return [int(r["cycle"]) for r in rows]


def test_columns() -> None:
    """DESIGN.md's required columns, and the true states only with truth."""
    required = {"cycle", "t", "theta1", "theta1_dot", "theta2_dot", "u", "voltage",
                "wake_latency_us", "work_us", "state"}
    assert required <= set(BASE_COLUMNS)
    assert TelemetryRing(4, with_truth=False).columns == BASE_COLUMNS
    assert TelemetryRing(4, with_truth=True).columns == BASE_COLUMNS + TRUTH_COLUMNS
    assert TRUTH_COLUMNS == ("theta1_true", "theta1_dot_true", "theta2_dot_true")


def test_ring_keeps_the_newest_rows() -> None:
    ring = TelemetryRing(5, with_truth=True)
    for n in range(12):
        put(ring, n)
    assert ring.written == 12
    for n in range(7, 12):
        row = ring.row(n)
        assert row[0] == n and row[2] == pytest.approx(n / 7) and row[-3] == n + 0.25


def test_format_row() -> None:
    """Integers as integers, the state by name, floats to 9 significant digits."""
    ring = TelemetryRing(10, with_truth=False)
    for n in range(10):
        put(ring, n)
    fields = ring.format_row(9).rstrip("\n").split(",")
    assert ring.format_row(9).endswith("\n")
    values = dict(zip(BASE_COLUMNS, fields))
    assert values["cycle"] == "9" and values["bad_bytes"] == "0" and values["state"] == "fault"
    assert values["theta1"] == f"{9 / 7:.9g}"
    assert float(values["t"]) == pytest.approx(0.09)
    assert ring.format_row(8).split(",")[BASE_COLUMNS.index("state")] == "running"


def test_writer_writes_every_row_in_order(tmp_path: Path) -> None:
    """Drains of various sizes between puts: the file has each row once, in order."""
    ring = TelemetryRing(16, with_truth=True)
    path = tmp_path / "sub" / "run.csv"
    w = CsvWriter(path, ring)
    n = 0
    for burst, limit in ((10, None), (16, 5), (3, 2), (7, None)):
        for _ in range(burst):
            put(ring, n)
            n += 1
        assert w.drain(limit) == (burst if limit is None else limit)
        if limit is not None:
            assert w.pending() == burst - limit
            w.drain()
    w.close()
    assert w.lost == 0
    assert read_cycles(path) == list(range(n))
    assert path.read_text("ascii").splitlines()[0] == ",".join(BASE_COLUMNS + TRUTH_COLUMNS)


def test_close_writes_what_is_pending(tmp_path: Path) -> None:
    ring = TelemetryRing(8, with_truth=False)
    w = CsvWriter(tmp_path / "run.csv", ring)
    for n in range(5):
        put(ring, n)
    w.close()
    w.close()
    assert read_cycles(tmp_path / "run.csv") == list(range(5))


def test_an_overrun_ring_counts_what_it_lost(tmp_path: Path) -> None:
    """20 rows into a ring of 8 between drains: 12 counted lost, the newest 8 written once."""
    ring = TelemetryRing(8, with_truth=False)
    w = CsvWriter(tmp_path / "run.csv", ring)
    put(ring, 0)
    w.drain()
    for n in range(1, 21):
        put(ring, n)
    w.close()
    assert w.lost == 12
    assert read_cycles(tmp_path / "run.csv") == [0, *range(13, 21)]


def rotated(path: Path, keep: int) -> list[Path]:
    """path.keep … path.1, path: oldest first, those that exist."""
    older = [path.with_name(f"{path.name}.{n}") for n in range(keep, 0, -1)]
    return [p for p in [*older, path] if p.exists()]


def test_rotation_keeps_every_row_exactly_once(tmp_path: Path) -> None:
    """Files of at most max_bytes, each with the header; concatenated oldest first they hold
    every row exactly once, in order, while fewer than keep rotations happened."""
    ring = TelemetryRing(64, with_truth=True)
    path = tmp_path / "run.csv"
    w = CsvWriter(path, ring, max_bytes=4096, keep=50)
    for n in range(200):
        put(ring, n)
        if n % 7 == 0:
            w.drain()
    w.close()
    files = rotated(path, 50)
    assert 3 <= len(files) < 51
    assert not path.with_name("run.csv.51").exists()
    cycles = []
    for f in files:
        assert f.stat().st_size <= 4096
        assert f.read_text("ascii").startswith(w.header)
        cycles += read_cycles(f)
    assert cycles == list(range(200))


@pytest.mark.parametrize("keep", [0, 1, 3])
def test_rotation_drops_the_oldest_files_beyond_keep(tmp_path: Path, keep: int) -> None:
    """Many rotations: exactly keep + 1 files remain, holding a contiguous tail ending with
    the last row, each row once."""
    ring = TelemetryRing(1000, with_truth=True)
    path = tmp_path / "run.csv"
    w = CsvWriter(path, ring, max_bytes=4096, keep=keep)
    for n in range(1000):
        put(ring, n)
    w.close()
    files = rotated(path, keep + 2)
    assert len(files) == keep + 1
    cycles = [c for f in files for c in read_cycles(f)]
    assert cycles == list(range(cycles[0], 1000))
    assert cycles[0] > 0


def test_a_new_writer_keeps_the_last_runs_file(tmp_path: Path) -> None:
    """A restart (after a fault, say) must not overwrite the run it follows: it is shifted to .1."""
    from gpcd.runtime.telemetry import CsvWriter, TelemetryRing

    path = tmp_path / "t.csv"
    path.write_text("cycle,t\n0,0\n")
    writer = CsvWriter(path, TelemetryRing(8, with_truth=False), keep=2)
    writer.close()
    assert (tmp_path / "t.csv.1").read_text() == "cycle,t\n0,0\n"
    assert path.read_text().startswith("cycle,t,theta1")


def test_a_huge_keep_costs_nothing_at_start(tmp_path: Path,
                                            monkeypatch: pytest.MonkeyPatch) -> None:
    """keep = 10⁹: the start lists the folder once, it never probes 10⁹ names."""
    import os

    probes: list[object] = []
    for name in ("stat", "lstat"):
        real = getattr(os, name)
        monkeypatch.setattr(os, name, lambda p, *a, _r=real, **k:
                            (probes.append(p), _r(p, *a, **k))[1])
    path = tmp_path / "run.csv"
    path.write_text("cycle\n1\n")
    for n in (1, 2, 3):
        path.with_name(f"run.csv.{n}").write_text(f"cycle\n{n}\n")
    w = CsvWriter(path, TelemetryRing(8, with_truth=False), max_bytes=4096, keep=10**9)
    w.close()
    assert len(probes) < 20
    assert [path.with_name(f"run.csv.{n}").read_text() for n in (1, 2, 3, 4)] == [
        "cycle\n1\n", "cycle\n1\n", "cycle\n2\n", "cycle\n3\n"]


def test_a_long_rotation_is_spread_over_bounded_drains(tmp_path: Path,
                                                       monkeypatch: pytest.MonkeyPatch) -> None:
    """keep = 100 000, max_bytes = 4096, 300 generations on disk: each bounded drain renames at
    most ROTATE_OPS files, rows keep flowing to the current file, and once the shift is done
    every row is there exactly once, in order."""
    import os

    from gpcd.runtime import telemetry

    path = tmp_path / "run.csv"
    for n in range(1, 301):
        path.with_name(f"run.csv.{n}").write_text(f"cycle\n{-n}\n")
    ring = TelemetryRing(4096, with_truth=True)
    w = CsvWriter(path, ring, max_bytes=4096, keep=100_000)
    renames: list[int] = []
    real = os.replace
    monkeypatch.setattr(os, "replace", lambda a, b: (renames.append(1), real(a, b))[0])
    worst = 0
    n = 0
    for _ in range(200):
        for _ in range(5):
            put(ring, n)
            n += 1
        before = len(renames)
        while w.drain(16):
            pass
        worst = max(worst, len(renames) - before)
    w.close()
    assert 0 < worst <= 2 * telemetry.ROTATE_OPS
    files = [path.with_name(f"run.csv.{k}") for k in range(400, 0, -1)] + [path]
    cycles = [c for f in files if f.exists() for c in read_cycles(f) if c >= 0]
    assert cycles == list(range(n))
    assert read_cycles(path.with_name("run.csv.301"))[0] <= -1
