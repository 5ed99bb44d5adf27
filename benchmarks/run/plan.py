"""What a run measures: its tracks, splits and predictor entries, and the list of tasks that measure them.

Everything here is plain, JSON-able data, so that a task can be shipped to another process and its cache key
computed from what it is. Splits have names that say what they hold:

- "id": every line, the paper's window-interleaved 80 / 10 / 10 split of every trace (test set "test");
- "id_blocks": every line, contiguous blocks of every trace, no recorded step shared between splits ("test");
- "ood_line": trained on the centerline offsets (center, left, right), tested on them ("test_id") and on the
  race line ("test_ood");
- "ood_speed": trained on the slower speed factors, tested on them ("test_id") and on the fastest ("test_ood");
- "tracks": trained on some tracks, tested on them ("test_id") and on held-out tracks ("test_ood").
"""

from __future__ import annotations

import hashlib
import importlib
import json
import os
from dataclasses import asdict, dataclass
from pathlib import Path

import numpy as np

import predictors
from benchmarks.dataset import DatasetConfig, RacingDataset, concat_datasets, config_key, load_dataset, resolve_track
from benchmarks.run.sources import source_hash
from f1race_env.io import read_centerline_csv
from f1race_env.track import Track
from f1race_env.tracks import get_track, track_problems


@dataclass(frozen=True)
class SplitSpec:
    name: str
    description: str
    tests: tuple[str, ...]


SPLITS: dict[str, SplitSpec] = {
    s.name: s
    for s in (
        SplitSpec("id", "all lines, window-interleaved 80/10/10 of every trace (the paper's split)", ("test",)),
        SplitSpec("id_blocks", "all lines, contiguous blocks per trace sharing no recorded step", ("test",)),
        SplitSpec(
            "ood_line", "trained on center/left/right, tested on them and on the race line", ("test_id", "test_ood")
        ),
        SplitSpec(
            "ood_speed",
            "trained on the slower speed factors, tested on them and on the fastest",
            ("test_id", "test_ood"),
        ),
        SplitSpec(
            "tracks", "trained on some tracks, tested on them and on held-out generated tracks", ("test_id", "test_ood")
        ),
    )
}
SPLIT_SEED = 0  # the assignment of windows to splits is fixed; training seeds vary the networks


# --- tracks ------------------------------------------------------------------------------------------------


@dataclass(frozen=True)
class TrackSource:
    """A track as given on the command line: a built-in name, ``generated-<seed>``, a centerline CSV path,
    or a folder of the F1TENTH racetracks collection (``<Name>/<Name>_centerline.csv`` and, when present,
    ``<Name>_raceline.csv``, which then serves as the "race" line). `name` is the track's name."""

    spec: str
    name: str
    centerline: str | None = None
    raceline: str | None = None

    def load(self) -> Track:
        if self.centerline is not None:
            return read_centerline_csv(self.centerline, name=self.name)
        return get_track(self.spec)


def track_source(spec: str) -> TrackSource:
    """Resolve `--track` (module docstring of `TrackSource`); raises ValueError naming the accepted forms."""
    path = Path(spec)
    if path.is_dir():
        name = path.resolve().name
        centerline = path / f"{name}_centerline.csv"
        if not centerline.is_file():
            raise ValueError(
                f"track folder {spec!r} has no {centerline.name} (expected the F1TENTH racetracks "
                f"layout <Name>/<Name>_centerline.csv)"
            )
        raceline = path / f"{name}_raceline.csv"
        return TrackSource(
            spec, name, os.fspath(centerline.resolve()), os.fspath(raceline.resolve()) if raceline.is_file() else None
        )
    if path.suffix == ".csv":
        if not path.is_file():
            raise ValueError(f"track file {spec!r} does not exist")
        return TrackSource(spec, path.stem, os.fspath(path.resolve()))
    track = get_track(spec)  # built-in or generated; raises naming the accepted forms
    return TrackSource(spec, track.name)


def problems_of(source: TrackSource) -> list[str]:
    """`track_problems` of a track: reported in the leaderboard, never silently ignored."""
    return track_problems(source.load())


