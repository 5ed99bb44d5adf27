"""The harness's cache keys hash the code a predictor runs (`benchmarks.run.sources`): every Python function a
training and a prediction call lives in a hashed file (traced with `sys.setprofile`, an oracle independent of
the import scan), a predictor's files leave out the other predictors' modules, and a plug-in's hash follows
its own module."""

import sys
from pathlib import Path

import numpy as np
import pytest

import predictors
from benchmarks.dataset import DatasetConfig, load_dataset
from benchmarks.run.sources import PACKAGE, predictor_files, source_hash

ROOT = PACKAGE.parent


@pytest.fixture(scope="module")
def data(tmp_path_factory):
    ds = load_dataset(DatasetConfig(track="hairpin", laps=0.2), cache_dir=tmp_path_factory.mktemp("cache"))
    return ds.subset(np.arange(96))


def called_files(fn) -> set[Path]:
    """The source files (under the project root) of every Python function called while `fn()` runs."""
    seen: set[str] = set()

    def profile(frame, event, arg):
        if event == "call":
            seen.add(frame.f_code.co_filename)

    sys.setprofile(profile)
    try:
        fn()
    finally:
        sys.setprofile(None)
    files = {Path(f).resolve() for f in seen if not f.startswith("<")}
    return {f for f in files if f.is_relative_to(ROOT / "predictors") or f == ROOT / "benchmarks" / "metrics.py"}


@pytest.mark.parametrize("name", ["cv", "ctrv", "lstm", "pcmp", "pcmp_st"])
def test_every_function_a_predictor_runs_is_in_a_hashed_file(name, data):
    from benchmarks.metrics import trajectory_metrics

    def run():
        p = predictors.make(name)
        p.fit(data, data, epochs=1, progress=False) if hasattr(p, "module") else p.fit(data)
        trajectory_metrics(p.predict(data.history, data.context), data.future)

    called = called_files(run)
    assert called, "the trace saw no predictor code"
    assert called <= set(predictor_files(name)), sorted(map(str, called - set(predictor_files(name))))


def test_a_predictor_hashes_its_own_physics_and_not_the_others():
    lstm, pcmp, st = (set(predictor_files(n)) for n in ("lstm", "pcmp", "pcmp_st"))
    single_track = {PACKAGE / "single_track.py", PACKAGE / "single_track_fused.py", PACKAGE / "pcmp_st.py"}
    assert single_track <= st and not single_track & (lstm | pcmp)
    assert PACKAGE / "bicycle.py" in pcmp and PACKAGE / "bicycle.py" not in lstm
    assert PACKAGE / "train.py" in lstm  # imported inside functions only
    assert {PACKAGE / "registry.py", PACKAGE / "conformal" / "regions.py"} <= lstm & pcmp & st
    # presets of one module share its code; other modules differ
    assert source_hash("pcmp_paper") == source_hash("pcmp") != source_hash("pcmp_st") != source_hash("lstm")


def test_a_plug_in_hashes_its_module_and_what_it_imports(tmp_path, monkeypatch):
    module = tmp_path / "my_plugin_predictor.py"
    module.write_text("from predictors.ctrv import CTRV\n\n\ndef make(**config):\n    return CTRV(**config)\n")
    monkeypatch.syspath_prepend(str(tmp_path))
    ref = "my_plugin_predictor:make"
    files = set(predictor_files(ref))
    assert module.resolve() in files and PACKAGE / "ctrv.py" in files and PACKAGE / "lstm.py" not in files
    before, lstm = source_hash(ref), source_hash("lstm")
    module.write_text(module.read_text() + "# changed\n")
    assert source_hash(ref) != before and source_hash("lstm") == lstm
