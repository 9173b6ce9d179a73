"""Robustness maps (``gpcd sweep``): a grid over two parameters, a full nonlinear simulation each.

Every point is :func:`gpcd.tools.simulate.run` on the base config with the two parameters set — and,
for ``initial_tilt_deg``, the engage window widened to the tilt, since a start outside it would
never engage. Points run in parallel through any :class:`concurrent.futures.Executor`: a
:class:`~concurrent.futures.ProcessPoolExecutor` on all cores by default, or a Dask distributed
client's ``get_executor()`` for a cluster. The config travels as its YAML text (small, and parsed
the same way everywhere); each point's noise seed is derived from ``sim.seed`` and the point's index
alone, so a sweep reproduces exactly whatever the executor, the worker count or the order."""

from __future__ import annotations

import csv
import ctypes
import math
import os
import signal
from collections.abc import Callable, Iterator, Sequence
from concurrent.futures import Executor, Future, ProcessPoolExecutor, as_completed
from contextlib import contextmanager
from dataclasses import asdict, dataclass, fields, replace
from pathlib import Path
from typing import Any

import numpy as np

from gpcd.config import Config, parse
from gpcd.errors import RuntimeFailure, UsageError
from gpcd.gain import GainRefused

PARAMETERS: dict[str, str] = {
    "inertia_error": "ΔI of eq (14) in the plant, a fraction (sim.inertia_error)",
    "initial_tilt_deg": "the starting tilt [deg] (sim.initial_tilt_deg; engage window widened)",
    "torque_limit_nm": "the torque limit [N m] (motor.voltage_limit; the sim drive's current too)",
    "period_s": "the sampling period T [s] (controller.period_s)",
    "horizon": "N = Np = Nu (controller.horizon, an integer)",
    "lambda": "the control-increment weight λ (controller.lambda)",
    "bias_deg": "the sim inclinometer's mounting bias [deg] (realistic sensors)",
}
"""The parameters a sweep can vary, with what each sets."""

INTEGERS = frozenset({"horizon"})
"""Parameters that take whole numbers only: a grid value between two is refused, not rounded."""

LABELS: dict[str, str] = {
    "inertia_error": "inertia error ΔI (fraction of I)",
    "initial_tilt_deg": "initial tilt θ1(0) [deg]",
    "torque_limit_nm": "torque limit [N m]",
    "period_s": "sampling period T [s]",
    "horizon": "horizon N [steps]",
    "lambda": "control-increment weight λ",
    "bias_deg": "inclinometer bias [deg]",
}
"""Axis labels of the heat map, with units."""

GAIN_REFUSED = "gain refused"


BOUNDS: dict[str, tuple[float, float]] = {
    "inertia_error": (-1.0, math.inf),
    "initial_tilt_deg": (-90.0, 90.0),
    "torque_limit_nm": (0.0, math.inf),
    "period_s": (0.0, 1.0),
    "horizon": (0.0, 100_000.0),
    "lambda": (0.0, math.inf),
}
"""Open-below, closed-above ranges of the swept values, as the config's own checks have them."""

MAX_AXIS_POINTS = 10_000
"""The most values of one axis (a grid of up to 10⁸ points: far beyond any sweep's time)."""


class SweepError(UsageError, ValueError):
    """A sweep specification a user can fix (an unknown parameter, a bad grid)."""


@dataclass(frozen=True)
class Axis:
    """One swept parameter and its grid values."""

    name: str
    values: tuple[float, ...]


