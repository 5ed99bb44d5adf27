"""The autonomous-racing motion-prediction dataset: windows, sensor noise, splits, cache, card and CLI.

    from benchmarks.dataset import DatasetConfig, load_dataset

    ds = load_dataset()                              # the paper-size default grid (cached after one call)
    ds.history, ds.future, ds.context, ds.meta       # (N, 10, 5), (N, 60, 4), (N, 6), dict of (N,) arrays
    parts = ds.split("id", seed=0)                   # {"train", "val", "test"} -> index arrays
    train = ds.subset(parts["train"])
    noisy = ds.history_noisy(seed=3)                 # sigma = 0.01 on x, y, theta, v, drawn from the seed
    print(ds.card())

`python -m benchmarks.dataset [--track NAME_OR_PATH] [--out DIR] [--laps L] [--split id|ood] [--rebuild]`
generates (or loads) a dataset, shows progress and prints its card.

Samples (PCMP paper, "Dataset"): every trace of the scenario grid (`benchmarks.scenarios`) is cut into input
windows of `history` = l steps, one every `stride` steps; the target is the next `horizon` = n steps. Window k
of a trace covers input steps [stride k, stride k + l) and target steps [stride k + l, stride k + l + n); a
trace of T states gives floor((T - l - n) / stride) + 1 windows. The defaults (l = 10, stride = 10, so the
inputs do not overlap, n = 60, dt = 0.01 s, the curvature distances) are `f1race_env.layout.SAMPLE_LAYOUT`.

Defaults: 4 lines x 2 controllers x 3 speed factors on the built-in "speedway" (430 m), 2.8 laps per trace:
about 43,270 samples against the paper's 43,358 (its per-combination counts run from 1,431 to 2,149; ours
from 1,522 to 2,070). The paper drove two laps of Spielberg that took about 79 s each at speed factor 1; a
speedway lap takes about 55 s, so 2.8 laps record about as long. Each car starts on its line at s = 0 at its
scaled profile speed (no standing start), so every sample is racing.

Arrays (float32 by default, `dtype=np.float64` on request; all C-contiguous):
- `history` (N, l, 5): x, y (m), theta (rad, continuous along the trace, never wrapped), v (m/s), d (lateral
  offset from the track centerline, m, positive left) of each input step.
- `future` (N, n, 4): x, y, theta, v of the next n steps.
- `context` (N, K + 1): track centerline curvature (1/m, + left) at `curvature_distances` (m of centerline
  arc length) ahead of the last input point, then the Frenet s (m) of that point
  (`f1race_env.history.prediction_context`).
- `meta`: dict of (N,) arrays: "track", "line", "driver" (str), "speed" (float64 speed factor), "trace"
  (int64 trace number in this dataset), "start" (int64 index of the first input step in its trace),
  "window" (int64 window number k in its trace), "sample_id" (int64 position in the dataset first loaded,
  kept by `subset`; it seeds the noise).

Sensor noise (paper: N(0, 0.01) on position and velocity): `history_noisy(seed, sigma)` adds Gaussian noise
of standard deviation sigma (default `config.noise_sigma` = 0.01) to x, y, theta and v of every input step,
drawn at read time from `numpy.random.default_rng(seed)`; the lateral offset d and the context stay clean,
the clean data stays on disk once, and a sample's noise depends only on (seed, sample_id), so a subset sees
the same draw as the full set. The authors also perturb the "last pose" handed to the model separately;
here the last pose is the last row of the noisy history (`last_pose(seed)`), one draw, so a predictor
starts from the pose it was shown. Average over noise seeds (the paper uses 30) with `noisy(seed)` views.

Splits (`RacingDataset.split`), all stratified by trace (every trace is divided in the same proportions, so
every (line, driver, speed) stratum appears in every split at about 80 / 10 / 10):
- "id": train / val (calibration and validation) / test = 80 / 10 / 10 of every trace.
- "ood" (paper): the centerline offsets (center, left, right) are split 80 / 10 / 10 into train / val /
  test_id; "test" holds every race-line sample.
- "tracks": samples of `test_tracks` form "test"; the other tracks are split into train / val / test_id.
Modes: "blocks" (default) cuts every trace into `blocks_per_trace` contiguous blocks of windows and deals
them to the splits; where blocks of different splits meet, the windows whose 70-step span (input and
target) would overlap a window of the other split are dropped (6 windows with the defaults; they come off
the train side). Guarantee: no recorded step of a trace is used (as input or target) by samples of two
different splits. "interleaved" (the paper) deals single windows at random and uses every sample; it only
guarantees that inputs of different splits never share a step (targets of window k overlap the inputs of
windows k+1 .. k+6 of the same trace, which may sit in another split).

Cache: `<cache dir>/<track>-<key>.npz` (uncompressed, no pickle) with a JSON sidecar (config, key, content
hash, counts, versions), written atomically (temp file + os.replace). The key is a sha256 of the generating
config: track identity (spec, name and a hash of the centerline data), grid, laps, windowing, curvature
distances, and a fingerprint of the simulator and dataset sources (an edited simulator rebuilds the data).
A sidecar that does not match the key, or an archive that cannot be read or whose content hash (sha256 of
every array, stored in the sidecar) differs, is reported with a `DatasetCacheWarning` (and on stderr) and
rebuilt, never used. Two processes that need the same entry do not both build it: the entry is built
under a file lock (`benchmarks.cache.entry_lock`), so the second waits and reads it. The cache dir is
`$F1RACE_CACHE_DIR/datasets` if that variable is set, else `~/.cache/f1race/datasets`; `cache_dir=` (CLI
`--out`) overrides both.

Modules: this one holds the config, the `RacingDataset`, loading and the CLI; `benchmarks.windows` cuts
traces into samples, `benchmarks.noise` draws the sensor noise, `benchmarks.splits` assigns samples to
splits, `benchmarks.cache` keys, writes and checks cache entries, `benchmarks.card` renders the card and
`benchmarks.scenarios` simulates the grid. Their public names are re-exported here.
"""