@dataclass(frozen=True)
class DataSpec:
    """A dataset of the harness: the paper's grid on one or more tracks, `samples` windows per track, at the
    speed factors `speeds` (None: the dataset's own)."""

    tracks: tuple[TrackSource, ...]
    samples: int
    speeds: tuple[float, ...] | None = None

    def config(self, source: TrackSource) -> DatasetConfig:
        track = source.load() if source.centerline is not None else source.spec
        speeds = {} if self.speeds is None else {"speeds": self.speeds}
        return DatasetConfig(track=track, raceline=source.raceline, **speeds).for_samples(self.samples)

    def load(self, progress: bool = False) -> RacingDataset:
        """The dataset (simulated once, then read from the dataset cache)."""
        parts = [load_dataset(self.config(s), progress=progress) for s in self.tracks]
        return parts[0] if len(parts) == 1 else concat_datasets(parts)

    def key(self) -> str:
        """The dataset cache key(s) ("+"-joined, as `RacingDataset.key`): they hash the grid, the track data
        and the simulator's code, so a task records exactly which data it used."""
        keys = []
        for s in self.tracks:
            config = self.config(s)
            keys.append(config_key(config.generation_dict(resolve_track(config.track))))
        return "+".join(keys)

    def to_json(self) -> dict:
        """What a task's cache key records of its data (`speeds` only when set, so that the keys of runs at the
        dataset's own speeds did not change when the option came)."""
        out = {"tracks": [asdict(t) for t in self.tracks], "samples": self.samples}
        return out if self.speeds is None else {**out, "speeds": list(self.speeds)}


def split_indices(ds: RacingDataset, split: str, test_tracks: tuple[str, ...] = ()) -> dict[str, np.ndarray]:
    """{"train", "val", and the split's test sets} -> sorted sample positions in `ds`."""
    if split not in SPLITS:
        raise ValueError(f"unknown split {split!r}; known: {', '.join(SPLITS)}")
    if split in ("id", "id_blocks"):
        mode = "interleaved" if split == "id" else "blocks"
        return ds.split("id", seed=SPLIT_SEED, mode=mode)
    if split == "ood_line":
        parts = ds.split("ood", seed=SPLIT_SEED, mode="interleaved")
        return {"train": parts["train"], "val": parts["val"], "test_id": parts["test_id"], "test_ood": parts["test"]}
    if split == "tracks":
        parts = ds.split("tracks", seed=SPLIT_SEED, mode="blocks", test_tracks=list(test_tracks))
        return {"train": parts["train"], "val": parts["val"], "test_id": parts["test_id"], "test_ood": parts["test"]}
    speeds = np.unique(ds.meta["speed"])
    if len(speeds) < 2:
        raise ValueError(f"an 'ood_speed' split needs at least two speed factors, the dataset has {speeds.tolist()}")
    held = ds.meta["speed"] == speeds.max()
    rest = np.flatnonzero(~held)
    parts = ds.subset(rest).split("id", seed=SPLIT_SEED, mode="blocks")
    return {
        "train": rest[parts["train"]],
        "val": rest[parts["val"]],
        "test_id": rest[parts["test"]],
        "test_ood": np.flatnonzero(held),
    }


# --- predictors --------------------------------------------------------------------------------------------


@dataclass(frozen=True)
class Entry:
    """One row of a table: a predictor (registry name or ``module:factory``) with config overrides."""

    label: str
    predictor: str
    config_json: str = "{}"
    group: str = "main"

    @property
    def config(self) -> dict:
        return json.loads(self.config_json)

    def make(self):
        """A fresh predictor of this entry."""
        return factory_of(self.predictor)(**self.config)


def entry(label: str, predictor: str, group: str = "main", **config) -> Entry:
    return Entry(label, predictor, json.dumps(config, sort_keys=True), group)


def factory_of(ref: str):
    """The factory of a registered name, or of ``package.module:callable`` (a plug-in from another package)."""
    if ":" in ref:
        module_name, _, attr = ref.partition(":")
        try:
            module = importlib.import_module(module_name)
        except ImportError as exc:
            raise ValueError(f"cannot import the plug-in predictor module {module_name!r} of {ref!r}: {exc}") from exc
        factory = getattr(module, attr, None)
        if not callable(factory):
            raise ValueError(f"plug-in predictor {ref!r}: {module_name} has no callable {attr!r}")
        return factory
    if ref not in predictors.available():
        raise ValueError(
            f"unknown predictor {ref!r}; registered: {', '.join(predictors.available())}; or give "
            "a plug-in as package.module:factory"
        )

    def make(**config):
        return predictors.make(ref, **config)

    return make


