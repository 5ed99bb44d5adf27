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
from benchmarks.run.sources import PACKAGE, normalized_source, predictor_files, source_hash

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
    watched = (ROOT / "predictors", ROOT / "f1race_env")
    return {f for f in files if any(f.is_relative_to(w) for w in watched) or f == ROOT / "benchmarks" / "metrics.py"}


@pytest.mark.parametrize(
    ("name", "config"),
    [
        ("cv", {}),
        ("ctrv", {}),
        ("lstm", {}),
        ("pcmp", {}),
        ("pcmp", {"integrator": "euler"}),
        ("pcmp_st", {}),
        ("pcmp_st", {"integrator": "euler", "controls": "highlevel"}),
    ],
)
def test_every_function_a_predictor_runs_is_in_a_hashed_file(name, config, data):
    """Numba kernels run compiled, out of the trace's sight; they live in the modules that call them."""
    from benchmarks.metrics import trajectory_metrics

    def run():
        p = predictors.make(name, **config)
        p.fit(data, data, epochs=1, progress=False) if hasattr(p, "module") else p.fit(data)
        trajectory_metrics(p.predict(data.history, data.context), data.future)

    called = called_files(run)
    assert called, "the trace saw no predictor code"
    assert called <= set(predictor_files(name)), sorted(map(str, called - set(predictor_files(name))))


def test_a_predictor_hashes_its_own_physics_and_not_the_others():
    lstm, pcmp, st = (set(predictor_files(n)) for n in ("lstm", "pcmp", "pcmp_st"))
    integrate, vehicle = ROOT / "f1race_env" / "integrate.py", ROOT / "f1race_env" / "vehicle.py"
    assert {integrate, vehicle} <= st and integrate in pcmp and integrate not in lstm
    single_track = {PACKAGE / "single_track.py", PACKAGE / "single_track_fused.py", PACKAGE / "pcmp_st.py"}
    assert single_track <= st and not single_track & (lstm | pcmp)
    assert PACKAGE / "bicycle.py" in pcmp and PACKAGE / "bicycle.py" not in lstm
    assert PACKAGE / "train.py" in lstm  # imported inside functions only
    assert {PACKAGE / "registry.py", PACKAGE / "conformal" / "regions.py"} <= lstm & pcmp & st
    # presets of one module share its code; other modules differ
    assert source_hash("pcmp_paper") == source_hash("pcmp") != source_hash("pcmp_st") != source_hash("lstm")


def test_a_plug_in_hashes_its_package_and_what_it_imports_and_not_its_docstrings(tmp_path, monkeypatch):
    """A plug-in package `myplug` whose factory (a `functools.partial`) lives in `myplug.factories`, which
    imports a helper relatively and CTRV absolutely."""
    package = tmp_path / "myplug"
    package.mkdir()
    (package / "__init__.py").write_text("")
    (package / "helpers.py").write_text("SCALE = 1.0\n")
    factories = package / "factories.py"
    factories.write_text(
        '"""Plug-in factories."""\n\nimport functools\n\nfrom predictors.ctrv import CTRV\n\n'
        "from .helpers import SCALE\n\n\ndef build(scale, **config):\n    return CTRV(**config)\n\n\n"
        "make = functools.partial(build, SCALE)\n"
    )
    monkeypatch.syspath_prepend(str(tmp_path))
    ref = "myplug.factories:make"
    files = set(predictor_files(ref))
    assert {factories.resolve(), (package / "helpers.py").resolve(), PACKAGE / "ctrv.py"} <= files
    assert PACKAGE / "lstm.py" not in files
    before, lstm = source_hash(ref), source_hash("lstm")
    factories.write_text(factories.read_text().replace("Plug-in factories.", "Factories.") + "# a comment\n")
    assert source_hash(ref) == before  # docstrings and comments are not code
    (package / "helpers.py").write_text("SCALE = 2.0\n")
    assert source_hash(ref) != before and source_hash("lstm") == lstm


def test_normalized_source_drops_docstrings_and_comments_but_not_code_or_strings():
    base = 'def f(x):\n    """Doc."""\n    return x + 1\n'
    assert normalized_source(base) == normalized_source('def f(x):\n    """Other doc."""\n    return x + 1  # c\n')
    assert normalized_source(base) == normalized_source("def f(x):\n    return x + 1\n")
    assert normalized_source(base) != normalized_source('def f(x):\n    """Doc."""\n    return x + 2\n')
    assert normalized_source('x = "a"\n') != normalized_source('x = "b"\n')  # a string that is not a docstring
