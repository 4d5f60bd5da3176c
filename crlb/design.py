"""Survey design by CRLB: (d, h) sweeps of boustrophedon plans (paper §II.D, §III.A).

For a fixed node count (the paper's image budget), every cell (d, h) of a grid
is a plan: its maximum node xy standard deviation (crlb.metrics) and its
coverage area (crlb.survey.plan_area). The best plan under an uncertainty
budget is the one covering the largest area within it; the Pareto front is the
set of plans no other plan beats on both area and uncertainty.

Endurance budgets (`Budget`, the paper's future work): a mission time T at speed
v, or an energy E at power P (T = 3600 E / P), lets the vehicle fly a path of
length v T whatever the spacings; each plan then takes as many images as fit on
it, n = floor(path / d) + 1 (`Budget.nodes`), optionally capped by a storage
limit. The count follows the plans' geometry: n nodes spaced d span (n - 1) d of
path (crlb.survey), the images at both ends of it, so (n - 1) d is the longest
multiple of d within the budget (n = path / d would leave one spacing of the
budget unflown, and n = path / d + 1 is the same rule when d divides the path).
Halving d then doubles n - 1 over the same path, and with (n - 1) d = path the
area L h (k - 1), k = (path + h) / (L + h), depends only on h and the path.

`evaluate_plan` is pure (numbers and a frozen SensorModel in, a frozen record
out), so a sweep can be mapped by any engine (`map_fn=` a
concurrent.futures executor's map, Dask or Ray) without change.
All lengths in metres, standard deviations in metres, areas in m^2.
"""
from __future__ import annotations

import contextlib
import functools
import math
import os
import warnings
from collections.abc import Callable, Iterable, Iterator
from dataclasses import asdict, dataclass
from typing import Literal

import numpy as np

from .fisher import fisher_information
from .graph import planned_graph
from .marginals import SingularInformationError, UnboundedNodesError, memory_estimate
from .metrics import evaluate, footprint_union_area
from .parallel import Mode, ordered_map, start_method
from .sensors import SensorModel
from .survey import boustrophedon, plan_area, resolve_line_length

ProgressFn = Callable[[int, int], None]
MapFn = Callable[[Callable, Iterable], Iterator]


#: Slack on path / d before rounding down (a path that is a whole number of spacings).
_ROUND_SLACK = 1e-9
NODE_RULE = ("n = floor(path / d) + 1 images, the (n - 1) d of path flown the longest multiple of d "
             "within the budget's path, capped by max_images if given")


@dataclass(frozen=True)
class Budget:
    """An endurance budget: the path a vehicle can fly (metres), and what sets it.

    kind : "duration" (duration_s at speed_mps) or "energy" (energy_wh at power_w and speed_mps;
        duration_s = 3600 energy_wh / power_w). path_m = speed_mps * duration_s.
    max_images : storage limit on the images of a plan (None: no limit).
    """

    kind: Literal["duration", "energy"]
    duration_s: float
    speed_mps: float
    energy_wh: float | None = None
    power_w: float | None = None
    max_images: int | None = None

    def __post_init__(self) -> None:
        for name in ("duration_s", "speed_mps"):
            v = getattr(self, name)
            if not (math.isfinite(v) and v > 0):
                raise ValueError(f"Budget.{name} must be positive and finite, got {v!r}")
        if self.kind not in ("duration", "energy"):
            raise ValueError(f"Budget.kind must be 'duration' or 'energy', got {self.kind!r}")
        if self.max_images is not None and (int(self.max_images) != self.max_images or self.max_images < 2):
            raise ValueError(f"Budget.max_images must be an integer of at least 2, got {self.max_images!r}")

    @staticmethod
    def for_duration(duration_s: float, speed_mps: float, max_images: int | None = None) -> Budget:
        """A mission time of duration_s seconds at speed_mps."""
        return Budget("duration", float(duration_s), float(speed_mps), max_images=max_images)

    @staticmethod
    def for_energy(energy_wh: float, power_w: float, speed_mps: float, max_images: int | None = None) -> Budget:
        """energy_wh watt-hours drawn at power_w watts (hotel load and propulsion at speed_mps)."""
        for name, v in (("energy_wh", energy_wh), ("power_w", power_w)):
            if not (math.isfinite(v) and v > 0):
                raise ValueError(f"Budget.{name} must be positive and finite, got {v!r}")
        return Budget("energy", 3600.0 * energy_wh / power_w, float(speed_mps), float(energy_wh), float(power_w),
                      max_images)

    @property
    def path_m(self) -> float:
        """Path length the budget allows, metres."""
        return self.speed_mps * self.duration_s

    def nodes(self, d: float) -> int:
        """Images of a plan spaced d metres along the path (NODE_RULE); below 2 the plan cannot
        be flown."""
        if not (math.isfinite(d) and d > 0):
            raise ValueError(f"spacing d must be positive, got {d!r}")
        n = math.floor(self.path_m / d + _ROUND_SLACK) + 1
        return min(n, self.max_images) if self.max_images is not None else n

    def limited_by(self, d: float) -> str:
        """What sets the image count at spacing d: "path" or "images" (the storage limit)."""
        n = math.floor(self.path_m / d + _ROUND_SLACK) + 1
        return "images" if self.max_images is not None and n > self.max_images else "path"

    def to_dict(self) -> dict:
        return {"kind": self.kind, "duration_s": self.duration_s, "speed_mps": self.speed_mps,
                "energy_wh": self.energy_wh, "power_w": self.power_w, "max_images": self.max_images,
                "path_length_m": self.path_m, "node_rule": NODE_RULE}

    def describe(self) -> str:
        """One line: the budget and the path it allows."""
        what = (f"{self.duration_s:g} s" if self.kind == "duration"
                else f"{self.energy_wh:g} Wh at {self.power_w:g} W ({self.duration_s:g} s)")
        cap = f", at most {self.max_images} images" if self.max_images is not None else ""
        return f"{self.kind} budget {what} at {self.speed_mps:g} m/s: {self.path_m:.4g} m of path{cap}"