from __future__ import annotations

import argparse
import dataclasses
import hashlib
import os
import sys
import time
import warnings
from collections.abc import Sequence
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from benchmarks.cache import (  # noqa: F401 (re-exported)
    CACHE_ENV,
    FORMAT_VERSION,
    DatasetCacheWarning,
    cache_files,
    config_key,
    content_hash,
    default_cache_dir,
    entry_lock,
    entry_locked,
    read_cache,
    write_cache,
)
from benchmarks.card import render_card, table_order
from benchmarks.noise import NOISY_FEATURES, add_noise, sensor_noise  # noqa: F401 (re-exported)
from benchmarks.scenarios import (  # noqa: F401 (re-exported)
    SPEED_FACTORS,
    D,
    S,
    Traces,
    code_fingerprint,
    resolve_track,
    scenario_grid,
    simulate_grid,
    track_identity,
)
from benchmarks.splits import SPLIT_KINDS, SPLIT_MODES, split_dataset  # noqa: F401 (re-exported)
from benchmarks.windows import (  # noqa: F401 (re-exported)
    FUTURE_FEATURES,
    HISTORY_FEATURES,
    sample_arrays,
    stored_arrays,
    window_starts,
)
from f1race_env.controllers import DRIVER_KINDS
from f1race_env.layout import SAMPLE_LAYOUT
from f1race_env.racelines import DEFAULT_OFFSET, RACELINE_KINDS, load_raceline
from f1race_env.sim import check_dt
from f1race_env.track import Track
from f1race_env.validation import check_int
from f1race_env.vehicle import VehicleParams

#: Default track and laps: chosen so the default grid has about the paper's 43,358 samples (see the card).
DEFAULT_TRACK = "speedway"
DEFAULT_LAPS = 2.8
DEFAULT_CURVATURE_DISTANCES = SAMPLE_LAYOUT.curvature_distances

_generations = 0


def generation_count() -> int:
    """How many datasets this process has simulated (a cache hit does not count)."""
    return _generations


# --- configuration -----------------------------------------------------------------------------------


