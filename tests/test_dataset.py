"""The motion-prediction dataset: counts, shapes and dtypes, windows against the raw traces, read-time noise,
splits (disjoint, stratified, the no-shared-step guarantee, OOD and across tracks), the cache (hit, miss,
corruption), the card, the CLI and the default (paper-size) grid. Short grids on small tracks keep it fast."""

import json

import numpy as np
import pytest

from benchmarks import dataset as dsmod
from benchmarks.dataset import (
    DatasetCacheWarning,
    DatasetConfig,
    concat_datasets,
    generation_count,
    load_dataset,
    load_tracks,
    window_starts,
)
from benchmarks.scenarios import OffTrackError, resolve_track, scenario_grid, track_identity
from f1race_env.controllers import DRIVER_KINDS
from f1race_env.io import write_centerline_csv
from f1race_env.racelines import RACELINE_KINDS
from f1race_env.track import Track

CIRCLE = Track.circle(12.0, width=2.2, name="circle12")
SMALL = DatasetConfig(track=CIRCLE, laps=2.0)
N_STRATA = len(RACELINE_KINDS) * len(DRIVER_KINDS) * 3


@pytest.fixture(scope="module")
def cache(tmp_path_factory):
    return tmp_path_factory.mktemp("dataset-cache")


@pytest.fixture(scope="module")
def ds(cache):
    return load_dataset(SMALL, cache_dir=cache)


@pytest.fixture(scope="module")
def ds64(ds, cache):
    out = load_dataset(SMALL, cache_dir=cache, dtype=np.float64)
    assert out.source == "cache"
    return out


def _spans(ds, idx, span):
    """(trace, step) codes of `span` steps from each sample's first input step."""
    steps = ds.meta["start"][idx][:, None] + np.arange(span)
    return np.unique(ds.meta["trace"][idx][:, None] * 10**7 + steps)


# --- counts, shapes, windows ---------------------------------------------------------------------


def test_window_starts_counts_and_edges():
    trace, start = window_starts(np.array([69, 70, 79, 80, 171]), 10, 60, 10)
    assert np.bincount(trace, minlength=5).tolist() == [0, 1, 1, 2, 11]
    assert start[trace == 4].tolist() == list(range(0, 101, 10))