def parse_axis(text: str) -> Axis:
    """``NAME=START:STOP:COUNT`` (inclusive, evenly spaced) or ``NAME=V1,V2,…``."""
    name, sep, spec = text.partition("=")
    name = name.strip()
    if not sep or name not in PARAMETERS:
        raise SweepError(f"{text!r}: want NAME=START:STOP:COUNT or NAME=V1,V2,..., NAME one of "
                         f"{', '.join(PARAMETERS)}")
    try:
        if ":" in spec:
            start, stop, count = spec.split(":")
            n = int(count)
            if n < 1:
                raise ValueError
            if n > MAX_AXIS_POINTS:
                raise SweepError(f"{text!r}: at most {MAX_AXIS_POINTS} values, not {n}")
            values = tuple(float(v) for v in np.linspace(float(start), float(stop), n))
        else:
            values = tuple(float(v) for v in spec.split(","))
            if len(values) > MAX_AXIS_POINTS:
                raise SweepError(f"{text!r}: at most {MAX_AXIS_POINTS} values, not "
                                 f"{len(values)}")
    except SweepError:
        raise
    except ValueError:
        raise SweepError(f"{text!r}: bad grid {spec!r}") from None
    if not values or not all(math.isfinite(v) for v in values):
        raise SweepError(f"{text!r}: the grid must be finite numbers")
    if name in INTEGERS:
        fractional = [v for v in values if v != round(v)]
        if fractional:
            raise SweepError(f"{text!r}: {name} takes whole numbers, not {fractional[0]:g} "
                             "(choose START:STOP:COUNT with a whole step)")
    low, high = BOUNDS.get(name, (-math.inf, math.inf))
    outside = [v for v in values if not low < v <= high]
    if outside:
        raise SweepError(f"{text!r}: {name} must be in ({low:g}, {high:g}], not {outside[0]:g}")
    return Axis(name, values)


def apply(config: Config, name: str, value: float) -> Config:
    """``config`` with parameter ``name`` set to ``value`` (see :data:`PARAMETERS`)."""
    if name == "inertia_error":
        return replace(config, sim=replace(config.sim, inertia_error=value))
    if name == "initial_tilt_deg":
        s = config.safety
        engage = max(s.engage_tilt_deg, abs(value) + 1.0)
        max_tilt = min(90.0, max(s.max_tilt_deg, engage + 5.0))
        return replace(config, sim=replace(config.sim, initial_tilt_deg=value),
                       safety=replace(s, engage_tilt_deg=engage, max_tilt_deg=max_tilt))
    if name == "torque_limit_nm":
        m = config.motor
        drive = config.sim.sensor_model.drive
        drive = replace(drive, current_limit_a=value / drive.torque_constant_nm_per_a)
        model = replace(config.sim.sensor_model, drive=drive)
        return replace(config, motor=replace(m, voltage_limit=value / m.torque_per_volt),
                       sim=replace(config.sim, sensor_model=model))
    if name == "period_s":
        return replace(config, controller=replace(config.controller, period_s=value))
    if name == "horizon":
        return replace(config, controller=replace(config.controller, horizon=int(value)))
    if name == "lambda":
        return replace(config, controller=replace(config.controller, lambda_=value))
    if name == "bias_deg":
        model = config.sim.sensor_model
        incl = replace(model.inclinometer, bias_deg=value)
        return replace(config, sim=replace(config.sim,
                                           sensor_model=replace(model, inclinometer=incl)))
    raise SweepError(f"unknown sweep parameter {name!r}")


def point_seed(seed: int, index: int) -> int:
    """The noise seed of point ``index``: from the sweep's seed and the index only."""
    return int(np.random.SeedSequence([seed, index]).generate_state(1)[0])


@dataclass(frozen=True)
class Point:
    """One simulated grid point; the result fields follow ``gpcd simulate --json``."""

    index: int
    x: float
    y: float
    seed: int
    stable: bool
    fault: str | None
    settling_time_s: float | None
    final_tilt_deg: float
    peak_torque_nm: float
    peak_wheel_speed_rad_s: float


def simulate_point(base: Config, x_name: str, y_name: str, duration_s: float, index: int,
                   x: float, y: float) -> Point:
    """Run one point; a gain that the design refuses is an unstable point, not an error."""
    from gpcd.tools import simulate

    config = apply(apply(base, x_name, x), y_name, y)
    seed = point_seed(base.sim.seed, index)
    config = replace(config, sim=replace(config.sim, seed=seed))
    try:
        s = simulate.run(config, duration_s, keep_columns=False).summary
    except GainRefused:
        # a point whose gain the design refuses is a result of the sweep, not an error
        return Point(index, x, y, seed, False, GAIN_REFUSED, None, math.nan, math.nan, math.nan)
    return Point(index, x, y, seed, s.stable, s.fault, s.settling_time_s, s.final_tilt_deg,
                 s.peak_torque_nm, s.peak_wheel_speed_rad_s)


_PARSED: dict[tuple[str, str], Config] = {}
_BLAS_LIMITED: list[bool] = []