@dataclass(frozen=True)
class DatasetConfig:
    """Everything that defines a dataset. All but `noise_sigma` (applied at read time) enter the cache key.

    Args:
        track: built-in name, F1TENTH centerline CSV path, ``"generated-<seed>"`` or a `Track`.
        laps: centerline laps driven per trace (a fraction is allowed, e.g. for short test grids).
        duration: seconds recorded per trace; when set it replaces `laps`, so the dataset's size does not
            depend on the track's length (`for_samples` picks it for a target sample count).
        raceline: an F1TENTH race-line CSV (e.g. `<Name>_raceline.csv` of the racetracks collection) driven as
            the "race" line instead of the minimum-curvature line; its content enters the cache key.
        lines, drivers, speeds: the scenario grid (race line kinds, controller kinds, speed factors).
        history, horizon, stride: input steps, target steps, and steps between window starts.
        curvature_distances: metres ahead of the last input point at which the context samples curvature.
        dt: control period (s); 0.01 records at 100 Hz. At most the simulator's limit (`f1race_env.sim.check_dt`:
            0.1 s for the F1TENTH car).
        integrator: "rk4" or "euler".
        offset: distance (m) of the left and right lines from the centerline.
        noise_sigma: default standard deviation of the read-time sensor noise.
    """

    track: str | Track = DEFAULT_TRACK
    laps: float = DEFAULT_LAPS
    lines: tuple[str, ...] = RACELINE_KINDS
    drivers: tuple[str, ...] = DRIVER_KINDS
    speeds: tuple[float, ...] = SPEED_FACTORS
    history: int = SAMPLE_LAYOUT.history
    horizon: int = SAMPLE_LAYOUT.horizon
    stride: int = SAMPLE_LAYOUT.stride
    curvature_distances: tuple[float, ...] = DEFAULT_CURVATURE_DISTANCES
    dt: float = SAMPLE_LAYOUT.dt
    integrator: str = "rk4"
    offset: float = DEFAULT_OFFSET
    noise_sigma: float = 0.01
    duration: float | None = None
    raceline: str | None = None

    def __post_init__(self):
        if not isinstance(self.track, str | os.PathLike | Track):
            raise TypeError(f"track must be a name, a path or a Track, got {type(self.track).__name__}")
        if isinstance(self.track, os.PathLike):
            object.__setattr__(self, "track", os.fspath(self.track))
        for name in ("lines", "drivers"):
            object.__setattr__(self, name, tuple(str(v) for v in getattr(self, name)))
        for name in ("speeds", "curvature_distances"):
            object.__setattr__(self, name, tuple(float(v) for v in getattr(self, name)))
        scenario_grid(self.lines, self.drivers, self.speeds)  # validates the grid
        for name in ("history", "horizon", "stride"):
            object.__setattr__(self, name, check_int(name, getattr(self, name), 1))
        if not (np.isfinite(self.laps) and self.laps > 0):
            raise ValueError(f"laps must be a finite number > 0, got {self.laps!r}")
        if self.raceline is not None:
            if not isinstance(self.raceline, str | os.PathLike) or not Path(self.raceline).is_file():
                raise ValueError(f"raceline must be the path of a race-line CSV file, got {self.raceline!r}")
            object.__setattr__(self, "raceline", os.fspath(self.raceline))
        if self.duration is not None:
            if isinstance(self.duration, bool) or not (np.isfinite(self.duration) and self.duration > 0):
                raise ValueError(f"duration must be a number of seconds > 0 or None, got {self.duration!r}")
            object.__setattr__(self, "duration", float(self.duration))
        object.__setattr__(self, "dt", check_dt(self.dt, VehicleParams()))  # the simulator's own limits
        if self.integrator not in ("rk4", "euler"):
            raise ValueError(f"integrator must be 'rk4' or 'euler', got {self.integrator!r}")
        if not (np.isfinite(self.offset) and self.offset >= 0):
            raise ValueError(f"offset must be a distance >= 0, got {self.offset!r}")
        if not (np.isfinite(self.noise_sigma) and self.noise_sigma >= 0):
            raise ValueError(f"noise_sigma must be >= 0, got {self.noise_sigma!r}")
        if not all(np.isfinite(d) and d >= 0 for d in self.curvature_distances):
            raise ValueError(f"curvature_distances must be finite and >= 0, got {self.curvature_distances}")

    def replace(self, **changes) -> DatasetConfig:
        """A copy with some fields changed."""
        return dataclasses.replace(self, **changes)

    @property
    def n_traces(self) -> int:
        return len(self.lines) * len(self.drivers) * len(self.speeds)

    def for_samples(self, samples: int) -> DatasetConfig:
        """A copy that records a fixed duration per trace, chosen so the grid yields `samples` windows
        (rounded down to a whole number of windows per trace), whatever the track's length."""
        per_trace = check_int("samples (at least the number of traces)", samples, self.n_traces) // self.n_traces
        steps = (per_trace - 1) * self.stride + self.history + self.horizon - 1  # states after the first
        return self.replace(duration=round(steps * self.dt, 9))

    def generation_dict(self, track: Track | None = None) -> dict:
        """The JSON-able config that the cache key hashes (track identity resolved, noise excluded)."""
        track = resolve_track(self.track) if track is None else track
        return {
            "format_version": FORMAT_VERSION,
            "track": track_identity(self.track, track),
            "laps": float(self.laps),
            **({} if self.duration is None else {"duration": self.duration}),
            **({} if self.raceline is None else {"raceline": _file_hash(self.raceline)}),
            "lines": list(self.lines),
            "drivers": list(self.drivers),
            "speeds": list(self.speeds),
            "history": self.history,
            "horizon": self.horizon,
            "stride": self.stride,
            "curvature_distances": list(self.curvature_distances),
            "dt": float(self.dt),
            "integrator": self.integrator,
            "offset": float(self.offset),
            "code": code_fingerprint(),
        }