@dataclass(frozen=True)
class PlanResult:
    """CRLB and coverage of one boustrophedon plan.

    d, h, line_length: metres; max_std_m, mean_std_m, max_det_std_m: metres
    (NaN when the plan cannot be evaluated, see `status`); area_m2: m^2;
    camera_links: number of predicted camera links; status: "ok",
    "unbounded" (some node not tied to node 0), "singular" (information not
    positive definite) or "infeasible" (no positive trackline length for the
    requested width).
    """

    d: float
    h: float
    nodes: int
    line_length: float
    max_std_m: float
    mean_std_m: float
    max_det_std_m: float
    area_m2: float
    camera_links: int
    status: str = "ok"

    def to_dict(self) -> dict:
        return {k: (None if isinstance(v, float) and not math.isfinite(v) else v)
                for k, v in asdict(self).items()}


def evaluate_plan(d: float, h: float, nodes: int, model: SensorModel,
                  line_length: float | None = None, width: float | None = None) -> PlanResult:
    """CRLB metrics and coverage area of the boustrophedon plan (d, h, nodes, L or width).

    Pure: depends only on its arguments. Lengths in metres.
    """
    nan = float("nan")
    try:
        L = resolve_line_length(d, h, nodes, line_length, width)
    except ValueError:
        if width is None:
            raise
        return PlanResult(d, h, nodes, nan, nan, nan, nan, nan, 0, "infeasible")
    states = boustrophedon(d, h, nodes, line_length=L)
    graph = planned_graph(states, model)
    area = plan_area(d, h, nodes, L)
    try:
        ev = evaluate(graph, model, headings=False)   # only xy metrics here
    except UnboundedNodesError:
        return PlanResult(d, h, nodes, L, nan, nan, nan, area, len(graph.camera_links), "unbounded")
    except SingularInformationError:
        return PlanResult(d, h, nodes, L, nan, nan, nan, area, len(graph.camera_links), "singular")
    return PlanResult(float(d), float(h), int(nodes), float(L), ev.max_std_m, ev.mean_std_m,
                      ev.max_det_std_m, area, len(graph.camera_links))


