"""Figures in the manner of the paper's Fig. 7 and 8, from telemetry CSVs (matplotlib)."""

from __future__ import annotations

from collections.abc import Sequence
from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402

from gpcd.configreader import ConfigError  # noqa: E402

PANELS = (
    ("theta1", np.degrees, "θ1 [deg]", "(a) body angle"),
    ("theta1_dot", np.degrees, "θ̇1 [deg/s]", "(b) body velocity"),
    ("theta2_dot", None, "θ̇2 [rad/s]", "(c) wheel velocity"),
    ("voltage", None, "input [V]", "(d) motor command"),
)


def read_run(path: str | Path) -> dict[str, np.ndarray]:
    """A telemetry CSV as columns; the ``state`` column is dropped."""
    p = Path(path)
    try:
        lines = p.read_text(encoding="ascii").splitlines()
    except FileNotFoundError:
        raise ConfigError(str(p), "", "no such file") from None
    except OSError as exc:
        raise ConfigError(str(p), "", f"cannot read: {exc.strerror}") from None
    except ValueError as exc:
        raise ConfigError(str(p), "", f"not a gpcd telemetry CSV ({exc})") from None
    header = lines[0].strip().split(",") if lines else []
    keep = [j for j, name in enumerate(header) if name != "state"]
    names = [header[j] for j in keep]
    missing = [n for n, *_ in PANELS if n not in names] + (["t"] if "t" not in names else [])
    if missing:
        raise ConfigError(str(p), "", f"not a gpcd telemetry CSV: no column {missing[0]!r}")
    if len(lines) < 2:
        # loadtxt would only warn, and the figure would be empty.
        raise ConfigError(str(p), "", "no rows: the run recorded no cycle")
    try:
        data = np.loadtxt(lines[1:], delimiter=",", usecols=keep, ndmin=2)
    except ValueError as exc:
        raise ConfigError(str(p), "", f"not a gpcd telemetry CSV ({exc})") from None
    return {name: data[:, i] for i, name in enumerate(names)}


def plot_runs(paths: Sequence[str], output: str, *, labels: Sequence[str] | None = None,
              title: str | None = None) -> None:
    """Overlay the runs of ``paths`` on four stacked panels and save a PNG to ``output``."""
    if labels and len(labels) != len(paths):
        raise ConfigError("--label", "", f"{len(labels)} labels for {len(paths)} runs")
    runs = [read_run(p) for p in paths]
    fig, axes = plt.subplots(len(PANELS), 1, sharex=True, figsize=(8, 9))
    for i, run in enumerate(runs):
        label = labels[i] if labels else Path(paths[i]).stem
        for ax, (column, scale, ylabel, name) in zip(axes, PANELS):
            y = run[column] if scale is None else scale(run[column])
            ax.plot(run["t"], y, lw=1.0, label=label)
            ax.set_ylabel(ylabel)
            ax.set_title(name, loc="left", fontsize=9)
            ax.grid(True, alpha=0.3)
    axes[-1].set_xlabel("t [s]")
    if len(runs) > 1:
        axes[0].legend(loc="upper right")
    if title:
        fig.suptitle(title)
    fig.tight_layout()
    try:
        fig.savefig(output, dpi=110)
    except OSError as exc:
        raise ConfigError(str(output), "", f"cannot write: {exc.strerror or exc}") from None
    finally:
        plt.close(fig)