def _file_hash(path: str) -> str:
    return hashlib.sha256(Path(path).read_bytes()).hexdigest()


# --- the dataset -------------------------------------------------------------------------------------


@dataclass(eq=False)
class RacingDataset:
    """Windows of recorded racing traces: clean inputs, targets, context and metadata (see module doc).

    Attributes:
        history: (N, l, 5) [x, y, theta, v, d] of the input steps (clean; noisy in a `noisy()` view).
        future: (N, n, 4) [x, y, theta, v] of the target steps.
        context: (N, K + 1) curvature ahead at `config.curvature_distances`, then the Frenet s.
        meta: dict of (N,) arrays ("track", "line", "driver", "speed", "trace", "start", "window",
            "sample_id").
        traces: (T_total, 6) float64 recorded states of all traces (`TRACE_COLUMNS`), shared by subsets.
        trace_offsets: (n_traces + 1,) int64 rows of each trace in `traces`.
        trace_meta: dict of (n_traces,) arrays ("track", "line", "driver", "speed", "length").
        config: the `DatasetConfig` (the first one for a concatenation of tracks).
        source: "generated" or "cache".
        key: the cache key ("+"-joined for a concatenation).
        cache_path: the .npz file, if cached.
    """

    history: np.ndarray
    future: np.ndarray
    context: np.ndarray
    meta: dict[str, np.ndarray]
    traces: np.ndarray
    trace_offsets: np.ndarray
    trace_meta: dict[str, np.ndarray]
    config: DatasetConfig
    source: str = "generated"
    key: str = ""
    cache_path: Path | None = None
    lap_times: np.ndarray | None = field(default=None, repr=False)
    noise_seed: int | None = None
    _base_size: int = -1
    _clean_history: np.ndarray | None = field(default=None, repr=False)

    def __post_init__(self):
        if self._base_size < 0:
            self._base_size = len(self.history)
        if self._clean_history is None:
            self._clean_history = self.history

    def __len__(self) -> int:
        return len(self.history)

    def __repr__(self) -> str:
        tracks = ", ".join(sorted(set(self.trace_meta["track"].tolist())))
        noise = "" if self.noise_seed is None else f", noise seed {self.noise_seed}"
        return f"RacingDataset({len(self)} samples, {self.n_traces} traces on {tracks}{noise}, {self.source})"

    @property
    def n_traces(self) -> int:
        return len(self.trace_offsets) - 1

    def trace(self, i: int) -> np.ndarray:
        """(T_i, 6) recorded states of trace i: columns x, y, theta, v, d, s."""
        return self.traces[self.trace_offsets[i] : self.trace_offsets[i + 1]]

    @property
    def tracks(self) -> list[str]:
        """Names of the tracks in the dataset, in order of first appearance."""
        return list(dict.fromkeys(self.trace_meta["track"].tolist()))

    # --- noise -----------------------------------------------------------------------------------
    def noise(self, seed: int, sigma: float | None = None) -> np.ndarray:
        """(N, l, 4) float64 Gaussian noise on the inputs' x, y, theta, v, from (seed, sample_id)."""
        sigma = self.config.noise_sigma if sigma is None else sigma
        return sensor_noise(seed, sigma, self.meta["sample_id"], self._base_size, self.history.shape[1])

    def history_noisy(self, seed: int, sigma: float | None = None) -> np.ndarray:
        """The clean history plus `noise(seed, sigma)` on x, y, theta, v (d untouched), same dtype."""
        return add_noise(self._clean_history, self.noise(seed, sigma))

    def noisy(self, seed: int, sigma: float | None = None) -> RacingDataset:
        """A view whose `history` carries the noise of `seed` (future, context and meta are shared)."""
        view = dataclasses.replace(self, history=self.history_noisy(seed, sigma), noise_seed=int(seed))
        view._clean_history = self._clean_history
        return view

    def last_pose(self, seed: int | None = None, sigma: float | None = None) -> np.ndarray:
        """(N, 4) pose the prediction starts from: the last history row (noisy when `seed` is given)."""
        history = self.history if seed is None else self.history_noisy(seed, sigma)
        return np.ascontiguousarray(history[:, -1, :4])

    # --- subsets ---------------------------------------------------------------------------------
    def subset(self, indices: np.ndarray | Sequence[int]) -> RacingDataset:
        """The samples at `indices` (int positions or a boolean mask); traces are shared, not copied."""
        idx = np.asarray(indices)
        if idx.dtype == np.bool_:
            if idx.shape != (len(self),):
                raise ValueError(f"a boolean mask must have shape ({len(self)},), got {idx.shape}")
            idx = np.flatnonzero(idx)
        elif idx.size and not np.issubdtype(idx.dtype, np.integer):
            raise TypeError(f"indices must be integers or a boolean mask, got dtype {idx.dtype}")
        idx = idx.astype(np.int64).reshape(-1)
        if idx.size and (idx.min() < -len(self) or idx.max() >= len(self)):
            raise IndexError(f"indices out of range for a dataset of {len(self)} samples")
        sub = dataclasses.replace(
            self,
            history=np.ascontiguousarray(self.history[idx]),
            future=np.ascontiguousarray(self.future[idx]),
            context=np.ascontiguousarray(self.context[idx]),
            meta={k: v[idx] for k, v in self.meta.items()},
        )
        if self._clean_history is not self.history:  # a noisy view: keep its clean history in step
            sub._clean_history = np.ascontiguousarray(self._clean_history[idx])
        else:
            sub._clean_history = sub.history
        return sub

    def strata(self) -> tuple[np.ndarray, list[tuple]]:
        """(N,) stratum number of every sample and the strata as (track, line, driver, speed), table order."""
        keys = list(zip(*(self.meta[k].tolist() for k in ("track", "line", "driver", "speed")), strict=True))
        order = table_order(self.trace_meta)
        labels = sorted(set(keys), key=lambda k: order.get(k, (len(order), k)))
        number = {k: i for i, k in enumerate(labels)}
        return np.array([number[k] for k in keys], dtype=np.int64), labels

    # --- splits ----------------------------------------------------------------------------------
    split = split_dataset  # ds.split(kind, seed, *, mode, ...): defined and documented in benchmarks.splits

    # --- the card --------------------------------------------------------------------------------
    def card(self, splits: dict[str, np.ndarray] | None = None, title: str | None = None) -> str:
        """The dataset card: samples per line x driver x speed and split, in the layout of the paper's table.

        `splits` defaults to `split("id", seed=0)` (blocks mode).
        """
        if splits is None:
            splits = self.split("id", seed=0)
        return render_card(self, splits, title)