@dataclass
class SweepResult:
    """A (d, h) sweep. Arrays are (len(h), len(d)): rows h, columns d.

    d, h: grid values, metres. max_std_m, max_det_std_m, mean_std_m: metres (NaN
    where a plan could not be evaluated); area_m2: m^2; camera_links: counts.
    nodes: the fixed node count, or None for a sweep under an endurance `budget`,
    whose plans have `node_counts` images (per column d).
    """

    d: np.ndarray
    h: np.ndarray
    nodes: int | None
    line_length: float | None
    width: float | None
    model: SensorModel
    max_std_m: np.ndarray
    max_det_std_m: np.ndarray
    mean_std_m: np.ndarray
    area_m2: np.ndarray
    camera_links: np.ndarray
    status: np.ndarray
    budget: Budget | None = None

    @property
    def node_counts(self) -> np.ndarray:
        """(len(h), len(d)) images of each plan: the fixed count, or the budget's per d."""
        if self.budget is None:
            return np.full((len(self.h), len(self.d)), int(self.nodes or 0), dtype=np.int64)
        row = np.array([self.budget.nodes(float(d)) for d in self.d], dtype=np.int64)
        return np.broadcast_to(row, (len(self.h), len(self.d))).copy()

    def plan(self, i_h: int, i_d: int) -> PlanResult:
        """The plan of cell (row i_h, column i_d)."""
        n = int(self.node_counts[i_h, i_d])
        L = self.line_length if self.line_length is not None else float("nan")
        if self.width is not None:
            try:
                L = resolve_line_length(self.d[i_d], self.h[i_h], n, None, self.width)
            except ValueError:
                L = float("nan")
        return PlanResult(float(self.d[i_d]), float(self.h[i_h]), n, float(L),
                          float(self.max_std_m[i_h, i_d]), float(self.mean_std_m[i_h, i_d]),
                          float(self.max_det_std_m[i_h, i_d]), float(self.area_m2[i_h, i_d]),
                          int(self.camera_links[i_h, i_d]), str(self.status[i_h, i_d]))


def _cell(dhn: tuple[float, float, int], model: SensorModel, line_length: float | None,
          width: float | None) -> PlanResult:
    d, h, n = dhn
    if n < 2:       # an endurance budget too short for two images at this spacing
        nan = float("nan")
        return PlanResult(d, h, n, nan, nan, nan, nan, nan, 0, "infeasible")
    return evaluate_plan(d, h, n, model, line_length=line_length, width=width)


def sweep(d_values: Iterable[float], h_values: Iterable[float], nodes: int | None, model: SensorModel,
          line_length: float | None = None, width: float | None = None,
          progress: ProgressFn | None = None, map_fn: MapFn | None = None,
          budget: Budget | None = None) -> SweepResult:
    """Evaluate every (d, h) plan of the grid at a fixed node count, or under an endurance
    `budget` (nodes None): each plan then has budget.nodes(d) images.

    progress(done, total) is called after each cell. map_fn(func, cells) maps
    the pure per-cell function (default: the builtin map, in this process);
    pass e.g. `process_map(jobs)` or `ProcessPoolExecutor().map` to use several
    cores. It must yield results in input order. Every cell uses the same
    marginals engine as `crlb.node_covariances` (positions only). If map_fn has
    a `fit_memory(bytes_per_cell)` method (`process_map`'s has), it is told the
    estimated memory of the densest cell first, so that parallel workers do not
    each hold a factorisation that would not fit together.
    """
    d = np.asarray(list(d_values), dtype=float)
    h = np.asarray(list(h_values), dtype=float)
    if d.size == 0 or h.size == 0:
        raise ValueError("the (d, h) grid is empty")
    if np.any(d <= 0) or np.any(h <= 0):
        raise ValueError("spacings d and h must be positive")
    if (nodes is None) == (budget is None):
        raise ValueError("give exactly one of nodes and budget")
    if nodes is not None and nodes < 2:
        raise ValueError(f"nodes must be at least 2, got {nodes!r}")
    counts = [budget.nodes(float(dv)) for dv in d] if budget is not None else [int(nodes or 0)] * len(d)
    if width is None:      # fail early on a bad trackline length, not inside every cell
        resolve_line_length(float(d[0]), float(h[0]), max(counts[0], 2), line_length, None)
    elif line_length is not None:
        raise ValueError("give exactly one of line_length and width")
    cells = [(float(dv), float(hv), n) for hv in h for dv, n in zip(d, counts)]   # rows h, columns d
    func = functools.partial(_cell, model=model, line_length=line_length, width=width)
    fit = getattr(map_fn, "fit_memory", None)
    if fit is not None and getattr(map_fn, "jobs", 1) > 1 and max(counts) >= 2:
        # the densest cell (smallest d and h, most images) may not be evaluable: then there
        # is nothing to size by
        with contextlib.suppress(ValueError, UnboundedNodesError, SingularInformationError):
            fit(cell_memory_bytes(d, h, max(counts), model, line_length, width))
    results = []
    mapper = map if map_fn is None else map_fn
    total = len(cells)
    for k, r in enumerate(mapper(func, cells)):
        results.append(r)
        if progress is not None:
            progress(k + 1, total)
    shape = (len(h), len(d))

    def grid(attr: str, dtype: type = float) -> np.ndarray:
        return np.array([getattr(r, attr) for r in results], dtype=dtype).reshape(shape)

    return SweepResult(d, h, None if nodes is None else int(nodes), line_length, width, model, grid("max_std_m"),
                       grid("max_det_std_m"), grid("mean_std_m"), grid("area_m2"),
                       grid("camera_links", int), grid("status", object), budget)


