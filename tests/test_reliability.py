"""Reliability (tracker issue 12, the parts outside the env): damaged and tampered files, saves that would
overwrite another predictor, interrupted saves, restarts over an earlier run, atomic writes through
symlinks, and two processes building one dataset cache entry.

The tables are one parametrized test each; every row is one bad-input case. docs/reliability.md reports
how many rows they hold (`test_the_reliability_page_counts_the_cases` keeps that number true).
"""

from __future__ import annotations

import fractions
import gc
import json
import math
import multiprocessing
import os
import re
import shutil
import stat
import warnings
from pathlib import Path

import numpy as np
import pytest
import torch

import predictors
import predictors.base as base_module
from benchmarks.cache import read_cache
from benchmarks.dataset import DatasetCacheWarning, DatasetConfig, generation_count, load_dataset
from f1race_env.storage import atomic_write, atomic_write_text
from f1race_env.track import Track
from f1race_env.tracks import load_track
from predictors import Samples
from predictors.conformal import CalibrationFileError, ConformalRegions, Trajectories

FAST = {"progress": False}
CIRCLE = Track.circle(12.0, width=2.2, name="circle12")
TINY = DatasetConfig(track=CIRCLE, laps=0.3, lines=("center",), speeds=(1.0,))


def _samples(n: int = 48, seed: int = 0) -> Samples:
    """Straight-line motion with a little noise: enough for an LSTM to train one epoch."""
    rng = np.random.default_rng(seed)
    t = np.arange(70) * 0.01
    v = rng.uniform(4.0, 8.0, (n, 1))
    theta = rng.uniform(-0.2, 0.2, (n, 1))
    x, y = v * t * np.cos(theta), v * t * np.sin(theta)
    poses = np.stack([x, y, np.broadcast_to(theta, x.shape), np.broadcast_to(v, x.shape)], axis=-1)
    poses += rng.normal(0.0, 0.001, poses.shape)
    history = np.concatenate([poses[:, :10], np.zeros((n, 10, 1))], axis=-1)
    return Samples(history, np.zeros((n, 3)), poses[:, 10:])


TRAIN, VAL = _samples(), _samples(16, seed=9)


def _lstm(seed: int):
    p = predictors.make("lstm", hidden=8, layers=1)
    p.fit(TRAIN, VAL, epochs=1, seed=seed, **FAST)
    return p


@pytest.fixture(scope="module")
def saved(tmp_path_factory):
    """A saved LSTM (`model`), its training run (`run`), and the same LSTM trained with another seed (`other`)."""
    root = tmp_path_factory.mktemp("saved")
    p = predictors.make("lstm", hidden=8, layers=1)
    p.fit(TRAIN, VAL, epochs=1, checkpoint_dir=root / "run", seed=0, **FAST)
    p.save(root / "model")
    other = _lstm(seed=1)
    other.save(root / "other")
    return {"root": root, "predictor": p, "other": other}


def _predictions(p) -> np.ndarray:
    s = _samples(8, seed=5)
    return p.predict(s.history, s.context)


# --- 1. tampered calibration files ------------------------------------------------------------------------

HAIRPIN = load_track("hairpin")


def _calibration(kind: str, level: str) -> ConformalRegions:
    rng = np.random.default_rng(3)
    d = 1 if kind == "circle" else 2
    fit, cal = rng.normal(size=(200, 12, d)), rng.normal(size=(300, 12, d))
    if kind == "circle":
        fit, cal = np.abs(fit), np.abs(cal)
    return ConformalRegions.from_errors(fit, cal, kind=kind, level=level, track=HAIRPIN if kind == "frenet" else None)


def _edit_meta(**changes):
    def damage(npz: Path, sidecar: Path) -> None:
        meta = json.loads(sidecar.read_text())
        for key, value in changes.items():
            if callable(value):
                value(meta)
            else:
                meta[key] = value
        sidecar.write_text(json.dumps(meta, indent=2))

    return damage


def _drop_hash(meta):
    meta.pop("sha256", None)
    meta.pop("content_sha256", None)


def _edit_arrays(change):
    def damage(npz: Path, sidecar: Path) -> None:
        with np.load(npz, allow_pickle=False) as z:
            arrays = {k: z[k] for k in z.files}
        change(arrays)
        np.savez(npz, **arrays)

    return damage