# --- loading -------------------------------------------------------------------------------------


def load_dataset(
    config: DatasetConfig | None = None,
    *,
    cache_dir: str | os.PathLike | None = None,
    use_cache: bool = True,
    rebuild: bool = False,
    progress: bool = False,
    dtype=np.float32,
    timings: dict | None = None,
    **overrides,
) -> RacingDataset:
    """Load the dataset of `config` from the cache, or simulate it (and cache it).

    Args:
        config: the `DatasetConfig` (default: the paper-size grid); keyword `overrides` replace its fields,
            e.g. `load_dataset(track="chicane", laps=1.0)`.
        cache_dir: where the cache lives (default `default_cache_dir()`).
        use_cache: False to neither read nor write the cache.
        rebuild: regenerate and overwrite even if a valid entry exists.
        progress: show progress (tqdm) while simulating.
        dtype: float dtype of history, future and context (traces stay float64).
        timings: if given, filled with wall-clock seconds per stage.
    """
    global _generations
    config = (config or DatasetConfig()).replace(**overrides) if overrides else (config or DatasetConfig())
    dtype = np.dtype(dtype)
    if dtype.kind != "f":
        raise ValueError(f"dtype must be a float dtype, got {dtype}")
    t0 = time.perf_counter()
    track = resolve_track(config.track)
    generation = config.generation_dict(track)
    key = config_key(generation)
    npz, sidecar = cache_files(key, track.name, cache_dir)
    if use_cache and not entry_locked(npz):  # one process builds an entry; another waits, then reads it
        with entry_lock(npz):
            return load_dataset(
                config, cache_dir=cache_dir, rebuild=rebuild, progress=progress, dtype=dtype, timings=timings
            )
    if use_cache and not rebuild:
        arrays, problem = read_cache(npz, sidecar, generation, key)
        if arrays is not None:
            if timings is not None:
                timings["read"] = time.perf_counter() - t0
            return RacingDataset(
                **sample_arrays(arrays, config, track.name, dtype),
                config=config,
                source="cache",
                key=key,
                cache_path=npz,
            )
        if problem is not None:
            message = f"dataset cache entry unusable, rebuilding: {problem}"
            warnings.warn(message, DatasetCacheWarning, stacklevel=3)  # the caller of the locked call
            print(message, file=sys.stderr)
    if progress:
        n_traces = len(config.lines) * len(config.drivers) * len(config.speeds)
        length = f"{config.laps:g} laps" if config.duration is None else f"{config.duration:g} s"
        print(f"generating dataset {key} on {track!r}: {n_traces} traces of {length}", file=sys.stderr, flush=True)
    stage: dict = {}
    traces = simulate_grid(
        track,
        scenario_grid(config.lines, config.drivers, config.speeds),
        laps=config.laps,
        duration=config.duration,
        race_line=None if config.raceline is None else load_raceline(config.raceline, track, name="race"),
        dt=config.dt,
        integrator=config.integrator,
        offset=config.offset,
        progress=progress,
        timings=stage,
    )
    _generations += 1
    t1 = time.perf_counter()
    arrays = stored_arrays(traces, config)
    stage["windows"] = time.perf_counter() - t1
    if use_cache:
        t2 = time.perf_counter()
        write_cache(arrays, generation, key, npz, sidecar, time.perf_counter() - t0)
        stage["write"] = time.perf_counter() - t2
    t3 = time.perf_counter()
    ds = RacingDataset(
        **sample_arrays(arrays, config, track.name, dtype),
        config=config,
        source="generated",
        key=key,
        cache_path=npz if use_cache else None,
    )
    stage["materialise"] = time.perf_counter() - t3
    if timings is not None:
        timings.update(stage)
        timings["total"] = time.perf_counter() - t0
    return ds


