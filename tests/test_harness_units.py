"""The harness's parts: statistics (cluster bootstrap against its own coverage, cells, correlation), the splits
it adds (speed shift, across tracks), the stage cache (damage and stale inputs are never used), dataset sizes
by target count, and tracks given as F1TENTH racetracks folders."""

import json

import numpy as np
import pytest

from benchmarks.dataset import DatasetConfig, load_dataset
from benchmarks.run import stats
from benchmarks.run.plan import DataSpec, split_indices, track_source
from benchmarks.run.profiles import PROFILES, Profile
from benchmarks.run.store import read_arrays, write_arrays
from f1race_env.io import write_centerline_csv
from f1race_env.racelines import make_raceline
from f1race_env.tracks import load_track


def test_cell_is_mean_and_std_of_run_means():
    values = np.array([[1.0, 3.0], [3.0, 5.0], [5.0, 7.0]])  # run means 2, 4, 6
    assert stats.cell(values) == {"mean": 4.0, "std": 2.0}
    assert stats.cell(values[:1]) == {"mean": 2.0, "std": 0.0}


def test_pearson():
    x = np.arange(6.0)
    assert stats.pearson(x, 3 * x + 1) == pytest.approx(1.0)
    assert stats.pearson(x, -x) == pytest.approx(-1.0)
    assert np.isnan(stats.pearson([1.0, 2.0], [3.0, 4.0]))


def test_clusters_group_consecutive_windows_of_a_trace():
    trace = np.array([0, 0, 0, 1, 1])
    window = np.array([0, 9, 10, 0, 25])
    c = stats.clusters(trace, window, size=10)
    assert c[0] == c[1] != c[2] and len(set(c.tolist())) == 4