def _write(which: str, content: bytes | None):
    def damage(npz: Path, sidecar: Path) -> None:
        file = npz if which == "npz" else sidecar
        if content is None:
            file.unlink()
        else:
            file.write_bytes(content)

    return damage


def _truncate(which: str):
    def damage(npz: Path, sidecar: Path) -> None:
        file = npz if which == "npz" else sidecar
        data = file.read_bytes()
        file.write_bytes(data[: len(data) // 2])

    return damage


CALIBRATION_CASES = [
    # (case, kind, level, damage)
    ("delta 0.05 -> 0.5 (regions shrink)", "rectangle", "single", _edit_meta(delta=0.5)),
    ("level single -> paper", "rectangle", "single", _edit_meta(level="paper")),
    ("level joint -> single", "circle", "joint", _edit_meta(level="single")),
    ("kind rectangle -> frenet", "rectangle", "single", _edit_meta(kind="frenet")),
    ("divisor 2 -> 1", "rectangle", "single", _edit_meta(divisor=1)),
    ("horizon 12 -> 60", "rectangle", "single", _edit_meta(horizon=60)),
    ("n_fit changed", "circle", "single", _edit_meta(n_fit=5)),
    ("stored bounds changed", "rectangle", "single", _edit_meta(lower=[[0.0, 0.0]] * 12)),
    ("info changed", "rectangle", "single", _edit_meta(info={"fit": "split", "seed": 99})),
    ("track length changed", "frenet", "joint", _edit_meta(track=lambda m: m["track"].update(length=1.0))),
    ("track fingerprint changed", "frenet", "joint", _edit_meta(track=lambda m: m["track"].update(sha256="0" * 64))),
    ("hash removed", "rectangle", "single", _edit_meta(hash=_drop_hash)),
    ("format 99", "rectangle", "single", _edit_meta(format=99)),
    ("q_high + 1 in the archive", "rectangle", "single", _edit_arrays(lambda a: a.update(q_high=a["q_high"] + 1))),
    ("a residual changed", "circle", "joint", _edit_arrays(lambda a: a["residuals"].__setitem__(0, -1.0))),
    ("an array missing", "rectangle", "single", _edit_arrays(lambda a: a.pop("scale"))),
    ("archive truncated", "rectangle", "single", _truncate("npz")),
    ("archive empty", "rectangle", "single", _write("npz", b"")),
    ("archive missing", "rectangle", "single", _write("npz", None)),
    ("description truncated", "rectangle", "single", _truncate("json")),
    ("description [1, 2]", "rectangle", "single", _write("json", b"[1, 2]")),
    ("description not UTF-8", "rectangle", "single", _write("json", b"\xff\xfe{\x00")),
    ("description missing", "rectangle", "single", _write("json", None)),
]


@pytest.mark.parametrize(("case", "kind", "level", "damage"), CALIBRATION_CASES, ids=[c[0] for c in CALIBRATION_CASES])
def test_a_tampered_or_damaged_calibration_is_refused_naming_the_file(tmp_path, case, kind, level, damage):
    regions = _calibration(kind, level)
    npz, sidecar = regions.save(tmp_path / "cal")
    assert ConformalRegions.load(tmp_path / "cal").delta == regions.delta  # the intact file loads
    damage(npz, sidecar)
    with pytest.raises(CalibrationFileError, match=r"cal\.(npz|json)"):
        ConformalRegions.load(tmp_path / "cal")


def _trajectories(track: Track, n: int, seed: int) -> Trajectories:
    rng = np.random.default_rng(seed)
    s0, d0 = rng.uniform(0, track.length, n), rng.uniform(-0.4, 0.4, n)
    s = s0[:, None] + 0.06 * np.arange(1, 13)
    pred = track.to_cartesian(s, np.broadcast_to(d0[:, None], s.shape))
    truth = track.to_cartesian(s + rng.normal(0, 0.05, s.shape), d0[:, None] + rng.normal(0, 0.05, s.shape))
    pose = np.concatenate([track.to_cartesian(s0, d0), track.heading(s0)[:, None]], axis=1)
    return Trajectories(pred, truth, pose)


TRACK_SPEC_CASES = [
    # (case, track argument, expected error or None, match)
    ("a built-in name", "hairpin", None, None),
    ("a Track", HAIRPIN, None, None),
    ("an unknown name", "monza", ValueError, "'monza'"),
    ("a number", 42, TypeError, "track must be a Track or a track spec.*42"),
    ("a list", ["hairpin"], TypeError, r"track must be a Track.*\['hairpin'\]"),
]


@pytest.mark.parametrize(("case", "track", "error", "match"), TRACK_SPEC_CASES, ids=[c[0] for c in TRACK_SPEC_CASES])
def test_frenet_calibration_takes_a_track_spec_or_names_the_bad_value(tmp_path, case, track, error, match):
    data = _trajectories(HAIRPIN, 200, seed=1)
    if error is not None:
        with pytest.raises(error, match=match):
            ConformalRegions.calibrate(None, data, kind="frenet", level="joint", track=track)
        return
    regions = ConformalRegions.calibrate(None, data, kind="frenet", level="joint", track=track)
    reference = ConformalRegions.calibrate(None, data, kind="frenet", level="joint", track=HAIRPIN)
    np.testing.assert_array_equal(regions.upper, reference.upper)
    regions.save(tmp_path / "frenet")
    loaded = ConformalRegions.load(tmp_path / "frenet", track=track)
    np.testing.assert_array_equal(loaded.upper, reference.upper)


# --- 2. dataset cache sidecars that are JSON but not an object; archives left open -----------------------


@pytest.fixture(scope="module")
def cache_dir(tmp_path_factory):
    folder = tmp_path_factory.mktemp("cache")
    load_dataset(TINY, cache_dir=folder)
    return folder


SIDECAR_CASES = ["[1, 2]", '"a string"', "42", "null", "true", "{}"]


@pytest.mark.parametrize("content", SIDECAR_CASES)
def test_a_sidecar_that_is_not_the_expected_object_is_rebuilt(cache_dir, tmp_path, content):
    cache_dir = shutil.copytree(cache_dir, tmp_path / "cache")
    ds = load_dataset(TINY, cache_dir=cache_dir)
    assert ds.source == "cache"
    sidecar = ds.cache_path.with_suffix(".json")
    sidecar.write_text(content)
    before = generation_count()
    with pytest.warns(DatasetCacheWarning, match="rebuilding"):
        rebuilt = load_dataset(TINY, cache_dir=cache_dir)
    assert rebuilt.source == "generated" and generation_count() == before + 1
    np.testing.assert_array_equal(rebuilt.future, ds.future)
    assert load_dataset(TINY, cache_dir=cache_dir).source == "cache"


ARCHIVE_DAMAGE = {
    "truncated": lambda data: data[: len(data) // 3],
    "empty": lambda data: b"",
    "not a zip": lambda data: b"\x93NUMPY garbage" * 50,
    "zip header only": lambda data: data[:30],
}


@pytest.mark.parametrize("reader", ["dataset cache", "calibration"])
@pytest.mark.parametrize("damage", list(ARCHIVE_DAMAGE))
def test_reading_a_damaged_archive_leaves_no_file_open(tmp_path, cache_dir, reader, damage):
    if reader == "dataset cache":
        ds = load_dataset(TINY, cache_dir=cache_dir)
        npz = tmp_path / ds.cache_path.name
        sidecar = npz.with_suffix(".json")
        shutil.copy(ds.cache_path, npz)
        shutil.copy(ds.cache_path.with_suffix(".json"), sidecar)
        generation = json.loads(sidecar.read_text())["config"]

        def read():
            arrays, problem = read_cache(npz, sidecar, generation, ds.key)
            assert arrays is None and str(npz) in problem
    else:
        npz, _ = _calibration("rectangle", "single").save(tmp_path / "cal")

        def read():
            with pytest.raises(CalibrationFileError, match="cal.npz"):
                ConformalRegions.load(tmp_path / "cal")

    npz.write_bytes(ARCHIVE_DAMAGE[damage](npz.read_bytes()))
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always", ResourceWarning)
        read()
        gc.collect()
    assert not [w for w in caught if issubclass(w.category, ResourceWarning)]


# --- 3a. damaged predictor and training files -------------------------------------------------------------


def _torch_file(payload):
    def damage(folder: Path, name: str) -> None:
        torch.save(payload, folder / name)

    return damage


def _bytes(content: bytes | None):
    def damage(folder: Path, name: str) -> None:
        if content is None:
            (folder / name).unlink()
        else:
            (folder / name).write_bytes(content)

    return damage


def _half(folder: Path, name: str) -> None:
    data = (folder / name).read_bytes()
    (folder / name).write_bytes(data[: len(data) // 2])


def _from_other_save(folder: Path, name: str) -> None:
    shutil.copy(folder.parent / "other" / name, folder / name)


FILE_CASES = [
    # (case, folder, file, damage, expected error, expected error class name)
    ("weights.pt empty", "model", "weights.pt", _bytes(b""), ValueError, "CheckpointFileError"),
    ("weights.pt truncated", "model", "weights.pt", _half, ValueError, "CheckpointFileError"),
    ("weights.pt garbage", "model", "weights.pt", _bytes(b"not torch at all" * 64), ValueError, "CheckpointFileError"),
    (
        "weights.pt a pickle that is not plain weights",
        "model",
        "weights.pt",
        _torch_file({"state_dict": {"x": fractions.Fraction(1, 2)}}),
        ValueError,
        "CheckpointFileError",
    ),
    (
        "weights.pt without a state_dict",
        "model",
        "weights.pt",
        _torch_file({"weights": 1}),
        ValueError,
        "CheckpointFileError",
    ),
    ("weights.pt from another save", "model", "weights.pt", _from_other_save, ValueError, "CheckpointFileError"),
    ("weights.pt missing", "model", "weights.pt", _bytes(None), FileNotFoundError, "FileNotFoundError"),
    ("config.json truncated", "model", "config.json", _half, ValueError, "CheckpointFileError"),
    ("config.json empty", "model", "config.json", _bytes(b""), ValueError, "CheckpointFileError"),
    ("config.json not UTF-8", "model", "config.json", _bytes(b"\xff\xfe{\x00}"), ValueError, "CheckpointFileError"),
    ("config.json [1, 2]", "model", "config.json", _bytes(b"[1, 2]"), ValueError, "CheckpointFileError"),
    (
        "config.json without kind",
        "model",
        "config.json",
        _bytes(b'{"config": {}}'),
        ValueError,
        "CheckpointMismatchError",
    ),
    ("config.json missing", "model", "config.json", _bytes(None), FileNotFoundError, "FileNotFoundError"),
    ("last.pt empty (resume)", "run", "last.pt", _bytes(b""), ValueError, "CheckpointFileError"),
    ("last.pt truncated (resume)", "run", "last.pt", _half, ValueError, "CheckpointFileError"),
    (
        "last.pt without the run's state (resume)",
        "run",
        "last.pt",
        _torch_file({"epoch": 0}),
        ValueError,
        "CheckpointFileError",
    ),
    ("best.pt truncated (resume)", "run", "best.pt", _half, ValueError, "CheckpointFileError"),
]


@pytest.mark.parametrize(
    ("case", "folder", "name", "damage", "error", "error_name"), FILE_CASES, ids=[c[0] for c in FILE_CASES]
)
def test_a_damaged_predictor_file_raises_an_error_naming_it(
    saved, tmp_path, case, folder, name, damage, error, error_name
):
    shutil.copytree(saved["root"], tmp_path / "copy")
    target = tmp_path / "copy" / folder
    damage(target, name)
    with pytest.raises(error, match=re.escape(str(target / name))) as info:
        if folder == "model":
            predictors.load(target)
        else:
            predictors.make("lstm", hidden=8, layers=1).fit(TRAIN, VAL, epochs=2, checkpoint_dir=target, seed=0, **FAST)
    assert type(info.value).__name__ == error_name


# --- 3b. save into a folder that holds another predictor ------------------------------------------------

SAVE_CASES = [
    # (case, saved first, saved second, overwrite, refused with (match) or None)
    ("another kind", "ctrv", "cv", False, r"already holds a 'ctrv' predictor"),
    (
        "another config",
        "ctrv",
        "ctrv horizon=30",
        False,
        r"another configuration \(horizon: saved 60 != "
        r"predictor 30\)",
    ),
    ("an lstm under a ctrv", "ctrv", "lstm", False, r"already holds a 'ctrv' predictor"),
    ("a damaged config.json", "damaged", "ctrv", False, r"config\.json that cannot be read"),
    ("the same predictor again", "ctrv", "ctrv", False, None),
    ("the same lstm retrained", "lstm", "lstm seed=1", False, None),
    ("another kind, overwrite=True", "ctrv", "cv", True, None),
    ("an lstm over a ctrv, overwrite=True", "ctrv", "lstm", True, None),
    ("a ctrv over an lstm, overwrite=True", "lstm", "ctrv", True, None),
    ("a folder with other files", "notes", "ctrv", False, None),
]


def _make(spec: str, saved):
    if spec == "lstm":
        return saved["predictor"]
    if spec == "lstm seed=1":
        return saved["other"]
    if spec == "ctrv horizon=30":
        return predictors.make("ctrv", horizon=30)
    return predictors.make(spec)


@pytest.mark.parametrize(
    ("case", "first", "second", "overwrite", "refused"), SAVE_CASES, ids=[c[0] for c in SAVE_CASES]
)
def test_save_refuses_to_replace_another_predictor(saved, tmp_path, case, first, second, overwrite, refused):
    folder = tmp_path / "model"
    if first == "damaged":
        predictors.make("ctrv").save(folder)
        (folder / "config.json").write_text('{"kind": "ctr')
    elif first == "notes":
        folder.mkdir()
        (folder / "notes.txt").write_text("keep me")
    else:
        _make(first, saved).save(folder)
    before = {p.name: p.read_bytes() for p in folder.iterdir()}
    new = _make(second, saved)
    kw = {"overwrite": True} if overwrite else {}
    if refused is not None:
        with pytest.raises(FileExistsError, match=re.escape(str(folder)) + ".*" + refused):
            new.save(folder, **kw)
        assert {p.name: p.read_bytes() for p in folder.iterdir()} == before  # nothing touched
        return
    new.save(folder, **kw)
    loaded = predictors.load(folder)
    assert (loaded.kind, loaded.config) == (new.kind, new.config)
    np.testing.assert_array_equal(_predictions(loaded), _predictions(new))
    expected = {"config.json"} | ({"weights.pt"} if new.kind == "lstm" else set())
    assert {p.name for p in folder.iterdir()} == expected | ({"notes.txt"} if first == "notes" else set())


# --- 3c. an interrupted save keeps the previous predictor ----------------------------------------------

# A save renames 5 times: the staged weights and config (2 atomic writes), the backup marker, then the
# weights and the config into place; the last is the commit point.
SAVE_RENAMES = 5
INTERRUPT_CASES = [
    (pair, step, hard)
    for pair in ("lstm -> lstm retrained", "ctrv -> lstm")
    for step in range(1, SAVE_RENAMES + 1)
    for hard in (False, True)
]


@pytest.mark.parametrize(
    ("pair", "step", "hard"),
    INTERRUPT_CASES,
    ids=[f"{p}, rename {s}, {'crash' if h else 'exception'}" for p, s, h in INTERRUPT_CASES],
)
def test_an_interrupted_save_keeps_the_previous_predictor(saved, tmp_path, monkeypatch, pair, step, hard):
    old, new = (
        (saved["predictor"], saved["other"])
        if pair.startswith("lstm")
        else (predictors.make("ctrv"), saved["predictor"])
    )
    folder = tmp_path / "model"
    old.save(folder)
    calls = []
    real_replace = os.replace

    def interrupted_replace(src, dst):
        calls.append(dst)
        if len(calls) == step:
            raise KeyboardInterrupt(f"simulated interruption at rename {step}")
        real_replace(src, dst)

    monkeypatch.setattr(os, "replace", interrupted_replace)
    if hard:  # a crash: nothing runs after the interruption, the next load must repair the folder
        monkeypatch.setattr(base_module, "_recover", lambda folder: None, raising=False)
    with pytest.raises(KeyboardInterrupt):
        new.save(folder, overwrite=True)
    monkeypatch.undo()
    loaded = predictors.load(folder)
    assert (loaded.kind, loaded.config) == (old.kind, old.config)
    np.testing.assert_array_equal(_predictions(loaded), _predictions(old))
    assert {p.name for p in folder.iterdir()} == {"config.json"} | ({"weights.pt"} if old.kind == "lstm" else set())
    new.save(folder, overwrite=True)  # and the next save goes through
    np.testing.assert_array_equal(_predictions(predictors.load(folder)), _predictions(new))


def test_a_save_renames_as_counted(saved, tmp_path, monkeypatch):
    saved["predictor"].save(tmp_path / "model")
    calls = []
    real_replace = os.replace
    monkeypatch.setattr(os, "replace", lambda src, dst: (calls.append(dst), real_replace(src, dst)))
    saved["other"].save(tmp_path / "model")
    assert len(calls) == SAVE_RENAMES and Path(calls[-1]).name == "config.json"


# --- 3d. fit(resume=False) over an earlier run --------------------------------------------------------


def test_fit_without_resume_moves_the_earlier_run_aside(tmp_path):
    run = tmp_path / "run"
    first = predictors.make("lstm", hidden=8, layers=1)
    first.fit(_samples(), epochs=1, checkpoint_dir=run, seed=0, **FAST)
    earlier = {name: (run / name).read_bytes() for name in ("last.pt", "train_config.json")}
    for n in (1, 2):
        with pytest.warns(UserWarning, match=re.escape(f"moved to {run / f'previous-{n}'}")):
            predictors.make("lstm", hidden=8, layers=1).fit(
                _samples(), epochs=1, checkpoint_dir=run, seed=n, resume=False, **FAST
            )
    assert {name: (run / "previous-1" / name).read_bytes() for name in earlier} == earlier
    assert (run / "previous-2" / "last.pt").is_file() and (run / "last.pt").is_file()
    assert (
        torch.load(run / "last.pt", weights_only=True)["fingerprint"]
        != torch.load(run / "previous-1" / "last.pt", weights_only=True)["fingerprint"]
    )
    with warnings.catch_warnings():  # nothing to move in a fresh folder: no warning
        warnings.simplefilter("error")
        predictors.make("lstm", hidden=8, layers=1).fit(
            _samples(), epochs=1, checkpoint_dir=tmp_path / "fresh", resume=False, **FAST
        )


# --- 3e. atomic_write keeps the mode and writes through symlinks ---------------------------------------


def _setup_file(mode):
    def setup(tmp: Path) -> Path:
        (tmp / "f.txt").write_text("old")
        os.chmod(tmp / "f.txt", mode)
        return tmp / "f.txt"

    return setup


def _setup_link(chain: int, dangling: bool = False, other_folder: bool = False):
    def setup(tmp: Path) -> Path:
        folder = tmp / "elsewhere" if other_folder else tmp
        folder.mkdir(exist_ok=True)
        real = folder / "real.txt"
        if not dangling:
            real.write_text("old")
            os.chmod(real, 0o640)
        link = real
        for i in range(chain):
            nxt = tmp / f"link{i}.txt"
            nxt.symlink_to(link)
            link = nxt
        return link

    return setup


def _new_file(tmp: Path) -> Path:
    return tmp / "sub" / "new.txt"


ATOMIC_CASES = [
    # (case, setup -> path written, expected mode of the written file or None for "0o666 minus the umask")
    ("a 0o600 file keeps its mode", _setup_file(0o600), 0o600),
    ("a 0o755 file keeps its mode", _setup_file(0o755), 0o755),
    ("a 0o444 file keeps its mode", _setup_file(0o444), 0o444),
    ("a new file gets 0o666 minus the umask", _new_file, None),
    ("a symlink: its target is written", _setup_link(1), 0o640),
    ("a chain of two symlinks", _setup_link(2), 0o640),
    ("a symlink into another folder", _setup_link(1, other_folder=True), 0o640),
    ("a dangling symlink: its target is created", _setup_link(1, dangling=True), None),
]


@pytest.mark.parametrize(("case", "setup", "mode"), ATOMIC_CASES, ids=[c[0] for c in ATOMIC_CASES])
def test_atomic_write_keeps_the_mode_and_the_symlinks(tmp_path, case, setup, mode):
    path = setup(tmp_path)
    was_link = path.is_symlink()
    atomic_write_text(path, "new")
    assert path.read_text() == "new"
    assert path.is_symlink() == was_link
    real = Path(os.path.realpath(path))
    umask = os.umask(0)
    os.umask(umask)
    assert stat.S_IMODE(real.stat().st_mode) == (0o666 & ~umask if mode is None else mode)
    assert not [p for p in tmp_path.rglob("*.tmp")]  # no temp file left anywhere
    with pytest.raises(RuntimeError):  # a failed write leaves the old content and no temp file

        def fail(fh):
            fh.write(b"half")
            raise RuntimeError("disk full")

        atomic_write(path, fail)
    assert path.read_text() == "new" and path.is_symlink() == was_link
    assert not [p for p in tmp_path.rglob("*.tmp")]


# --- 3f. two processes build one dataset cache entry --------------------------------------------------


def _build_in_process(cache: str, barrier, results) -> None:
    barrier.wait()
    ds = load_dataset(TINY.replace(laps=0.5), cache_dir=cache)
    results.put((ds.source, generation_count()))


def test_two_processes_building_one_cache_entry_generate_it_once(tmp_path):
    ctx = multiprocessing.get_context("spawn")
    barrier, results = ctx.Barrier(2), ctx.Queue()
    procs = [ctx.Process(target=_build_in_process, args=(str(tmp_path), barrier, results)) for _ in range(2)]
    for p in procs:
        p.start()
    out = [results.get(timeout=300) for _ in procs]
    for p in procs:
        p.join(timeout=60)
        assert p.exitcode == 0
    assert sorted(source for source, _ in out) == ["cache", "generated"]
    assert sum(count for _, count in out) == 1  # one generation in all
    assert load_dataset(TINY.replace(laps=0.5), cache_dir=tmp_path).source == "cache"


# --- dataset configurations the simulator cannot follow -----------------------------------------------

CONFIG_CASES = [
    # (case, dt, message)
    ("dt above the simulator's limit", 0.2, "dt must be at most 0.1 s"),
    ("dt of a second", 1.0, "dt must be at most 0.1 s"),
    ("dt infinite", math.inf, "dt must be a finite number > 0"),
    ("dt a string", "0.01", "dt must be a finite number > 0"),
]


@pytest.mark.parametrize(("case", "dt", "message"), CONFIG_CASES, ids=[c[0] for c in CONFIG_CASES])
def test_a_dataset_config_refuses_a_control_period_the_simulator_cannot_follow(case, dt, message):
    with pytest.raises(ValueError, match=message):
        DatasetConfig(dt=dt)
    assert DatasetConfig(dt=0.1).dt == 0.1


# --- the count on the reliability page ----------------------------------------------------------------


def test_the_reliability_page_counts_the_cases():
    tables = {
        "tampered and damaged calibration files": CALIBRATION_CASES,
        "track arguments of a Frenet calibration": TRACK_SPEC_CASES,
        "dataset cache sidecars that are not the expected object": SIDECAR_CASES,
        "damaged archives read by the cache and by `ConformalRegions.load` (no file left open)": [
            (reader, damage) for reader in ("cache", "calibration") for damage in ARCHIVE_DAMAGE
        ],
        "damaged predictor and training files": FILE_CASES,
        "saves into a folder that holds a predictor": SAVE_CASES,
        f"saves interrupted at each of their {SAVE_RENAMES} renames (raised or crashed)": INTERRUPT_CASES,
        "atomic writes over files of other modes and through symlinks": ATOMIC_CASES,
        "dataset configurations with a control period the simulator cannot follow": CONFIG_CASES,
    }
    page = (Path(__file__).resolve().parent.parent / "docs" / "reliability.md").read_text()
    text = " ".join(page[page.index("## How many bad-input cases") :].split())
    assert f"tries {sum(len(t) for t in tables.values())} bad-input cases" in text
    for label, table in tables.items():
        assert f"{label} {len(table)}" in text, label