def concat_datasets(datasets: Sequence[RacingDataset]) -> RacingDataset:
    """One dataset from several (e.g. one per track): traces renumbered, sample ids re-based.

    All parts must share the windowing (history, horizon, stride) and the number of curvature distances,
    and no two parts may come from different tracks with the same name.
    """
    datasets = list(datasets)
    if not datasets:
        raise ValueError("concat_datasets needs at least one dataset")
    first = datasets[0].config
    for ds in datasets[1:]:
        c = ds.config
        if (c.history, c.horizon, c.stride, c.curvature_distances) != (
            first.history,
            first.horizon,
            first.stride,
            first.curvature_distances,
        ):
            raise ValueError("datasets to concatenate must share history, horizon, stride and curvature_distances")
        if ds.history.dtype != datasets[0].history.dtype:
            raise ValueError("datasets to concatenate must share a dtype")
    names = [name for ds in datasets for name in ds.tracks]
    if len(set(names)) != len(names):
        raise ValueError(f"datasets to concatenate must come from distinct tracks (by name), got {names}")
    row_shift = np.cumsum([0] + [len(ds.traces) for ds in datasets[:-1]])
    trace_shift = np.cumsum([0] + [ds.n_traces for ds in datasets[:-1]])
    base_shift = np.cumsum([0] + [ds._base_size for ds in datasets[:-1]])
    offsets = np.concatenate(
        [ds.trace_offsets[:-1] + r for ds, r in zip(datasets, row_shift, strict=True)]
        + [[row_shift[-1] + len(datasets[-1].traces)]]
    ).astype(np.int64)
    meta = {}
    for k in datasets[0].meta:
        parts = [ds.meta[k] for ds in datasets]
        if k == "trace":
            parts = [p + s for p, s in zip(parts, trace_shift, strict=True)]
        elif k == "sample_id":
            parts = [p + s for p, s in zip(parts, base_shift, strict=True)]
        meta[k] = np.concatenate(parts)
    trace_meta = {k: np.concatenate([ds.trace_meta[k] for ds in datasets]) for k in datasets[0].trace_meta}
    noisy = any(ds.noise_seed is not None for ds in datasets)
    if noisy:
        raise ValueError("concatenate clean datasets, then take a noisy() view of the result")
    return RacingDataset(
        history=np.concatenate([ds.history for ds in datasets]),
        future=np.concatenate([ds.future for ds in datasets]),
        context=np.concatenate([ds.context for ds in datasets]),
        meta=meta,
        traces=np.concatenate([ds.traces for ds in datasets]),
        trace_offsets=offsets,
        trace_meta=trace_meta,
        config=first,
        source="+".join(dict.fromkeys(ds.source for ds in datasets)),
        key="+".join(ds.key for ds in datasets),
        _base_size=int(sum(ds._base_size for ds in datasets)),
    )