# --- tasks -------------------------------------------------------------------------------------------------


@dataclass(frozen=True)
class Task:
    """Train one entry on one split with one seed, then predict and score every test set at every noise seed."""

    entry: Entry
    split: str
    seed: int
    epochs: int | None
    noise_seeds: tuple[int, ...]
    data: DataSpec
    test_tracks: tuple[str, ...] = ()
    miss_threshold: float = 1.0
    code: str = ""
    """`source_hash` of the predictor's code, taken once when the run is planned (so every process agrees)."""
    data_key: str = ""
    """`DataSpec.key()` of the data, taken when the run is planned."""

    def load_data(self) -> RacingDataset:
        """The task's dataset; raises if it is not the one the run planned with (the code changed meanwhile)."""
        ds = self.data.load()
        if self.data_key and ds.key != self.data_key:
            raise RuntimeError(
                f"{self.label}: the dataset's key is {ds.key}, the run was planned with "
                f"{self.data_key}: the simulator or dataset code changed during the run; rerun it"
            )
        return ds

    @property
    def label(self) -> str:
        return f"{self.entry.label} {self.split} seed {self.seed}"

    def train_identity(self) -> dict:
        """What the training depends on (not the entry's label: equal trainings share one cache entry)."""
        return {
            "predictor": self.entry.predictor,
            "config": self.entry.config,
            "split": self.split,
            "seed": self.seed,
            "epochs": self.epochs,
            "data": self.data.to_json(),
            "data_key": self.data_key,
            "test_tracks": list(self.test_tracks),
            "code": self.code,
        }

    def train_key(self) -> str:
        return digest(self.train_identity())

    def eval_key(self) -> str:
        return digest(
            {"train": self.train_key(), "noise_seeds": list(self.noise_seeds), "miss_threshold": self.miss_threshold}
        )


def digest(obj) -> str:
    """A short sha256 of a JSON-able object (sorted keys): the cache key of a stage's inputs."""
    return hashlib.sha256(json.dumps(obj, sort_keys=True).encode()).hexdigest()[:20]


# --- the plan of a run -------------------------------------------------------------------------------------

#: The ablations in distribution, per predictor: (label, config overrides of its defaults), the reference (its
#: defaults) first. PCMP's are what the paper leaves open, then its start (`predictors.start_pose`) without the
#: network's corrections and as the paper's (the last sample); PCMP-ST's take away its start-pose fit and the
#: network's corrections of the initial state (`predictors.pcmp_st`). Both show what the start contributes.
ABLATIONS = {
    "pcmp": (
        ("pcmp: defaults (reference)", {}),
        ("pcmp: printed (v + L/2) bicycle", {"dynamics": "paper"}),
        ("pcmp: Euler instead of RK4", {"integrator": "euler"}),
        ("pcmp: vehicle limits as bounds", {"bounds": "vehicle"}),
        ("pcmp: world-frame inputs", {"frame": "world"}),
        ("pcmp: no start-pose corrections by the network", {"start_correction": False}),
        (
            "pcmp: start from the last sample, no corrections (the paper's)",
            {"start": "last", "start_correction": False},
        ),
    ),
    "pcmp_st": (
        ("pcmp_st: defaults (reference)", {}),
        ("pcmp_st: no initial-state corrections by the network", {"initial_state": "history"}),
        (
            "pcmp_st: start from the last sample, no corrections (the first pcmp_st)",
            {"start": "last", "initial_state": "history"},
        ),
    ),
}
#: The feature ablations on the race-line split ("ood_line": trained on center/left/right, tested on the race
#: line): (variant, config overrides), trained for every predictor of `Profile.feature_ablations`. A network
#: can tell the recorded lines apart by their constant offset d and learn where it is on the track from the
#: Frenet s; the centerline's curvature look-ahead describes the recorded lines' bends, not the race line's.
#: The reference is the predictor's defaults (which hide d, `predictors.neural.DEFAULT_DROPPED_INPUTS`); the
#: variants show every input again, hide s or the curvature too (`drop_inputs`), move the offsets at random in
#: training instead of hiding them (`offset_shift`), or use world-frame inputs.
FEATURE_REFERENCE = "defaults (every input but the offset d)"
FEATURE_ABLATIONS = (
    (FEATURE_REFERENCE, {}),
    ("every input, the offset d too", {"drop_inputs": []}),
    ("without the Frenet s too", {"drop_inputs": ["d", "s"]}),
    ("without the curvature look-ahead too", {"drop_inputs": ["d", "curvature"]}),
    ("pose history only (no d, s or curvature)", {"drop_inputs": ["d", "s", "curvature"]}),
    ("offset d seen, shifted in training (sd 0.3 m)", {"drop_inputs": [], "train": {"offset_shift": 0.3}}),
    ("world-frame inputs", {"frame": "world"}),
)