def best_plan(result: SweepResult, max_std: float, margin: int = 0) -> PlanResult | None:
    """The plan with the largest area whose max std is <= max_std metres (None if none).

    Ties in area go to the lower max std. With margin = m > 0, every plan within
    m grid steps (in d and in h) must be within the budget too: near C_thresh the
    surface is rough and an isolated cell is a fragile choice, since the vehicle
    never flies the plan exactly. Grid edges do not count against a cell.
    """
    ok = np.isfinite(result.max_std_m) & (result.max_std_m <= max_std) & np.isfinite(result.area_m2)
    if margin > 0:
        from scipy.ndimage import minimum_filter

        ok = minimum_filter(ok.astype(np.uint8), size=2 * int(margin) + 1, mode="nearest").astype(bool)
    if not ok.any():
        return None
    area = np.where(ok, result.area_m2, -np.inf)
    best = np.flatnonzero(area == area.max())
    k = best[np.argmin(result.max_std_m.ravel()[best])]
    return result.plan(*np.unravel_index(k, area.shape))


def pareto_front(result: SweepResult) -> list[PlanResult]:
    """Plans not dominated in (larger area, lower max std), by increasing area.

    A plan is dominated when another covers at least as much area with at most
    its max std, and is strictly better in one of them.
    """
    std = result.max_std_m.ravel()
    area = result.area_m2.ravel()
    valid = np.flatnonzero(np.isfinite(std) & np.isfinite(area))
    # Largest area first, then lowest std: a plan is on the front iff its std is
    # below every std seen so far (those all have at least its area).
    order = valid[np.lexsort((std[valid], -area[valid]))]
    front = []
    best = np.inf
    for k in order:
        if std[k] < best:
            front.append(k)
            best = std[k]
    return [result.plan(*np.unravel_index(k, result.area_m2.shape)) for k in reversed(front)]


_BLAS_THREAD_VARS = ("OPENBLAS_NUM_THREADS", "OMP_NUM_THREADS", "MKL_NUM_THREADS")


def cell_memory_bytes(d_values: Iterable[float], h_values: Iterable[float], nodes: int, model: SensorModel,
                      line_length: float | None = None, width: float | None = None) -> float:
    """Estimated peak memory of evaluating one cell of a sweep, bytes.

    The densest plan of the grid (smallest d and h: the most camera links) is built
    and its marginals planned by the same engine (`crlb.marginals.memory_estimate`:
    J, its node blocks and the stored factor). Costs one graph and one ordering.
    """
    d, h = float(min(d_values)), float(min(h_values))
    L = resolve_line_length(d, h, nodes, line_length, width)
    graph = planned_graph(boustrophedon(d, h, nodes, line_length=L), model)
    return float(memory_estimate(fisher_information(graph, model), headings=False))


def _available_bytes() -> float:
    """MemAvailable of /proc/meminfo (Linux), else physical memory, bytes."""
    try:
        with open("/proc/meminfo") as f:
            for line in f:
                if line.startswith("MemAvailable:"):
                    return float(line.split()[1]) * 1024.0
    except OSError:
        pass
    try:
        return float(os.sysconf("SC_PHYS_PAGES") * os.sysconf("SC_PAGE_SIZE"))
    except (ValueError, OSError, AttributeError):
        return float("inf")


def _apply_chunk(func: Callable, chunk: list) -> list:
    return [func(c) for c in chunk]