def load_tracks(tracks: Sequence[str | Track], config: DatasetConfig | None = None, **kwargs) -> RacingDataset:
    """The same grid on several tracks (one cached simulation each), concatenated.

    `kwargs` go to `load_dataset` (cache_dir, progress, dtype, config overrides). Split it with
    `ds.split("tracks", test_tracks=[...])`, e.g. training on built-ins and testing on generated tracks:
    `load_tracks(["hairpin", "chicane", "generated-1"]).split("tracks", test_tracks=["generated-1"])`.
    """
    config = config or DatasetConfig()
    return concat_datasets([load_dataset(config.replace(track=t), **kwargs) for t in tracks])


# --- CLI -----------------------------------------------------------------------------------------


def main(argv: list[str] | None = None) -> RacingDataset:
    parser = argparse.ArgumentParser(prog="python -m benchmarks.dataset", description=__doc__.splitlines()[0])
    parser.add_argument(
        "--track",
        default=DEFAULT_TRACK,
        help=f"built-in name, centerline CSV or generated-SEED (default {DEFAULT_TRACK})",
    )
    parser.add_argument(
        "--out", metavar="DIR", help=f"cache directory (default ${CACHE_ENV}/datasets or ~/.cache/f1race/datasets)"
    )
    parser.add_argument("--laps", type=float, default=DEFAULT_LAPS, help=f"laps per trace (default {DEFAULT_LAPS:g})")
    parser.add_argument("--split", choices=("id", "ood"), default="id", help="split shown on the card (default id)")
    parser.add_argument("--mode", choices=SPLIT_MODES, default="blocks", help="split mode (default blocks)")
    parser.add_argument("--seed", type=int, default=0, help="split seed (default 0)")
    parser.add_argument("--rebuild", action="store_true", help="regenerate even if cached")
    args = parser.parse_args(argv)
    if not args.laps > 0:
        parser.error(f"--laps must be > 0, got {args.laps}")
    timings: dict = {}
    config = DatasetConfig(track=args.track, laps=args.laps)
    ds = load_dataset(config, cache_dir=args.out, rebuild=args.rebuild, progress=True, timings=timings)
    where = f"{ds.cache_path}" if ds.cache_path else "memory"
    spent = ", ".join(f"{k} {v:.2f} s" for k, v in timings.items())
    print(f"{ds.source} {where} ({spent})")
    print()
    print(ds.card(ds.split(args.split, seed=args.seed, mode=args.mode)))
    return ds


if __name__ == "__main__":
    main()