def feature_label(predictor: str, variant: str) -> str:
    """The row label of a feature ablation."""
    return f"{predictor}: {variant}"


@dataclass(frozen=True)
class Plan:
    """Every task of a run, grouped by the table it feeds."""

    main: tuple[Task, ...]
    ablations: tuple[Task, ...]
    wheelbase: tuple[Task, ...]
    cross: tuple[Task, ...]
    entries: tuple[Entry, ...]
    data: DataSpec
    cross_data: DataSpec | None
    features: tuple[Task, ...] = ()

    @property
    def tasks(self) -> list[Task]:
        return [*self.main, *self.ablations, *self.features, *self.wheelbase, *self.cross]


def build_plan(profile, source: TrackSource, refs: tuple[str, ...]) -> Plan:
    """The tasks of a run of `profile` on the track `source` for the predictors `refs` (names or plug-ins)."""
    noise = tuple(range(profile.noise_seeds))
    data = DataSpec((source,), profile.samples, profile.speeds)
    entries = tuple(entry(ref, ref) for ref in refs)

    code = {ref: source_hash(ref) for ref in {*refs, "pcmp"}}
    data_keys: dict = {}

    side_epochs = profile.epochs if profile.side_epochs is None else profile.side_epochs

    def tasks(entries_, split, seeds, data_=data, test_tracks=(), epochs=side_epochs):
        if data_ not in data_keys:
            data_keys[data_] = data_.key()
        return [
            Task(
                e,
                split,
                seed,
                epochs,
                noise,
                data_,
                tuple(test_tracks),
                profile.miss_threshold,
                code[e.predictor],
                data_keys[data_],
            )
            for e in entries_
            for seed in range(seeds)
        ]

    main = []
    for split in profile.splits:
        if split == "id":
            main += tasks(entries, split, profile.train_seeds, epochs=profile.epochs)
        elif split == "ood_line":
            main += tasks(entries, split, profile.ood_seeds or profile.train_seeds, epochs=profile.epochs)
        else:
            main += tasks(entries, split, profile.side_seeds)
    with_pcmp = "pcmp" in refs
    ablations = []
    if profile.ablations:
        ablated = [
            entry(label, ref, "ablation", **cfg) for ref in ABLATIONS if ref in refs for label, cfg in ABLATIONS[ref]
        ]
        ablations = tasks(ablated, "id", profile.side_seeds)
    features = tasks(
        [
            entry(feature_label(ref, variant), ref, "features", **cfg)
            for ref in profile.feature_ablations
            if ref in refs
            for variant, cfg in FEATURE_ABLATIONS
        ],
        "ood_line",
        profile.side_seeds,
    )
    wheelbase = []
    if profile.wheelbases and with_pcmp:
        wheelbase = tasks(
            [entry(f"pcmp L={w:g} m", "pcmp", "wheelbase", wheelbase=float(w)) for w in profile.wheelbases],
            "id",
            profile.side_seeds,
        )
    cross, cross_data = [], None
    chosen = [r for r in profile.cross_predictors if r in refs]
    if profile.cross_tracks is not None and chosen:
        train_tracks, test_tracks = profile.cross_tracks
        sources = tuple(track_source(t) for t in (*train_tracks, *test_tracks))
        cross_data = DataSpec(sources, profile.cross_samples, profile.speeds)
        cross = tasks(
            [entry(r, r, "cross") for r in chosen],
            "tracks",
            profile.side_seeds,
            cross_data,
            [s.name for s in sources[len(train_tracks) :]],
        )
    return Plan(
        tuple(main), tuple(ablations), tuple(wheelbase), tuple(cross), entries, data, cross_data, tuple(features)
    )