class ProcessMap:
    """A `map_fn` for `sweep` over `parallel` worker processes (`crlb.parallel.ordered_map`,
    started by `mode`), results in input order, chunks of `chunksize` cells per task.

    Each worker holds one cell's factorisation at a time; `fit_memory` lowers `parallel` so
    that `parallel` of them fit the available memory (a sweep of large plans then runs with
    fewer workers instead of swapping or being killed). If the workers break (one killed for
    its memory), the remaining cells are evaluated in this process, with a warning.
    """

    def __init__(self, jobs: int, chunksize: int, mode: Mode = "spawn"):
        self.jobs = jobs
        self.parallel = jobs
        self.chunksize = max(1, int(chunksize))
        self.mode: Mode = mode

    def fit_memory(self, bytes_per_cell: float, available: float | None = None) -> int:
        """Cap the workers in flight to what fits 80% of the available memory; returns it."""
        avail = _available_bytes() if available is None else float(available)
        fit = int(0.8 * avail // max(bytes_per_cell, 1.0))
        self.parallel = max(1, min(self.jobs, fit))
        if self.parallel < self.jobs:
            warnings.warn(f"sweep: one cell needs about {bytes_per_cell / 2 ** 30:.1f} GiB and "
                          f"{avail / 2 ** 30:.1f} GiB are available: running {self.parallel} worker(s) "
                          f"at a time instead of {self.jobs}", RuntimeWarning, stacklevel=3)
        return self.parallel

    def __call__(self, func: Callable, cells: Iterable) -> Iterator:
        """func over cells, in input order. Every chunk is queued at once (cells and their
        results are small: what binds is the workers, one factorisation each), so a worker
        takes the next chunk as soon as it is free: cells differ in cost by 30x (1,113 to
        38,544 camera links over the demo grid), and a worker that waited for the oldest chunk
        would idle behind it (40 x 40 sweep, 2 workers: 24.7 s for 42 CPU s of work)."""
        cells = list(cells)
        chunks = [cells[i:i + self.chunksize] for i in range(0, len(cells), self.chunksize)]
        for results in ordered_map(functools.partial(_apply_chunk, func), chunks, self.mode, self.parallel,
                                   window=max(1, len(chunks)), label="sweep"):
            yield from results


@contextlib.contextmanager
def process_map(jobs: int, chunksize: int = 4) -> Iterator[ProcessMap]:
    """A `map_fn` for `sweep` that runs cells in `jobs` worker processes.

    Workers are spawned (not forked) with single-threaded BLAS: with one process
    per core, multi-threaded BLAS in each would oversubscribe the cores. The
    variables are set only while the context lasts (the workers start in it); this
    process's BLAS, already loaded, is unaffected. `sweep` calls its `fit_memory`
    with the estimated memory of one cell, so that the workers' factorisations fit
    in memory together. Where no process may be spawned (a main script without an
    `if __name__ == "__main__":` guard, a daemonic process: `crlb.parallel.start_method`)
    the cells run in this process, with a warning. On a cluster, pass Dask's or Ray's
    map to `sweep` instead.
    """
    if jobs < 1:
        raise ValueError(f"jobs must be at least 1, got {jobs!r}")
    mode: Mode = "spawn"
    if start_method(fork_safe=False) is None:
        warnings.warn("sweep: worker processes cannot be started from this process (a daemonic process, or a "
                      "main script without an `if __name__ == \"__main__\":` guard, which every spawned "
                      "worker would run again): the cells run in this process", RuntimeWarning, stacklevel=3)
        mode = "inline"
    saved = {k: os.environ.get(k) for k in _BLAS_THREAD_VARS}
    os.environ.update({k: "1" for k in _BLAS_THREAD_VARS})
    try:
        yield ProcessMap(jobs, chunksize, mode)
    finally:
        for k, v in saved.items():
            if v is None:
                os.environ.pop(k, None)
            else:
                os.environ[k] = v


def plan_at(result: SweepResult, d: float, h: float, model: SensorModel,
            line_length: float | None = None, width: float | None = None) -> PlanResult:
    """The plan (d, h) metres: the sweep's cell when it is on the grid, else evaluated (with the
    sweep's node count, or its budget's at d)."""
    i = np.flatnonzero(np.isclose(result.h, h, rtol=0, atol=1e-9))
    j = np.flatnonzero(np.isclose(result.d, d, rtol=0, atol=1e-9))
    if i.size and j.size:
        return result.plan(int(i[0]), int(j[0]))
    n = result.budget.nodes(d) if result.budget is not None else int(result.nodes or 0)
    return _cell((float(d), float(h), n), model, line_length, width)


def footprint_area_m2(plan: PlanResult, model: SensorModel) -> float:
    """Area (m^2) of the union of the plan's camera footprints: the general definition used for
    flown surveys (crlb.metrics), to compare a plan with them. NaN for an infeasible plan."""
    if not math.isfinite(plan.line_length) or plan.nodes < 2:
        return float("nan")
    states = boustrophedon(plan.d, plan.h, plan.nodes, line_length=plan.line_length)
    return footprint_union_area(states[:, :2], model.c_thresh)