def test_counts_shapes_dtypes_and_metadata(ds):
    lengths = ds.trace_meta["length"]
    assert ds.n_traces == N_STRATA
    assert len(ds) == int(np.sum((lengths - 70) // 10 + 1))
    assert ds.history.shape == (len(ds), 10, 5)
    assert ds.future.shape == (len(ds), 60, 4)
    assert ds.context.shape == (len(ds), len(SMALL.curvature_distances) + 1)
    for arr in (ds.history, ds.future, ds.context):
        assert arr.dtype == np.float32 and arr.flags.c_contiguous
    assert ds.traces.dtype == np.float64
    assert set(ds.meta) == {"track", "line", "driver", "speed", "trace", "start", "window", "sample_id"}
    assert all(len(v) == len(ds) for v in ds.meta.values())
    assert set(ds.meta["track"].tolist()) == {"circle12"}
    assert set(ds.meta["line"].tolist()) == set(RACELINE_KINDS)
    assert set(ds.meta["driver"].tolist()) == set(DRIVER_KINDS)
    assert set(ds.meta["speed"].tolist()) == {0.75, 0.85, 1.0}
    assert ds.meta["start"].dtype == np.int64 and np.all(ds.meta["start"] % 10 == 0)
    # every trace drove its laps: faster speed factors record fewer steps on every line and driver
    assert np.all(np.diff(lengths.reshape(4, 2, 3), axis=2) < 0)
    assert ds.n_traces == len(scenario_grid())


def test_windows_are_slices_of_the_recorded_traces(ds64):
    ds = ds64
    rng = np.random.default_rng(0)
    for i in rng.choice(len(ds), 50, replace=False):
        trace = ds.trace(ds.meta["trace"][i])
        k = ds.meta["start"][i]
        np.testing.assert_array_equal(ds.history[i], trace[k : k + 10, :5])
        np.testing.assert_array_equal(ds.future[i], trace[k + 10 : k + 70, :4])
        assert ds.context[i, -1] == trace[k + 9, 5]
    # the context is the centerline curvature at the configured distances ahead of the last input point
    s = ds.context[:, -1]
    np.testing.assert_allclose(ds.context[:, :-1], CIRCLE.curvature_ahead(s, SMALL.curvature_distances))
    np.testing.assert_allclose(ds.context[:, :-1], 1 / 12.0, rtol=1e-3)
    # float32 arrays hold the same numbers
    ds32 = load_dataset(SMALL, cache_dir=ds.cache_path.parent)
    np.testing.assert_array_equal(ds32.future, ds.future.astype(np.float32))


def test_theta_is_continuous_and_lateral_offset_follows_the_line(ds64):
    median_d = {}
    for t in range(ds64.n_traces):
        trace = ds64.trace(t)
        assert np.abs(np.diff(trace[:, 2])).max() < 0.1  # never wrapped
        assert abs(trace[-1, 2] - trace[0, 2]) > 2 * (2 * np.pi) - 0.5  # two laps of a circle: ~4 pi
        key = (ds64.trace_meta["driver"][t], ds64.trace_meta["speed"][t])
        median_d[(ds64.trace_meta["line"][t], *key)] = np.median(trace[:, 4])
    for _, driver, speed in [k for k in median_d if k[0] == "center"]:
        left, center, right = (median_d[(line, driver, speed)] for line in ("left", "center", "right"))
        assert abs(center) < 0.5  # the controllers drift outwards by up to 0.4 m at speed on this circle
        assert left - center == pytest.approx(0.5, abs=0.1) and center - right == pytest.approx(0.5, abs=0.1)


def test_a_car_leaving_the_track_fails_loudly(tmp_path):
    fast = DatasetConfig(track=CIRCLE, laps=0.5, lines=("center",), drivers=("pure_pursuit",), speeds=(2.0,))
    with pytest.raises(OffTrackError, match="left the track"):
        load_dataset(fast, cache_dir=tmp_path)
    assert not list(tmp_path.iterdir())  # nothing cached


def test_bad_configs_are_rejected():
    with pytest.raises(ValueError, match="laps"):
        DatasetConfig(laps=0.0)
    with pytest.raises(ValueError, match="stride"):
        DatasetConfig(stride=0)
    with pytest.raises(ValueError, match="unknown race line 'apex'"):
        DatasetConfig(lines=("apex",))
    with pytest.raises(ValueError, match="speed factors"):
        DatasetConfig(speeds=(3.0,))
    with pytest.raises(ValueError, match="noise_sigma"):
        DatasetConfig(noise_sigma=-1.0)


# --- noise ---------------------------------------------------------------------------------------


def test_noise_is_reproducible_from_its_seed_and_absent_with_sigma_zero(ds):
    a, b, c = ds.history_noisy(3), ds.history_noisy(3), ds.history_noisy(4)
    np.testing.assert_array_equal(a, b)
    assert not np.allclose(a, c)
    np.testing.assert_array_equal(ds.history_noisy(3, sigma=0.0), ds.history)
    eps = a.astype(np.float64) - ds.history
    assert np.all(eps[..., 4] == 0)  # the lateral offset stays clean
    assert abs(eps[..., :4].std() - 0.01) < 0.0005
    assert abs(eps[..., :4].mean()) < 0.0005
    wider = ds.history_noisy(3, sigma=0.02).astype(np.float64) - ds.history
    assert abs(wider[..., :4].std() - 0.02) < 0.001
    # a view: noisy history, the rest shared; the last pose is the last noisy input row
    view = ds.noisy(3)
    np.testing.assert_array_equal(view.history, a)
    assert view.future is ds.future and view.noise_seed == 3
    np.testing.assert_array_equal(view.last_pose(), a[:, -1, :4])
    np.testing.assert_array_equal(ds.last_pose(3), a[:, -1, :4])
    np.testing.assert_array_equal(ds.last_pose(), ds.history[:, -1, :4])
    np.testing.assert_array_equal(view.noisy(3).history, a)  # re-noised from the clean data, not stacked


def test_a_subset_sees_the_same_noise_as_the_full_set(ds):
    idx = np.arange(5, len(ds), 7)
    sub = ds.subset(idx)
    np.testing.assert_array_equal(sub.history_noisy(11), ds.history_noisy(11)[idx])
    np.testing.assert_array_equal(ds.noisy(11).subset(idx).history, ds.history_noisy(11)[idx])
    np.testing.assert_array_equal(sub.future, ds.future[idx])
    mask = np.zeros(len(ds), dtype=bool)
    mask[idx] = True
    np.testing.assert_array_equal(ds.subset(mask).meta["sample_id"], idx)


# --- splits --------------------------------------------------------------------------------------


@pytest.mark.parametrize("mode", ["blocks", "interleaved"])
def test_id_split_is_disjoint_stratified_and_keeps_its_guarantee(ds, mode):
    parts = ds.split("id", seed=1, mode=mode, blocks_per_trace=10)
    assert list(parts) == ["train", "val", "test"]
    every = np.concatenate(list(parts.values()))
    assert len(np.unique(every)) == len(every)  # disjoint
    stratum, labels = ds.strata()
    assert len(labels) == N_STRATA
    total = np.bincount(stratum, minlength=N_STRATA)
    counts = {k: np.bincount(stratum[v], minlength=N_STRATA) for k, v in parts.items()}
    if mode == "interleaved":
        assert len(every) == len(ds)
        for k, share in (("train", 0.8), ("val", 0.1), ("test", 0.1)):
            assert np.all(np.abs(counts[k] - share * total) <= 1), k
        span = 10
    else:
        for k in ("val", "test"):
            assert np.all(np.abs(counts[k] / total - 0.1) < 0.02), (k, counts[k] / total)
        assert np.all(counts["train"] / total > 0.65)
        span = 70
    # inputs (interleaved) or whole spans (blocks) of different splits never share a (trace, step)
    steps = {k: _spans(ds, v, span) for k, v in parts.items()}
    for a, b in (("train", "val"), ("train", "test"), ("val", "test")):
        assert len(np.intersect1d(steps[a], steps[b])) == 0, (a, b)


def test_interleaved_split_lets_targets_overlap_other_inputs_and_blocks_do_not(ds):
    """Why blocks are the default: with interleaving a test input is some training sample's target."""
    for mode, overlapping in (("interleaved", True), ("blocks", False)):
        parts = ds.split("id", seed=1, mode=mode, blocks_per_trace=10)
        train_targets = _spans(ds, parts["train"], 70)
        test_inputs = _spans(ds, parts["test"], 10)
        assert (len(np.intersect1d(train_targets, test_inputs)) > 0) == overlapping, mode


def test_splits_are_reproducible_from_the_seed(ds):
    a, b, c = ds.split("id", seed=5), ds.split("id", seed=5), ds.split("id", seed=6)
    for k in a:
        np.testing.assert_array_equal(a[k], b[k])
    assert not np.array_equal(a["test"], c["test"])


def test_ood_split_tests_on_the_race_line_only(ds):
    parts = ds.split("ood", seed=0, blocks_per_trace=10)
    assert set(parts) == {"train", "val", "test_id", "test"}
    line = ds.meta["line"]
    assert set(line[parts["test"]].tolist()) == {"race"}
    np.testing.assert_array_equal(parts["test"], np.flatnonzero(line == "race"))
    for k in ("train", "val", "test_id"):
        assert len(parts[k]) and "race" not in set(line[parts[k]].tolist())
        assert set(line[parts[k]].tolist()) == {"center", "left", "right"}


def test_split_rejects_bad_arguments(ds):
    with pytest.raises(ValueError, match="kind"):
        ds.split("random")
    with pytest.raises(ValueError, match="mode"):
        ds.split("id", mode="shuffled")
    with pytest.raises(ValueError, match="fractions"):
        ds.split("id", fractions=(0.5, 0.1, 0.1))
    with pytest.raises(ValueError, match="test_tracks"):
        ds.split("tracks", test_tracks=["circle12"])  # all of the tracks: nothing left to train on


def test_split_across_tracks_holds_out_whole_tracks(ds, cache):
    """Train on a circle, test on a procedurally generated track (a short stretch of it)."""
    other = DatasetConfig(track="generated-2", laps=0.15, lines=("center", "left"))
    both = concat_datasets([ds, load_dataset(other, cache_dir=cache)])
    assert both.tracks == ["circle12", "generated-2"] and len(both) > len(ds)
    assert both.n_traces == ds.n_traces + 12
    parts = both.split("tracks", test_tracks=["generated-2"], blocks_per_trace=10)
    assert set(both.meta["track"][parts["test"]].tolist()) == {"generated-2"}
    np.testing.assert_array_equal(parts["test"], np.flatnonzero(both.meta["track"] == "generated-2"))
    for k in ("train", "val", "test_id"):
        assert set(both.meta["track"][parts[k]].tolist()) == {"circle12"}
    # traces are renumbered: windows still line up with their traces; sample ids stay unique
    for i in parts["test"][[0, -1]]:
        k = both.meta["start"][i]
        trace = both.trace(both.meta["trace"][i])
        np.testing.assert_allclose(both.future[i], trace[k + 10 : k + 70, :4], rtol=1e-6)
    assert len(np.unique(both.meta["sample_id"])) == len(both)
    assert both.history_noisy(1).shape == both.history.shape
    with pytest.raises(ValueError, match="distinct tracks"):
        concat_datasets([ds, ds])
    # load_tracks: the same grid on several tracks, one cached simulation each
    many = load_tracks(["generated-2", CIRCLE], other.replace(laps=0.1), cache_dir=cache)
    assert many.tracks == ["generated-2", "circle12"] and many.n_traces == 24


# --- cache ---------------------------------------------------------------------------------------


def test_cache_hit_miss_and_corruption(tmp_path):
    cfg = DatasetConfig(track=CIRCLE, laps=0.5, lines=("center",), speeds=(1.0,))
    n0 = generation_count()
    first = load_dataset(cfg, cache_dir=tmp_path)
    assert first.source == "generated" and generation_count() == n0 + 1
    npz, sidecar = first.cache_path, first.cache_path.with_suffix(".json")
    assert npz.exists() and sidecar.exists()
    assert not [p for p in tmp_path.iterdir() if p.name.endswith(".tmp")]  # temp files renamed away
    info = json.loads(sidecar.read_text())
    assert info["key"] == first.key and info["counts"]["samples"] == len(first)
    assert info["config"]["track"]["name"] == "circle12"
    assert len(info["config"]["track"]["centerline_sha256"]) == 64
    assert {"numpy", "python", "f1race"} <= set(info["versions"])
    with np.load(npz, allow_pickle=False) as z:  # no object arrays anywhere
        assert all(z[name].dtype != object for name in z.files)

    # hit: nothing simulated, same arrays
    again = load_dataset(cfg, cache_dir=tmp_path)
    assert again.source == "cache" and generation_count() == n0 + 1
    np.testing.assert_array_equal(again.future, first.future)
    # the noise level is read-time only: same cache entry
    assert load_dataset(cfg.replace(noise_sigma=0.05), cache_dir=tmp_path).source == "cache"

    # miss: a config change gets its own entry
    longer = load_dataset(cfg.replace(laps=0.6), cache_dir=tmp_path)
    assert longer.source == "generated" and longer.key != first.key and generation_count() == n0 + 2

    # corruption: truncated archive, altered bytes, mismatched sidecar -> a message and a rebuild
    data = npz.read_bytes()
    for damage in ("truncate", "alter", "rewrite", "sidecar"):
        if damage == "truncate":
            npz.write_bytes(data[: len(data) // 2])
        elif damage == "alter":  # a flipped byte: the zip's CRC catches it
            spoiled = bytearray(data)
            spoiled[len(data) // 2] ^= 0xFF
            npz.write_bytes(bytes(spoiled))
        elif damage == "rewrite":  # a valid archive with other content: only the content hash catches it
            with np.load(npz, allow_pickle=False) as z:
                arrays = {k: z[k] for k in z.files}
            arrays["traces"][5, 0] += 1e-3
            np.savez(npz, **arrays)
        else:
            bad = json.loads(sidecar.read_text())
            bad["config"]["laps"] = 99.0
            sidecar.write_text(json.dumps(bad))
        before = generation_count()
        with pytest.warns(DatasetCacheWarning, match="rebuilding"):
            rebuilt = load_dataset(cfg, cache_dir=tmp_path)
        assert rebuilt.source == "generated" and generation_count() == before + 1, damage
        np.testing.assert_array_equal(rebuilt.future, first.future)
        assert load_dataset(cfg, cache_dir=tmp_path).source == "cache", damage


def test_cache_dir_follows_the_environment_variable(monkeypatch, tmp_path):
    monkeypatch.setenv(dsmod.CACHE_ENV, str(tmp_path))
    assert dsmod.default_cache_dir() == tmp_path / "datasets"
    monkeypatch.delenv(dsmod.CACHE_ENV)
    assert dsmod.default_cache_dir().parts[-2:] == ("f1race", "datasets")


def test_track_identity_hashes_the_file_content_not_its_path(tmp_path):
    a, b = tmp_path / "a" / "oval.csv", tmp_path / "b" / "oval.csv"
    for p in (a, b):
        p.parent.mkdir()
        write_centerline_csv(p, CIRCLE)
    key = {p: dsmod.config_key(DatasetConfig(track=str(p)).generation_dict()) for p in (a, b)}
    assert key[a] == key[b]
    ident = track_identity(str(a), resolve_track(str(a)))
    assert ident["kind"] == "file" and ident["name"] == "oval"
    write_centerline_csv(b, Track.circle(12.5, name="circle"))
    assert dsmod.config_key(DatasetConfig(track=str(b)).generation_dict()) != key[a]
    builtin = track_identity("generated-3", resolve_track("generated-3"))
    assert builtin["kind"] == "generated" and builtin["name"] == "generated-3"


def test_tracks_resolve_through_get_track_and_keep_their_identity(tmp_path, monkeypatch):
    from f1race_env.tracks import generate_track, get_track

    for spec in ("hairpin", "generated-3"):
        assert resolve_track(spec) is get_track(spec)  # one resolver, one cached object
    ident = track_identity("generated-3", resolve_track("generated-3"))
    assert ident == track_identity("generated-3", generate_track(3))  # the hash is of the data
    assert (ident["kind"], ident["spec"]) == ("generated", "generated-3")
    assert track_identity("hairpin", get_track("hairpin"))["kind"] == "builtin"
    assert track_identity(CIRCLE, CIRCLE)["kind"] == "object"
    # a file that happens to be called like a generated track is a file, for the resolver and the key alike
    monkeypatch.chdir(tmp_path)
    write_centerline_csv(tmp_path / "generated-3", CIRCLE)
    track = resolve_track("generated-3")
    assert track.length == pytest.approx(CIRCLE.length)
    assert track_identity("generated-3", track)["kind"] == "file"


# --- card and CLI --------------------------------------------------------------------------------


def test_card_has_the_paper_table_layout(ds):
    parts = ds.split("id", seed=0, mode="interleaved")
    card = ds.card(parts)
    rows = [r for r in card.splitlines() if r.startswith("| ")]
    assert rows[0].split("|")[1:4] == [" Race Line ", " Controller   ", " Speed "]
    assert len(rows) == 1 + N_STRATA + 1
    total = [int(c) for c in rows[-1].split("|")[-4:-1]]
    assert total == [len(parts[k]) for k in ("train", "val", "test")]
    assert "Pure Pursuit" in card and "Stanley" in card and "Race" in card


def test_cli_generates_from_an_f1tenth_file_and_prints_the_card(tmp_path, capsys):
    path = tmp_path / "ring.csv"
    write_centerline_csv(path, CIRCLE)
    args = ["--track", str(path), "--laps", "0.7", "--out", str(tmp_path / "out")]
    ds = dsmod.main([*args, "--mode", "interleaved"])
    out = capsys.readouterr().out
    assert ds.tracks == ["ring"] and ds.source == "generated"
    assert "| Total" in out and str(len(ds)) in out
    assert list((tmp_path / "out").glob("ring-*.npz"))
    assert dsmod.main(args).source == "cache"


def test_default_config_has_about_the_papers_size(tmp_path):
    """The default grid: about the paper's 43,358 samples, each combination in the paper's range."""
    ds = load_dataset(cache_dir=tmp_path)
    assert ds.n_traces == N_STRATA and ds.tracks == [dsmod.DEFAULT_TRACK]
    assert abs(len(ds) - 43358) / 43358 < 0.03
    stratum, _ = ds.strata()
    per_combination = np.bincount(stratum)
    assert per_combination.min() > 1300 and per_combination.max() < 2300  # paper: 1,431 .. 2,149
    parts = ds.split("id", seed=0, mode="interleaved")
    for k, paper in (("train", 34686), ("val", 4336), ("test", 4336)):
        assert abs(len(parts[k]) - paper) / paper < 0.03, k