def test_paired_bootstrap_constant_difference_and_validation():
    a = np.linspace(0, 1, 100)
    r = stats.paired_bootstrap(a + 0.25, a, np.arange(100) // 5, n_boot=300)
    assert r["diff"] == pytest.approx(0.25) and r["low"] == pytest.approx(0.25) and r["high"] == pytest.approx(0.25)
    assert r["significant"] and r["n_clusters"] == 20
    with pytest.raises(ValueError, match="same samples"):
        stats.paired_bootstrap(a, a[:-1], np.arange(100))


def test_paired_bootstrap_interval_covers_the_truth_at_its_level():
    """Over 300 synthetic data sets with cluster-correlated errors, the 95% interval covers the true mean
    difference in 95% of them; 300 Bernoulli(0.95) trials have sd 1.3%, and the percentile bootstrap
    undercovers slightly at 60 clusters, so [0.88, 0.995] is a > 4-sigma band."""
    rng = np.random.default_rng(7)
    hits = 0
    reps = 300
    for rep in range(reps):
        n_clusters, size = 60, 8
        shared = rng.normal(0.0, 1.0, n_clusters).repeat(size)  # correlated within a cluster
        diff = 0.3 + shared + rng.normal(0.0, 0.5, n_clusters * size)
        r = stats.paired_bootstrap(diff, np.zeros_like(diff), np.arange(n_clusters).repeat(size), n_boot=400, seed=rep)
        hits += r["low"] <= 0.3 <= r["high"]
    assert 0.88 <= hits / reps <= 0.995


@pytest.fixture(scope="module")
def small(tmp_path_factory):
    cache = tmp_path_factory.mktemp("units-datasets")
    return load_dataset(DatasetConfig(track="hairpin").for_samples(2400), cache_dir=cache)


def test_for_samples_gives_the_target_count_on_any_track(tmp_path):
    for track in ("hairpin", "speedway"):
        ds = load_dataset(DatasetConfig(track=track).for_samples(1200), cache_dir=tmp_path)
        assert len(ds) == 1200  # 50 windows per trace, whatever the track's length
    with pytest.raises(ValueError, match="samples"):
        DatasetConfig().for_samples(10)
    with pytest.raises(ValueError, match="duration"):
        DatasetConfig(duration=-1.0)


def test_splits_hold_what_their_names_say(small):
    ds = small
    speed = split_indices(ds, "ood_speed")
    fastest = ds.meta["speed"].max()
    assert np.all(ds.meta["speed"][speed["test_ood"]] == fastest)
    for part in ("train", "val", "test_id"):
        assert np.all(ds.meta["speed"][speed[part]] < fastest)
    line = split_indices(ds, "ood_line")
    assert set(ds.meta["line"][line["test_ood"]].tolist()) == {"race"}
    assert "race" not in set(ds.meta["line"][line["train"]].tolist())
    for name in ("id", "id_blocks", "ood_line", "ood_speed"):
        parts = split_indices(ds, name)
        everything = np.concatenate(list(parts.values()))
        assert len(np.unique(everything)) == len(everything), name  # disjoint
    with pytest.raises(ValueError, match="unknown split"):
        split_indices(ds, "nonesuch")


def test_store_rejects_damaged_or_stale_entries(tmp_path):
    path = tmp_path / "entry.npz"
    arrays = {"a": np.arange(5.0), "b": np.ones((2, 3), dtype=np.int64)}
    write_arrays(path, arrays, {"key": "k1"})
    back = read_arrays(path, {"key": "k1"})
    assert back is not None and np.array_equal(back["a"], arrays["a"])
    assert read_arrays(path, {"key": "k2"}) is None  # other inputs
    raw = path.read_bytes()
    path.write_bytes(raw[: len(raw) // 2])
    assert read_arrays(path, {"key": "k1"}) is None  # truncated
    with open(path, "wb") as fh:
        np.savez(fh, a=arrays["a"] + 1, b=arrays["b"])
    assert read_arrays(path, {"key": "k1"}) is None  # other content than the sidecar's hash
    path.with_suffix(".json").write_text("[1, 2]")
    assert read_arrays(path, {"key": "k1"}) is None  # a sidecar that is not an object


def test_racetracks_folder_with_its_race_line(tmp_path):
    """`--track DIR` reads <Name>/<Name>_centerline.csv, names the track after the folder and drives
    <Name>_raceline.csv as the race line."""
    folder = tmp_path / "Hairpinring"
    folder.mkdir()
    track = load_track("hairpin")
    write_centerline_csv(folder / "Hairpinring_centerline.csv", track)
    line = make_raceline(track, "left")
    line.to_csv(folder / "Hairpinring_raceline.csv")
    source = track_source(str(folder))
    assert source.name == "Hairpinring" and source.raceline.endswith("Hairpinring_raceline.csv")
    ds = DataSpec((source,), 480).load()
    assert ds.tracks == ["Hairpinring"] and len(ds) == 480
    race = ds.meta["line"] == "race"
    # the race line is the file's (0.5 m left of the centerline), not the minimum-curvature line
    assert np.median(ds.history[race][:, :, 4]) == pytest.approx(0.5, abs=0.1)
    with pytest.raises(ValueError, match="centerline"):
        (tmp_path / "Empty").mkdir()
        track_source(str(tmp_path / "Empty"))


def test_profiles_are_validated():
    assert {"smoke", "quick", "paper"} <= set(PROFILES)
    assert PROFILES["paper"].epochs == 350 and PROFILES["paper"].noise_seeds == 30
    with pytest.raises(ValueError, match="noise_seeds"):
        Profile(name="bad", description="", samples=100, epochs=1, train_seeds=1, noise_seeds=0)


def test_front_page_numbers_come_from_the_committed_results():
    """README.md's headline block and leaderboard.md are exactly what `--publish` renders from the committed
    results JSON (the harness's, plus the physics floor's and the RL benchmark's sections): no number on them
    is typed by hand."""
    from benchmarks.run import publish, report
    from benchmarks.run.store import read_json

    files = sorted(
        f for f in publish.RESULTS_DIR.glob("*.json") if f.name.split("-")[0] in PROFILES and "-speeds-" not in f.name
    )  # harness runs at the dataset's own speeds (a run with --speeds writes only its own section)
    if not files:
        pytest.skip("no published run yet")
    board = (publish.ROOT / "leaderboard.md").read_text()
    readme = (publish.ROOT / "README.md").read_text()
    block = readme.split(publish.HEADLINE_START, 1)[1].split(publish.HEADLINE_END, 1)[0]
    rl_section = None
    if publish.find_block(board, publish.RL_START, publish.RL_END) is not None:
        from benchmarks.rl.cli import board_section, published_studies

        studies = published_studies(publish.ROOT)
        assert len(studies) == len(list(publish.RESULTS_DIR.glob("rl-*.json")))  # every published study is shown
        for _, figure in studies:
            assert (publish.ROOT / figure).is_file(), figure
        rl_section = board_section(studies)
    floor_section = None
    if publish.find_block(board, publish.FLOOR_START, publish.FLOOR_END) is not None:
        from benchmarks import floor

        (floor_file,) = publish.RESULTS_DIR.glob("floor-*.json")
        floor_section = floor.section(read_json(floor_file))
    kept = {(publish.FLOOR_START, publish.FLOOR_END): floor_section, (publish.RL_START, publish.RL_END): rl_section}
    matches = []
    for f in files:
        results = read_json(f)
        rel = f.relative_to(publish.ROOT).as_posix()
        kept[publish.SPEEDS_START, publish.SPEEDS_END] = publish.speeds_block(f.stem)  # against this run's tables
        expected = report.render_leaderboard(results, results["figures"])
        for start, end in publish.KEPT_SECTIONS:
            if kept[start, end] is not None:
                expected = publish.replace_block(expected, start, end, kept[start, end], append=True)
        if expected == board:
            matches.append(rel)
            assert publish.HEADLINE_START + block + publish.HEADLINE_END == publish.headline(results, rel)
            for path in results["figures"].values():
                assert (publish.ROOT / path).is_file(), path
    assert len(matches) == 1, f"leaderboard.md matches {matches} of {[f.name for f in files]}"


def test_the_backend_options_are_checked(capsys, monkeypatch):
    """--address needs --backend ray; an unknown backend is refused; without Ray the ray backend says how
    to install it (the Ray tests themselves are marked `ray`: tests/test_ray_backend.py)."""
    import sys

    from benchmarks.run.cli import RunOptions, main
    from benchmarks.run.ray_backend import run_tasks_on_ray

    with pytest.raises(SystemExit):
        main(["--address", "auto"])
    assert "--address needs --backend ray" in capsys.readouterr().err
    with pytest.raises(SystemExit):
        main(["--backend", "dask"])
    assert "invalid choice: 'dask'" in capsys.readouterr().err
    with pytest.raises(ValueError, match="backend must be one of"):
        RunOptions(profile=PROFILES["smoke"], backend="dask")
    with pytest.raises(ValueError, match="address is for the ray backend"):
        RunOptions(profile=PROFILES["smoke"], address="auto")
    monkeypatch.setitem(sys.modules, "ray", None)  # as if Ray were not installed
    with pytest.raises(ImportError, match=r'pip install -e "\.\[ray\]"'):
        run_tasks_on_ray(print, [1], ".")


def test_profiles_train_every_registered_predictor_but_those_they_leave_out():
    """quick trains every registered predictor, the single-track pair included; paper leaves out
    pcmp_st_curriculum (its time budget) unless --predictors names it."""
    import predictors

    assert set(PROFILES["quick"].default_predictors()) == set(predictors.available())
    assert {"pcmp_st", "pcmp_st_curriculum"} <= set(PROFILES["quick"].default_predictors())
    paper = PROFILES["paper"]
    assert set(paper.leave_out) <= set(predictors.available())
    assert set(paper.default_predictors()) == set(predictors.available()) - {"pcmp_st_curriculum"}
    for bad in ("pcmp_st", ("no_such_predictor",)):  # a bare string would leave out every name it contains
        with pytest.raises(ValueError, match="leave_out must be a tuple of registered predictors"):
            paper.replace(leave_out=bad)
    assert PROFILES["smoke"].default_predictors() == PROFILES["smoke"].predictors


def test_each_ablated_predictor_gets_its_variants_and_each_variant_is_the_predictor_with_its_overrides():
    import predictors
    from benchmarks.run.plan import ABLATIONS, build_plan

    plan = build_plan(PROFILES["smoke"], track_source("speedway"), ("cv", "pcmp", "pcmp_st"))
    labels = [t.entry.label for t in plan.ablations]
    assert labels == [label for ref in ("pcmp", "pcmp_st") for label, _ in ABLATIONS[ref]]
    for task in plan.ablations:
        made = task.entry.make()
        assert made.name == task.entry.predictor and task.split == "id"
        defaults = predictors.make(task.entry.predictor).config
        changed = {k for k in made.config if made.config[k] != defaults[k]}
        assert changed == set(task.entry.config)  # each variant differs from its reference in its overrides only
    # without the predictor in the run, no ablation of it
    assert {
        t.entry.predictor for t in build_plan(PROFILES["smoke"], track_source("speedway"), ("pcmp",)).ablations
    } == {"pcmp"}


def _cell(mean):
    return {"mean": mean, "std": 0.0}


def _comparison(against, diff, half=0.001):
    return {"against": against, "diff": diff, "low": diff - half, "high": diff + half, "significant": abs(diff) > half}


def test_the_physics_verdict_reads_both_sides_of_a_pairing_and_says_which_goals_are_missed():
    """The leaderboard's "Does physics help?" section: the best physics-constrained predictor by ID ADE,
    against the paper's best row and the LSTM (a pairing stored either way round), then per OOD table."""
    from benchmarks.run.report import paired_difference, physics_verdict

    def row(ade, fde=0.09, iou=0.81, learned=True, id_ade=None):
        r = {"ade": _cell(ade), "fde": _cell(fde), "iou": _cell(iou), "learned": learned}
        if id_ade is not None:
            r["id"] = {"ade": _cell(id_ade)}
            r["ratio_ade"] = ade / id_ade
        return r

    tables = {
        "id": {"cv": row(0.06, learned=False), "lstm": row(0.035), "pcmp": row(0.038), "pcmp_st": row(0.030)},
        "ood": {
            "cv": row(0.054, learned=False, id_ade=0.061),
            "lstm": row(0.043, id_ade=0.032),
            "pcmp_st": row(0.046, id_ade=0.034),
        },
        "paired": {
            # pcmp_st is the best learned in distribution: only the LSTM's row pairs the two
            "id": {"lstm": {"vs_best_learned": _comparison("pcmp_st", +0.005)}},
            "ood": {
                "pcmp_st": {
                    "vs_best_baseline": _comparison("cv", -0.008),
                    "vs_best_learned": _comparison("lstm", +0.003),
                }
            },
        },
    }
    flipped = paired_difference(tables["paired"]["id"], "pcmp_st", "lstm")
    assert (
        flipped["diff"] == -0.005
        and flipped["low"] == pytest.approx(-0.006)
        and flipped["high"] == pytest.approx(-0.004)
    )
    assert paired_difference(tables["paired"]["id"], "pcmp", "lstm") is None
    text = physics_verdict({"tables": tables})
    assert "**In distribution** (met). The best physics-constrained predictor, `pcmp_st`" in text
    assert "it matches the paper's best row" in text and "it beats the LSTM" in text
    assert "**Race line** (missed). `pcmp_st`" in text
    assert "CV 0.0540 (-0.0080 [-0.0090, -0.0070]: better)" in text and "the LSTM 0.0430 (+0.0030" in text
    assert "(not lower)" in text and "Where a goal is missed" in text
    # every learned default against CV on the race line; a *_paper preset is not held to it
    assert "**Every learned default beats CV on the race line** (not measured)" in text  # the LSTM: not paired
    tables["ood"]["pcmp_paper"] = row(0.055, id_ade=0.06)
    tables["paired"]["ood"]["lstm"] = {"vs_best_baseline": _comparison("cv", -0.011)}
    tables["paired"]["ood"]["pcmp_paper"] = {"vs_best_baseline": _comparison("cv", +0.001)}
    line = next(x for x in physics_verdict({"tables": tables}).splitlines() if "Every learned default" in x)
    assert "(met). OOD ADE against CV 0.0540: `lstm` 0.0430 (-0.0110" in line and "`pcmp_paper` 0" not in line
    tables["ood"]["pcmp"] = row(0.0541, id_ade=0.034)
    tables["paired"]["ood"]["pcmp"] = {"vs_best_baseline": _comparison("cv", +0.0001, half=0.002)}
    line = next(x for x in physics_verdict({"tables": tables}).splitlines() if "Every learned default" in x)
    assert "(missed)" in line and "`pcmp` 0.0541 (+0.0001 [-0.0019, +0.0021]: not better)" in line
    del tables["ood"]["pcmp"], tables["ood"]["pcmp_paper"]
    # a predictor worse than the paper's best row in FDE does not match it, whatever its ADE
    tables["id"]["pcmp_st"] = row(0.030, fde=0.2)
    assert "does not match the paper's best row" in physics_verdict({"tables": tables})
    assert physics_verdict({"tables": {"id": {"lstm": row(0.03)}}}) == ""
    # a comparison the run did not make is "not measured", not "missed"
    tables["ood"]["lstm"] = row(0.2, id_ade=0.03)  # the LSTM degrades 6.7 times, pcmp_st 1.35 times
    tables["paired"]["ood"] = {"pcmp_st": {"vs_best_baseline": _comparison("cv", -0.008)}}
    assert "**Race line** (not measured)" in physics_verdict({"tables": tables})
    assert "the LSTM 0.2000 (not paired)" in physics_verdict({"tables": tables})
    # better than the LSTM on both sides, more so in distribution: the ratio goal is missed, and why is said
    tables["ood"]["lstm"] = row(0.040, id_ade=0.0244)
    tables["ood"]["pcmp_st"] = row(0.039, id_ade=0.0228)
    tables["paired"]["ood"]["pcmp_st"]["vs_best_learned"] = _comparison("lstm", -0.0007, half=0.0002)
    text = physics_verdict({"tables": tables})
    assert "**Race line** (missed)" in text and "OOD / ID ADE 1.71 against the LSTM's 1.64 (not lower)" in text
    assert "by 6.6% in distribution (the ratio's denominator) and 2.5% out of it" in text
    tables["ood"]["pcmp_st"] = row(0.039, id_ade=0.0238)  # equal to 2 digits: the ratios get a third
    assert "OOD / ID ADE 1.639 against the LSTM's 1.639" in physics_verdict({"tables": tables})


def test_the_verdict_says_where_on_the_lap_a_physics_predictor_loses():
    """Stretches of the lap where a predictor's ADE exceeds another's: neighbouring bins merge, ties and
    empty bins do not count, and the verdict names them for each comparison the predictor loses."""
    from benchmarks.run.report import physics_verdict, stretches_behind

    along = {
        "edges": [0.0, 10.0, 20.0, 30.0, 40.0, 50.0],
        "tests": {
            "ood": {
                "counts": [5, 5, 0, 5, 5],
                "ade": {
                    "pcmp_st": [0.05, 0.06, None, 0.02, 0.08],
                    "lstm": [0.04, 0.05, None, 0.02, 0.07],
                    "cv": [0.09, 0.09, None, 0.09, 0.07],
                },
            }
        },
    }
    assert stretches_behind(along, "ood", "pcmp_st", "lstm") == [(0.0, 20.0), (40.0, 50.0)]
    assert stretches_behind(along, "ood", "pcmp_st", "cv") == [(40.0, 50.0)]
    assert stretches_behind(along, "ood", "pcmp_st", "ctrv") == [] and stretches_behind({}, "ood", "a", "b") == []

    def row(ade, learned=True, id_ade=0.03):
        return {
            "ade": _cell(ade),
            "fde": _cell(0.09),
            "iou": _cell(0.8),
            "learned": learned,
            "id": {"ade": _cell(id_ade)},
            "ratio_ade": ade / id_ade,
        }

    tables = {
        "id": {"cv": row(0.06, learned=False), "lstm": row(0.03), "pcmp_st": row(0.031)},
        "ood": {"cv": row(0.07, learned=False), "lstm": row(0.04), "pcmp_st": row(0.045)},
        "paired": {
            "id": {"pcmp_st": {"vs_best_learned": _comparison("lstm", +0.001)}},
            "ood": {
                "pcmp_st": {
                    "vs_best_baseline": _comparison("cv", -0.02),
                    "vs_best_learned": _comparison("lstm", +0.005),
                }
            },
        },
    }
    text = physics_verdict({"tables": tables, "curves": {"along_track": along}})
    race = next(line for line in text.splitlines() if line.startswith("- **Race line**"))
    assert race.endswith("its ADE exceeds the LSTM's in 3 of 5 stretches, at s = 0-20, 40-50 m.")
    assert "exceeds CV's" not in race  # it beats CV: no place to show
    assert "Along the lap" not in physics_verdict({"tables": tables})  # a run without the curves


def test_a_run_at_the_papers_speeds_publishes_its_own_section_beside_the_run_at_the_default_speeds(tmp_path):
    """`--speeds ... --publish` keeps the leaderboard and README, writes its results beside the default run's and
    a section comparing both with the paper's rows (within 20% of ADE and FDE counts as reproduced)."""
    from benchmarks.run import publish

    def run(speeds, rows, mean_speed):
        table = {k: {m: _cell(v) for m, v in zip(("ade", "fde", "iou"), r, strict=True)} for k, r in rows.items()}
        return {
            "profile": "paper",
            "track": "speedway",
            "command": "python -m benchmarks.run --profile paper" + (" --speeds 0.32,0.36,0.42" if speeds else ""),
            "commit": "abc1234",
            "duration_s": 600.0,
            "machine": {"jobs": 2},
            "config": {"speeds": speeds, "train_seeds": 1, "epochs": 350, "noise_seeds": 30},
            "tables": {"id": table, "speed": {"mean_speed": mean_speed}, "training": {}},
            "figures": {},
        }

    results = tmp_path / "benchmarks" / "results"
    results.mkdir(parents=True)
    default = run(None, {"pcmp_paper": (0.0566, 0.1361, 0.755), "cv": (0.06, 0.16, 0.75)}, 6.75)
    (results / "paper-speedway.json").write_text(json.dumps(default))
    (tmp_path / "leaderboard.md").write_text("# f1race leaderboard\n\ntables\n")
    (tmp_path / "README.md").write_text("untouched\n")
    out = tmp_path / "slow"
    out.mkdir()
    rows = {"pcmp_paper": (0.050, 0.125, 0.78), "ctrv_paper": (0.40, 1.1, 0.35), "cv": (0.03, 0.08, 0.8)}
    (out / "results.json").write_text(json.dumps(run([0.32, 0.36, 0.42], rows, 2.86)))
    target = publish.publish(out, root=tmp_path)
    assert target.name == "paper-speedway-speeds-0.32-0.36-0.42.json" and target.is_file()
    assert json.loads((results / "paper-speedway.json").read_text()) == default
    board = (tmp_path / "leaderboard.md").read_text()
    assert board.startswith("# f1race leaderboard\n\ntables\n")
    assert (tmp_path / "README.md").read_text() == "untouched\n"
    section = publish.find_block(board, publish.SPEEDS_START, publish.SPEEDS_END)
    assert publish.SPEEDS_TITLE in section and "--speeds 0.32,0.36,0.42` at commit `abc1234`" in section
    assert "speed factors 0.32, 0.36 and 0.42" in section
    assert "average 2.86 m/s, those of the tables above 6.75" in section
    heads = "| predictor | paper ADE / FDE / IoU | ADE / FDE / IoU here | x paper (ADE, FDE) | at the default speeds |"
    assert heads + " x paper (ADE, FDE) | reproduced |" in section
    row = "| `pcmp_paper` | 0.0492 / 0.1202 / 0.7825 | 0.0500 / 0.1250 / 0.780 | 1.02, 1.04 | 0.0566 / 0.1361 / 0.755 "
    assert row + "| 1.15, 1.13 | yes |" in section
    assert "`cv`" not in section  # the paper has no row for it
    assert (
        "| `ctrv_paper` | 0.2568 / 0.7400 / 0.4364 | 0.4000 / 1.1000 / 0.350 | 1.56, 1.49 |  |  | no: higher error |"
        in section
    )
    assert (
        "At these speeds 1 of 2 reproduce the paper's row (`pcmp_paper`); lower error than the paper's: none; "
        in section
    )
    assert "higher: `ctrv_paper`. At the default speeds 1 of 1 reproduce the paper's row (`pcmp_paper`)" in section
    assert (
        "Constant velocity, which the paper does not report, scores ADE 0.0300 here and 0.0600 at the default"
        in section
    )
    # a run on another track: after the default track's, without the default speeds' columns
    tight = run([0.36, 0.48], {"pcmp_paper": (0.04, 0.11, 0.8)}, 2.9)
    tight["track"] = "generated-tight-2"
    (out / "results.json").write_text(json.dumps(tight))
    assert publish.publish(out, root=tmp_path).name == "paper-generated-tight-2-speeds-0.36-0.48.json"
    section = publish.find_block((tmp_path / "leaderboard.md").read_text(), publish.SPEEDS_START, publish.SPEEDS_END)
    assert section.index("track `speedway`") < section.index("track `generated-tight-2`")
    assert "| `pcmp_paper` | 0.0492 / 0.1202 / 0.7825 | 0.0400 / 0.1100 / 0.800 | 0.81, 0.92 | yes |" in section


def test_physics_predictors_are_paired_with_the_lstm_when_neither_is_the_best_learned():
    from benchmarks.run.report import _paired

    rng = np.random.default_rng(0)
    n = 200
    means = {"cv": 0.06, "lstm": 0.05, "pcmp_st": 0.045, "pcmp_st_curriculum": 0.04}
    table = {k: {"ade": _cell(m), "learned": k != "cv"} for k, m in means.items()}
    per_sample = {
        ("ood_speed", k): {
            "ade": m + 0.001 * rng.standard_normal((2, n)),
            "trace": np.repeat(np.arange(20), 10),
            "window": np.tile(np.arange(10), 20),
            "sample_id": np.arange(n),
        }
        for k, m in means.items()
    }
    paired = _paired({"ood_speed": table}, per_sample, PROFILES["smoke"])["ood_speed"]
    assert paired["pcmp_st"]["vs_lstm"]["against"] == "lstm" and paired["pcmp_st"]["vs_lstm"]["high"] < 0
    assert "vs_lstm" not in paired["lstm"] and "vs_lstm" not in paired["pcmp_st_curriculum"]  # the best learned
    assert paired["lstm"]["vs_best_learned"]["against"] == "pcmp_st_curriculum"
