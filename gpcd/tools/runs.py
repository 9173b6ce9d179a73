"""The one reader of telemetry CSVs (``gpcd simulate --out``, the daemon's telemetry): a header
line of column names, then one row per cycle; every column a number but the ``state`` (by name).

Used by ``gpcd plot`` and ``gpcd calibrate``. A file that is not such a CSV is refused with a
one-line :class:`ConfigError` naming the file and what is wrong: no such file, a missing column,
a ragged row, a cell that is not a number.
"""

from __future__ import annotations

from collections.abc import Iterable
from pathlib import Path

import numpy as np

from gpcd.configreader import ConfigError

TEXT_COLUMNS = ("state",)
"""The columns written as words (the supervisor's state by name), kept as strings."""


def read_run(path: str | Path, required: Iterable[str] = ("t",)) -> dict[str, np.ndarray]:
    """The columns of the telemetry CSV at ``path`` by name: float arrays, the
    :data:`TEXT_COLUMNS` as string arrays. ``required`` names the columns it must have (the
    first missing one, in that order, is named in the error)."""
    p = Path(path)

    def refuse(reason: str) -> ConfigError:
        return ConfigError(str(p), "", reason)

    try:
        lines = p.read_text(encoding="ascii").splitlines()
    except FileNotFoundError:
        raise refuse("no such file") from None
    except OSError as exc:
        raise refuse(f"cannot read: {exc.strerror or exc}") from None
    except UnicodeDecodeError:
        raise refuse("not a gpcd telemetry CSV (not ASCII text)") from None
    header = lines[0].strip().split(",") if lines else []
    for name in required:
        if name not in header:
            raise refuse(f"not a gpcd telemetry CSV: no column {name!r} in the header")
    rows = [line.split(",") for line in lines[1:]]
    if not rows:
        # An empty figure or mean would only warn.
        raise refuse("no rows: the run recorded no cycle")
    for n, row in enumerate(rows, start=2):
        if len(row) != len(header):
            raise refuse(f"not a gpcd telemetry CSV: line {n} has {len(row)} cells, the header "
                         f"{len(header)}")
    cells = np.array(rows, dtype=str)
    columns: dict[str, np.ndarray] = {}
    for j, name in enumerate(header):
        if name in TEXT_COLUMNS:
            columns[name] = np.char.strip(cells[:, j])
            continue
        try:
            columns[name] = cells[:, j].astype(float)
        except ValueError:
            for n, cell in enumerate(cells[:, j], start=2):
                try:
                    float(cell)
                except ValueError:
                    raise refuse(f"not a gpcd telemetry CSV: line {n}, column {name!r}: "
                                 f"{cell.strip()!r} is not a number") from None
            raise
    return columns
