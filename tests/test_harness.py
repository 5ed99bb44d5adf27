"""The benchmark harness end to end (`python -m benchmarks.run`), in subprocesses as a user runs it: the
`smoke` profile writes a results.json of the documented shape, a leaderboard and figures; `--jobs 1` and
`--jobs 2` give identical results; a run killed mid-training resumes to the same results; a plug-in
predictor defined here is benchmarked like a built-in one; `--help` documents every option."""

import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest
import torch

from benchmarks.run.plan import FEATURE_ABLATIONS, FEATURE_REFERENCE
from f1race_env.tracks import get_track

ROOT = Path(__file__).resolve().parents[1]
PLUGIN = '''
import numpy as np
from predictors.ctrv import ConstantVelocity


class HalfSpeed(ConstantVelocity):
    """Constant velocity at half the observed speed: a deliberately poor plug-in."""

    kind = "half_speed"

    def _predict(self, history, context):
        h = history.copy()
        h[:, -1, 3] *= 0.5
        return super()._predict(h, context)


def make(**config):
    return HalfSpeed(**config)
'''


@pytest.fixture(scope="module")
def env(tmp_path_factory):
    cache = tmp_path_factory.mktemp("harness-datasets")
    plugins = tmp_path_factory.mktemp("plugins")
    (plugins / "harness_plugin.py").write_text(PLUGIN)
    out = dict(os.environ)
    out["F1RACE_CACHE_DIR"] = str(cache)
    out["PYTHONPATH"] = os.pathsep.join([str(plugins), str(ROOT), out.get("PYTHONPATH", "")])
    return out


def run(env, *args, timeout=300):
    proc = subprocess.run(
        [sys.executable, "-m", "benchmarks.run", "--no-progress", *args],
        cwd=ROOT,
        env=env,
        capture_output=True,
        text=True,
        timeout=timeout,
    )
    assert proc.returncode == 0, proc.stderr[-3000:]
    return proc


def tables(out: Path) -> dict:
    payload = json.loads((out / "results.json").read_text())
    return {k: v for k, v in payload["tables"].items() if k != "training"}  # training seconds are wall time


@pytest.fixture(scope="module")
def smoke(env, tmp_path_factory):
    out = tmp_path_factory.mktemp("smoke")
    run(env, "--profile", "smoke", "--out", str(out), "--jobs", "2")
    return out