def limit_blas_threads() -> None:
    """One BLAS thread in this worker process (once).

    A worker otherwise inherits or starts OpenBLAS's thread pool, whose threads spin-wait after
    each small matrix call (a gain design, a Kalman filter): two such workers on two cores ran a
    20 × 20 sweep at 0.9× one worker; limited to one thread each they reach 1.86×.
    """
    if not _BLAS_LIMITED:
        from threadpoolctl import threadpool_limits

        threadpool_limits(limits=1, user_api="blas")
        _BLAS_LIMITED.append(True)


PR_SET_PDEATHSIG = 1
"""prctl(2): the signal a process gets when its parent ends (Linux)."""


def init_worker(parent_pid: int) -> None:
    """A pool worker's set-up: end with the parent, leave Ctrl-C to it, one BLAS thread.

    SIGTERM (from the parent's death or its :func:`_end_workers`) ends the worker outright.

    A worker otherwise outlives a parent killed by SIGTERM or SIGKILL (reparented to PID 1,
    holding the caller's pipes); Ctrl-C reaches the whole process group, and the parent, not each
    worker, decides what an interrupted sweep keeps.
    """
    signal.signal(signal.SIGINT, signal.SIG_IGN)
    signal.signal(signal.SIGTERM, signal.SIG_DFL)  # not the parent's handler, forked with it
    try:
        libc = ctypes.CDLL(None, use_errno=True)
        libc.prctl(PR_SET_PDEATHSIG, signal.SIGTERM, 0, 0, 0)
    except (OSError, AttributeError):
        pass  # not Linux: the parent's own handler still ends the pool
    if os.getppid() != parent_pid:
        os._exit(1)  # the parent ended before prctl took effect
    limit_blas_threads()


def run_chunk(text: str, source: str, x_name: str, y_name: str, duration_s: float,
              items: Sequence[tuple[int, float, float]], caller_pid: int = 0) -> list[Point]:
    """Run a chunk of points in a worker; the parsed config is kept per process.

    In a process other than the caller's (a pool's or a Dask worker's) BLAS is limited to one
    thread first; in the caller's own process (a thread executor) its settings are left alone.
    """
    base = worker_config(text, source, caller_pid)
    return [simulate_point(base, x_name, y_name, duration_s, i, x, y) for i, x, y in items]


def worker_config(text: str, source: str, caller_pid: int) -> Config:
    """In a worker: the config of ``text``, parsed once per process; BLAS limited to one thread
    in a process other than the caller's."""
    if os.getpid() != caller_pid:
        limit_blas_threads()
    key = (text, source)
    base = _PARSED.get(key)
    if base is None:
        base = _PARSED[key] = parse(text, source)
    return base


@dataclass
class SweepResult:
    """The grid (row-major: index = iy · len(x) + ix) and its points (all of them, unless the
    sweep was interrupted: see :class:`SweepInterrupted`)."""

    x: Axis
    y: Axis
    points: list[Point]
    duration_s: float
    static_bound_deg: float | None
    """asin(τ_max / m̄l g) when the torque limit is not swept: no law recovers beyond it."""
    gravity_torque_nm: float
    """m̄l g [N m] of the nominal plant, for the bound against a swept torque limit."""
    x_anchor: float = 0.0
    """The nominal x of the base config (:func:`anchor`), around which the interval is taken."""

    def stable_grid(self) -> np.ndarray:
        """(len(y), len(x)) booleans."""
        return np.array([p.stable for p in self.points]).reshape(len(self.y.values),
                                                                 len(self.x.values))

    def write_csv(self, path: str | Path) -> None:
        names = [f.name for f in fields(Point)]
        with open(path, "w", newline="", encoding="ascii") as f:
            w = csv.writer(f)
            w.writerow([self.x.name if n == "x" else self.y.name if n == "y" else n
                        for n in names])
            for p in self.points:
                w.writerow(["" if v is None else f"{v:.9g}" if isinstance(v, float) else v
                            for v in asdict(p).values()])

    def summary(self) -> dict[str, Any]:
        """The stable region, reported without flattering it.

        Per y value: the stable points, their span (``{x}_range``: min and max, with
        ``all_stable_in_range``), and the contiguous run of stable grid points around the anchor
        (``{x}_interval``, null when the anchor itself is not stable). The anchor is the grid
        value nearest :func:`anchor` — 0 for a tilt, ΔI or bias (a tilt of 0 is trivially
        stable: an interval [0, 0] recovers nothing), the config's own value otherwise.
        ``stable_box``: the bounding box of the stable points, only when every grid point in it
        is stable, else null (``bounding_box`` is given either way, with ``box_all_stable``)."""
        grid = self.stable_grid()
        xs, ys = np.array(self.x.values), np.array(self.y.values)
        ix0 = int(np.argmin(np.abs(xs - self.x_anchor)))
        rows = []
        for iy, yv in enumerate(ys):
            stable_x = xs[grid[iy]]
            span = None if stable_x.size == 0 else [float(stable_x.min()), float(stable_x.max())]
            inside = (grid[iy] if span is None else
                      grid[iy][(xs >= span[0]) & (xs <= span[1])])
            rows.append({self.y.name: float(yv), "stable_points": int(stable_x.size),
                         f"{self.x.name}_range": span,
                         "all_stable_in_range": span is not None and bool(inside.all()),
                         f"{self.x.name}_interval": _run_around(xs, grid[iy], ix0)})
        rows_in, cols_in = np.nonzero(grid)
        box = None
        full = False
        if cols_in.size:
            cx = (xs >= xs[cols_in].min()) & (xs <= xs[cols_in].max())
            cy = (ys >= ys[rows_in].min()) & (ys <= ys[rows_in].max())
            full = bool(grid[np.ix_(cy, cx)].all())
            box = {self.x.name: [float(xs[cols_in].min()), float(xs[cols_in].max())],
                   self.y.name: [float(ys[rows_in].min()), float(ys[rows_in].max())]}
        return {"x": {"name": self.x.name, "values": list(self.x.values),
                      "anchor": float(xs[ix0])},
                "y": {"name": self.y.name, "values": list(self.y.values)},
                "duration_s": self.duration_s, "points": len(self.points),
                "stable_points": int(grid.sum()), "stable_fraction": float(grid.mean()),
                "stable_box": box if full else None, "bounding_box": box,
                "box_all_stable": full, "by_y": rows, "static_bound_deg": self.static_bound_deg}


