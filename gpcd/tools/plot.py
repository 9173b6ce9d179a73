"""Figures in the manner of the paper's Fig. 7 and 8, from telemetry CSVs (matplotlib)."""

from __future__ import annotations

from collections.abc import Sequence
from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402
from matplotlib.figure import Figure  # noqa: E402

from gpcd.configreader import ConfigError  # noqa: E402
from gpcd.tools.runs import read_run  # noqa: E402

PANELS = (
    ("theta1", np.degrees, "θ1 [deg]", "(a) body angle"),
    ("theta1_dot", np.degrees, "θ̇1 [deg/s]", "(b) body velocity, the estimator's"),
    ("theta2_dot", None, "θ̇2 [rad/s]", "(c) wheel velocity"),
    ("voltage", None, "input [V]", "(d) motor command"),
)
COLUMNS = ("t", *(name for name, *_ in PANELS))
"""The columns a run must have to be plotted."""


TRUE_VELOCITY = "theta1_dot_true"
"""The simulated plant's θ̇1 [rad/s], in the CSVs of ``gpcd simulate`` and the sim drivers."""


def plot_runs(paths: Sequence[str], output: str, *, labels: Sequence[str] | None = None,
              title: str | None = None, voltage_limit: float | None = None) -> None:
    """Overlay the runs of ``paths`` (see :func:`figure`) and save the figure to ``output``
    (its suffix names the format)."""
    if labels and len(labels) != len(paths):
        raise ConfigError("--label", "", f"{len(labels)} labels for {len(paths)} runs")
    runs = [read_run(p, COLUMNS) for p in paths]
    names = list(labels) if labels else [Path(p).stem for p in paths]
    fig = figure(runs, names, title=title, voltage_limit=voltage_limit)
    try:
        fig.savefig(output, dpi=110)
    except OSError as exc:
        raise ConfigError(str(output), "", f"cannot write: {exc.strerror or exc}") from None
    finally:
        plt.close(fig)


def figure(runs: Sequence[dict[str, np.ndarray]], labels: Sequence[str], *,
           title: str | None = None, voltage_limit: float | None = None) -> Figure:
    """The runs on four stacked panels. Panel (b) is the estimate θ̇1, with the plant's true θ̇1
    dashed where the run has it; panel (d) marks ±``voltage_limit`` [V] when given."""
    fig, axes = plt.subplots(len(PANELS), 1, sharex=True, figsize=(8, 9))
    for run, label in zip(runs, labels):
        for ax, (column, scale, ylabel, name) in zip(axes, PANELS):
            y = run[column] if scale is None else scale(run[column])
            line, = ax.plot(run["t"], y, lw=1.0, label=label)
            if column == "theta1_dot" and TRUE_VELOCITY in run:
                ax.plot(run["t"], np.degrees(run[TRUE_VELOCITY]), lw=0.8, ls="--",
                        color=line.get_color(), label=f"{label}, true")
            ax.set_ylabel(ylabel)
            ax.set_title(name, loc="left", fontsize=9)
            ax.grid(True, alpha=0.3)
    axes[-1].set_xlabel("t [s]")
    if voltage_limit is not None:
        for v in (voltage_limit, -voltage_limit):
            axes[-1].axhline(v, color="red", lw=0.8, ls=":",
                             label=f"±{voltage_limit:g} V limit" if v > 0 else None)
        axes[-1].legend(loc="upper right", fontsize=8)
    if any(TRUE_VELOCITY in run for run in runs):
        axes[1].legend(loc="upper right", fontsize=8)
    if len(runs) > 1:
        axes[0].legend(loc="upper right")
    if title:
        fig.suptitle(title)
    fig.tight_layout()
    return fig