def test_smoke_writes_the_documented_results(smoke):
    payload = json.loads((smoke / "results.json").read_text())
    for key in ("profile", "track", "commit", "machine", "started", "duration_s", "config", "tables"):
        assert key in payload, key
    assert payload["profile"] == "smoke" and payload["track"] == "speedway"
    t = payload["tables"]
    for name in (
        "id",
        "ood",
        "id_blocks",
        "ood_speed",
        "tracks",
        "paired",
        "coverage",
        "aci",
        "ablations",
        "features",
        "speed",
        "wheelbase",
    ):
        assert t.get(name), name
    for table in ("id", "ood"):
        assert set(t[table]) == {"cv", "ctrv", "lstm", "pcmp"}
        for row in t[table].values():
            for metric in ("ade", "fde", "iou"):
                assert set(row[metric]) == {"mean", "std"}
            assert row["n_samples"] > 0
            assert 0 <= row["iou"]["mean"] <= 1 and row["ade"]["mean"] > 0
            assert row["fde"]["mean"] >= row["ade"]["mean"] * 0.5
    cv = t["ood"]["cv"]
    assert cv["ratio_ade"] == pytest.approx(cv["ade"]["mean"] / cv["id"]["ade"]["mean"])
    # the feature ablations: every variant of the smoke profile's pcmp, scored on the race line against cv
    # and (but the reference) against the reference; the reference is the main table's ood pcmp training
    features = t["features"]
    assert {label.partition(": ")[2] for label in features} == {variant for variant, _ in FEATURE_ABLATIONS}
    reference = features[f"pcmp: {FEATURE_REFERENCE}"]
    assert reference["ade"] == t["ood"]["pcmp"]["ade"] and "vs_reference" not in reference
    assert reference["vs_cv"]["diff"] == pytest.approx(t["ood"]["pcmp"]["ade"]["mean"] - cv["ade"]["mean"], abs=1e-9)
    for label, row in features.items():
        assert row["n_samples"] == cv["n_samples"] and row["ratio_ade"] > 0, label
        assert label == f"pcmp: {FEATURE_REFERENCE}" or {"diff", "low", "high"} <= set(row["vs_reference"])
    # ADE by speed: the bins hold every test window, and a bin's mean weighted by its count is the ADE
    speed = t["speed"]
    assert sum(speed["counts"]) == t["id"]["cv"]["n_samples"] and set(speed["ade"]) == set(t["id"])
    for label, cells in speed["ade"].items():
        total = sum(n * a for n, a in zip(speed["counts"], cells, strict=True) if n)
        assert total / sum(speed["counts"]) == pytest.approx(t["id"][label]["ade"]["mean"], rel=1e-9), label
        assert speed["ade_per_speed_s"][label] > 0
    # ADE along the lap: the same check per test, every bin inside the lap, curvature of the track itself
    along = payload["curves"]["along_track"]
    assert set(along["tests"]) == {"id", "ood"} and along["edges"][-1] == pytest.approx(along["length"])
    track = get_track("speedway")
    assert along["length"] == pytest.approx(track.length)
    assert along["curvature"]["kappa"] == pytest.approx(track.curvature(np.asarray(along["curvature"]["s"])).tolist())
    for test, cells in along["tests"].items():
        counts = cells["counts"]
        assert sum(counts) == t[test]["cv"]["n_samples"] and set(cells["ade"]) == set(t[test]), test
        for label, ade in cells["ade"].items():
            total = sum(n * a for n, a in zip(counts, ade, strict=True) if n)
            assert total / sum(counts) == pytest.approx(t[test][label]["ade"]["mean"], rel=1e-9), (test, label)
    for label, kinds in t["coverage"].items():
        assert set(kinds) == {"rectangle", "frenet", "circle"}, label
        for levels in kinds.values():
            assert set(levels) == {"single", "multi", "joint"}
            for cell in levels.values():
                assert set(cell) >= {"id", "ood", "all_lines"}
                assert {"coverage", "area_m2"} <= set(cell["id"])
    # the test sets of a split are disjoint from its training windows (sample counts add up)
    n = payload["config"]["n_samples"]
    assert t["id"]["cv"]["n_samples"] < n
    board = (smoke / "leaderboard.md").read_text()
    assert "# f1race leaderboard" in board and "In distribution" in board and "Conformal regions" in board
    rows = [line.split(" | ")[1] for line in board.splitlines() if line.startswith("| `pcmp` | ")]
    assert rows[-len(FEATURE_ABLATIONS) :] == [variant for variant, _ in FEATURE_ABLATIONS]  # in the plan's order
    assert payload["commit"] in board
    for caption, rel in payload["figures"].items():
        assert (smoke / rel).stat().st_size > 10_000, caption


def test_rerendering_a_finished_run_is_fast_and_identical(env, smoke):
    before = tables(smoke)
    t0 = time.perf_counter()
    run(env, "--profile", "smoke", "--out", str(smoke), "--no-figures")
    assert time.perf_counter() - t0 < 60
    assert tables(smoke) == before


SMALL = ("--profile", "smoke", "--predictors", "cv,lstm", "--epochs", "30", "--no-figures")