def _run_around(xs: np.ndarray, stable: np.ndarray, i0: int) -> list[float] | None:
    """[x_lo, x_hi] of the contiguous stable grid points through index ``i0``; None if that
    point is not stable."""
    if not stable[i0]:
        return None
    lo = hi = i0
    while lo > 0 and stable[lo - 1]:
        lo -= 1
    while hi < len(xs) - 1 and stable[hi + 1]:
        hi += 1
    return [float(xs[lo]), float(xs[hi])]


ZERO_ANCHORED = frozenset({"initial_tilt_deg", "inertia_error", "bias_deg"})
"""Parameters whose nominal value is 0 whatever the config (upright, the design plant, no bias)."""


def anchor(config: Config, name: str) -> float:
    """The nominal value of parameter ``name``: 0 for :data:`ZERO_ANCHORED`, else the config's."""
    if name in ZERO_ANCHORED:
        return 0.0
    return {"torque_limit_nm": config.motor.torque_limit_nm,
            "period_s": config.controller.period_s,
            "horizon": float(config.controller.horizon),
            "lambda": config.controller.lambda_}[name]


class SweepInterrupted(Exception):
    """SIGINT (or a SIGTERM the caller turned into KeyboardInterrupt) stopped the sweep; the pool
    is ended and :attr:`result` holds the points finished by then."""

    def __init__(self, result: SweepResult, total: int) -> None:
        super().__init__(f"interrupted after {len(result.points)} of {total} points")
        self.result = result
        self.total = total


class SweepUnavailable(RuntimeFailure):
    """The executor asked for cannot be had: dask is not installed, or no scheduler answers."""


@contextmanager
def dask_executor(address: str | None) -> Iterator[Executor | None]:
    """An executor on the Dask distributed scheduler at ``address`` for :func:`run_sweep`, its
    client closed on the way out; None (the local process pool) when ``address`` is None."""
    if address is None:
        yield None
        return
    try:
        from distributed import Client
    except ImportError:
        raise SweepUnavailable("gpcd sweep --dask needs dask: pip install 'dask[distributed]'"
                               ) from None
    try:
        client = Client(address, timeout=10)
    except OSError as exc:
        raise SweepUnavailable(f"gpcd sweep: no Dask scheduler at {address}: {exc}") from None
    try:
        yield client.get_executor()
    finally:
        client.close()