def test_jobs_resume_and_plugins(env, tmp_path):
    """--jobs 1 and --jobs 2 agree bit for bit; so does a run killed mid-training and then resumed; a plug-in
    predictor (module:factory) gets its rows like the built-ins."""
    one, two, killed = tmp_path / "one", tmp_path / "two", tmp_path / "killed"
    run(env, *SMALL, "--out", str(one), "--jobs", "1")
    run(env, *SMALL, "--out", str(two), "--jobs", "2")
    assert tables(one) == tables(two)

    marker = f"f1race-harness-test-{os.getpid()}-{time.time_ns()}"
    proc = subprocess.Popen(
        [sys.executable, "-m", "benchmarks.run", "--no-progress", *SMALL, "--out", str(killed), "--jobs", "2"],
        cwd=ROOT,
        env={**env, "F1RACE_TEST_MARKER": marker},
        stdout=subprocess.DEVNULL,
        stderr=subprocess.DEVNULL,
        start_new_session=True,
    )
    interrupted = None
    deadline = time.time() + 240
    while interrupted is None and time.time() < deadline and proc.poll() is None:
        for last in killed.glob("cache/train/*/checkpoints/last.pt"):
            if not (last.parent.parent / "done.json").exists():
                os.kill(proc.pid, signal.SIGKILL)  # the run only: its workers must notice and stop
                interrupted = last
                break
        time.sleep(0.02)
    proc.wait()
    assert interrupted is not None, "the run finished before a training could be interrupted"
    epoch = torch.load(interrupted, weights_only=True)["epoch"]
    assert 0 <= epoch < 29
    deadline = time.time() + 20
    while _processes_with(marker) and time.time() < deadline:
        time.sleep(0.2)
    orphans = _processes_with(marker)
    for pid in orphans:
        os.kill(pid, signal.SIGKILL)
    assert not orphans, "worker processes outlived the killed run"
    run(env, *SMALL, "--out", str(killed), "--jobs", "2")
    assert tables(killed) == tables(one)

    plug = tmp_path / "plug"
    run(env, "--profile", "smoke", "--predictors", "cv,harness_plugin:make", "--out", str(plug), "--no-figures")
    t = tables(plug)
    assert set(t["id"]) == {"cv", "harness_plugin:make"}
    assert t["id"]["harness_plugin:make"]["ade"]["mean"] > t["id"]["cv"]["ade"]["mean"]


def _processes_with(marker: str) -> list[int]:
    """Processes whose environment holds `marker` (Linux /proc)."""
    found = []
    for environ in Path("/proc").glob("[0-9]*/environ"):
        try:
            if marker.encode() in environ.read_bytes():
                found.append(int(environ.parent.name))
        except OSError:
            pass
    return found


def test_help_documents_every_option(env):
    text = run(env, "--help").stdout
    for option in (
        "--profile",
        "--track",
        "--predictors",
        "--seeds",
        "--noise-seeds",
        "--epochs",
        "--speeds",
        "--jobs",
        "--out",
        "--import",
        "--no-figures",
    ):
        assert option in text, option
    assert "default: quick" in text and "smoke" in text and "paper" in text


def failing(env, *args) -> subprocess.CompletedProcess:
    """A run that must fail: its exit status and stderr."""
    return subprocess.run(
        [sys.executable, "-m", "benchmarks.run", "--no-progress", *args],
        cwd=ROOT,
        env=env,
        capture_output=True,
        text=True,
        timeout=120,
    )


def test_bad_input_is_named(env):
    proc = failing(env, "--predictors", "nonesuch")
    assert proc.returncode == 2 and "unknown predictor 'nonesuch'" in proc.stderr
    proc = failing(env, "--track", "no/such/file.csv")
    assert proc.returncode == 2 and "no/such/file.csv" in proc.stderr
    for speeds, problem in (("0.5", "at least two distinct"), ("0.5,x", "could not convert"), ("0.5,3", "in (0, 2]")):
        proc = failing(env, "--speeds", speeds)
        assert proc.returncode == 2 and f"--speeds {speeds!r}" in proc.stderr and problem in proc.stderr, speeds


def test_speeds_set_the_grid_and_the_tables_say_so(env, smoke, tmp_path):
    """--speeds drives every trace at the factors given: the speed shift holds out the fastest of them, the
    test windows are as much slower as the factors say, and the leaderboard names them."""
    out = tmp_path / "slow"
    run(env, "--profile", "smoke", "--predictors", "cv,ctrv", "--speeds", "0.4,0.5", "--no-figures", "--out", str(out))
    slow, default = (json.loads((folder / "results.json").read_text()) for folder in (out, smoke))
    assert slow["config"]["speeds"] == [0.4, 0.5] and default["config"]["speeds"] is None
    # the default grid is 0.75, 0.85, 1.0: its test windows average about 0.87 / 0.45 as fast, under braking
    ratio = slow["tables"]["speed"]["mean_speed"] / default["tables"]["speed"]["mean_speed"]
    assert 0.45 / 0.87 * 0.8 < ratio < 0.45 / 0.87 * 1.2, ratio
    board = (out / "leaderboard.md").read_text()
    assert "## Speed shift: trained on speed factors 0.4, tested on 0.5" in board
    assert "16 traces of" in board and "x 2 speed factors (0.4 and 0.5, set with --speeds)" in board