def static_bound_deg(config: Config) -> float:
    """asin(τ_max / m̄l g) [deg]: beyond this tilt gravity outweighs the wheel at any speed."""
    limit = config.motor.torque_limit_nm
    if config.sim.sensors == "realistic":
        limit = min(limit, config.sim.sensor_model.drive.torque_limit_nm)
    ratio = limit / (config.plant.ml * config.plant.g)
    return 90.0 if ratio >= 1.0 else math.degrees(math.asin(ratio))


def run_sweep(text: str, source: str, x: Axis, y: Axis, duration_s: float, *,
              executor: Executor | None = None, workers: int | None = None,
              progress: Callable[[int, int], None] | None = None,
              chunks_per_worker: int = 8) -> SweepResult:
    """Simulate every point of the x × y grid of the config ``text`` (from ``source``).

    ``executor``: any concurrent.futures executor (not shut down here); by default a process
    pool of ``workers`` (all cores). ``progress(done, total)`` is called as points finish.
    """
    base = parse(text, source)
    for axis in (x, y):
        if axis.name not in PARAMETERS:
            raise SweepError(f"unknown sweep parameter {axis.name!r}")
    if x.name == y.name:
        raise SweepError("the two swept parameters must differ")
    items = [(iy * len(x.values) + ix, xv, yv)
             for iy, yv in enumerate(y.values) for ix, xv in enumerate(x.values)]
    n_workers = workers or os.cpu_count() or 1
    # Small chunks balance the load (a fall ends a point early) without a task per point.
    size = max(1, math.ceil(len(items) / (n_workers * chunks_per_worker)))
    chunks = [items[i:i + size] for i in range(0, len(items), size)]
    own = executor is None
    pool: Executor = (ProcessPoolExecutor(max_workers=n_workers, initializer=init_worker,
                                          initargs=(os.getpid(),))
                      if own else executor)  # type: ignore[assignment]
    points: list[Point | None] = [None] * len(items)
    done = 0
    interrupted = False
    futures: list[Future[list[Point]]] = []
    try:

        futures = [pool.submit(run_chunk, text, source, x.name, y.name, duration_s, chunk,
                               os.getpid()) for chunk in chunks]
        for future in as_completed(futures):
            for p in future.result():
                points[p.index] = p
                done += 1
            if progress is not None:
                progress(done, len(items))
    except KeyboardInterrupt:
        interrupted = True
        if not own:
            for future in futures:
                future.cancel()
    finally:
        if own and interrupted:
            # Not cancelled first: the pool's manager thread, finding its workers gone, fails
            # every pending future itself (and raises on one already cancelled, Python 3.11).
            _end_workers(pool)  # type: ignore[arg-type]
            pool.shutdown(wait=True)
        elif own:
            pool.shutdown(cancel_futures=True)
    bound = None if "torque_limit_nm" in (x.name, y.name) else static_bound_deg(base)
    result = SweepResult(x, y, [p for p in points if p is not None], duration_s, bound,
                         base.plant.ml * base.plant.g, anchor(base, x.name))
    if interrupted:
        raise SweepInterrupted(result, len(items))
    return result


def _end_workers(pool: ProcessPoolExecutor) -> None:
    """Terminate a process pool's workers at once (their running chunks are dropped)."""
    processes = list((getattr(pool, "_processes", None) or {}).values())
    for process in processes:
        process.terminate()
    for process in processes:
        process.join(timeout=5.0)


OUTCOMES: tuple[tuple[str, str], ...] = (
    ("up, unsettled", "#d9d9d9"),
    ("fell", "#404040"),
    ("wheel overspeed", "#d95f02"),
    ("gain refused", "#7570b3"),
    ("other fault", "#e7298a"),
)
"""The categories of a point that is not stable, in code order, with their colours."""


def outcome(p: Point) -> int | None:
    """The index in :data:`OUTCOMES` of an unstable point, None for a stable one."""
    if p.stable:
        return None
    if p.fault is None:
        return 0
    if p.fault.startswith("tilt"):
        return 1
    if p.fault.startswith("wheel speed"):
        return 2
    if p.fault == GAIN_REFUSED:
        return 3
    return 4


def plot_maps(results: Sequence[SweepResult], titles: Sequence[str], path: str | Path,
              suptitle: str | None = None) -> None:
    """Save :func:`map_figure` to ``path``. Needs the ``plot`` extra (matplotlib)."""
    import matplotlib.pyplot as plt

    fig = map_figure(results, titles, suptitle)
    try:
        fig.savefig(path, dpi=110)
    finally:
        plt.close(fig)


def map_figure(results: Sequence[SweepResult], titles: Sequence[str],
               suptitle: str | None = None) -> Any:
    """Heat maps side by side: settling time where stable; elsewhere a colour per
    :data:`OUTCOMES` (unsettled, fell, wheel overspeed, gain refused, other fault), named in a
    legend drawn with the cells' own colours; the static bound asin(τ_max / m̄l g) on a tilt
    axis; axes labelled with units (:data:`LABELS`)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    from matplotlib.colors import BoundaryNorm, ListedColormap
    from matplotlib.patches import Patch

    colours = [c for _, c in OUTCOMES]
    cmap = ListedColormap(colours)
    norm = BoundaryNorm(np.arange(len(OUTCOMES) + 1) - 0.5, len(OUTCOMES))
    fig, axes = plt.subplots(1, len(results), figsize=(5.2 * len(results), 4.6), squeeze=False,
                             constrained_layout=True)
    image = None
    seen: set[int] = set()
    for ax, r, title in zip(axes[0], results, titles):
        xs, ys = np.array(r.x.values), np.array(r.y.values)
        shape = (len(ys), len(xs))
        settle = np.array([p.settling_time_s if p.stable and p.settling_time_s is not None
                           else np.nan for p in r.points]).reshape(shape)
        codes = [outcome(p) for p in r.points]
        seen.update(c for c in codes if c is not None)
        kind = np.array([np.nan if c is None else c for c in codes], dtype=float).reshape(shape)
        ax.pcolormesh(_edges(xs), _edges(ys), kind, cmap=cmap, norm=norm, shading="flat")
        image = ax.pcolormesh(_edges(xs), _edges(ys), settle, cmap="viridis", shading="flat",
                              vmin=0.0, vmax=r.duration_s)
        _bound(ax, r)
        ax.set_xlim(_edges(xs)[[0, -1]])
        ax.set_ylim(_edges(ys)[[0, -1]])
        ax.set_xlabel(LABELS.get(r.x.name, r.x.name))
        ax.set_ylabel(LABELS.get(r.y.name, r.y.name))
        fell, over = codes.count(1), codes.count(2)
        ax.set_title(f"{title}\n{int(r.stable_grid().sum())} stable, {fell} fell, {over} wheel "
                     f"overspeed of {len(r.points)}", fontsize=10)
    if image is not None:
        fig.colorbar(image, ax=list(axes[0]), label="settling time [s] (stable points)")
    if seen:
        fig.legend(handles=[Patch(facecolor=OUTCOMES[i][1], edgecolor="none",
                                  label=OUTCOMES[i][0]) for i in sorted(seen)],
                   loc="outside lower center", ncols=len(seen), fontsize=8, frameon=False)
    if suptitle:
        fig.suptitle(suptitle)
    return fig


def _edges(values: np.ndarray) -> np.ndarray:
    if values.size == 1:
        return np.array([values[0] - 0.5, values[0] + 0.5])
    mid = 0.5 * (values[1:] + values[:-1])
    return np.concatenate([[2 * values[0] - mid[0]], mid, [2 * values[-1] - mid[-1]]])


def _bound(ax: Any, r: SweepResult) -> None:
    """The static bound on the tilt axis: a line, or a curve against the torque limit."""
    names = (r.x.name, r.y.name)
    if "initial_tilt_deg" not in names:
        return
    tilt_is_x = r.x.name == "initial_tilt_deg"
    other = r.y if tilt_is_x else r.x
    if other.name == "torque_limit_nm":
        tau = np.linspace(min(other.values), max(other.values), 200)
        bound = np.degrees(np.arcsin(np.clip(tau / r.gravity_torque_nm, -1.0, 1.0)))
        for sign in (1.0, -1.0):
            xy = (sign * bound, tau) if tilt_is_x else (tau, sign * bound)
            ax.plot(*xy, "r--", lw=1.2, label="asin(τ/m̄l g)" if sign > 0 else None)
    elif r.static_bound_deg is not None:
        for sign in (1.0, -1.0):
            line = ax.axvline if tilt_is_x else ax.axhline
            line(sign * r.static_bound_deg, color="r", ls="--", lw=1.2,
                 label=f"asin(τ/m̄l g) = {r.static_bound_deg:.1f}°" if sign > 0 else None)
    else:
        return
    ax.legend(loc="lower right", fontsize=8)
