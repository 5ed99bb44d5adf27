"""Turn the stored results of a run into `results.json`'s tables, `leaderboard.md` and the terminal summary.

The tables (see docs/harness.md for the JSON shape): "id" (the paper's split), "id_blocks", "ood" (race
line held out, with the in-distribution reference and the OOD / ID ratio), "ood_speed", "tracks", "paired"
(bootstrap intervals of ADE differences), "ablations", "features" (inputs ablated on the race-line split),
"wheelbase", "coverage" and "aci"; plus the
per-horizon and along-the-track curves and the training records the figures draw.
"""

from __future__ import annotations

import math
from collections import defaultdict

import numpy as np

from benchmarks.run import paper, stats
from benchmarks.run.plan import (
    ABLATIONS,
    FEATURE_ABLATIONS,
    FEATURE_REFERENCE,
    SPLITS,
    Plan,
    Task,
    feature_label,
)
from benchmarks.run.tasks import METRICS, load_eval, load_record
from f1race_env.controllers import SPEED_FACTORS

COLUMNS = ("ade", "fde", "iou", "heading", "miss")


def _group(tasks) -> dict[tuple[str, str], list[Task]]:
    groups: dict[tuple[str, str], list[Task]] = defaultdict(list)
    for t in tasks:
        groups[(t.entry.label, t.split)].append(t)
    return groups


def _runs(tasks: list[Task], cache, test: str) -> dict[str, np.ndarray]:
    """Per-sample metrics of every (training seed, noise seed) run stacked: (runs, N), plus the sample ids."""
    evals = [load_eval(t, cache) for t in tasks]
    out = {m: np.concatenate([e[f"{test}.{m}"] for e in evals]) for m in METRICS}
    for m in ("error_step", "iou_step"):
        out[m] = np.concatenate([e[f"{test}.{m}"] for e in evals]).mean(axis=0)
    for m in ("sample_id", "trace", "window"):
        out[m] = evals[0][f"{test}.{m}"]
    return out


def _row(runs: dict[str, np.ndarray], n_tasks: int) -> dict:
    row = {m if m != "miss" else "miss_rate": stats.cell(runs[m]) for m in METRICS}
    row["n_samples"] = int(runs["ade"].shape[1])
    row["n_runs"] = int(runs["ade"].shape[0])
    row["n_train_seeds"] = n_tasks
    return row


def build_tables(plan: Plan, cache, results: list[dict], profile, conformal: dict[str, dict]) -> tuple[dict, dict]:
    """(tables, curves): every table of results.json, and the per-step curves and training logs for figures."""
    summary = {t.train_key(): r for t, r in zip(plan.tasks, results, strict=True)}
    tables: dict = {}
    curves: dict = {"horizon": {}, "training": {}}
    per_sample: dict = {}
    groups = _group(plan.main)
    for (label, split), tasks in groups.items():
        spec = SPLITS[split]
        name = {"ood_line": "ood"}.get(split, split)
        for test in spec.tests:
            runs = _runs(tasks, cache, test)
            row = _row(runs, len(tasks))
            row["learned"] = bool(summary[tasks[0].train_key()]["learned"])
            key = name if test in ("test", "test_ood") else f"{name}:id"
            per_sample[(key, label)] = runs
            curves["horizon"].setdefault(key, {})[label] = {
                "error_step": runs["error_step"].tolist(),
                "iou_step": runs["iou_step"].tolist(),
            }
            if test == "test_id":
                tables.setdefault(name, {}).setdefault(label, {})["id"] = {m: row[m] for m in ("ade", "fde", "iou")}
                continue
            tables.setdefault(name, {}).setdefault(label, {}).update(row)
        if split == "id":
            record = load_record(tasks[0], cache)
            curves["training"][label] = record.get("log", {})
    for name in ("ood", "ood_speed", "tracks"):
        for row in tables.get(name, {}).values():
            if "id" in row:
                row["ratio_ade"] = row["ade"]["mean"] / row["id"]["ade"]["mean"]
    if plan.cross:
        for (label, _), tasks in _group(plan.cross).items():
            runs = _runs(tasks, cache, "test_ood")
            row = _row(runs, len(tasks))
            row["id"] = {
                m: v for m, v in _row(_runs(tasks, cache, "test_id"), len(tasks)).items() if m in ("ade", "fde", "iou")
            }
            row["ratio_ade"] = row["ade"]["mean"] / row["id"]["ade"]["mean"]
            row["learned"] = bool(summary[tasks[0].train_key()]["learned"])
            tables.setdefault("tracks", {})[label] = row
            per_sample[("tracks", label)] = runs
    tables["paired"] = _paired(tables, per_sample, profile)
    tables["speed"] = _by_speed(plan, per_sample, tables.get("id", {}))
    curves["along_track"] = _along_track(plan, per_sample)
    if plan.ablations:
        tables["ablations"] = _ablations(plan, cache, tables, per_sample, profile)
    if plan.features:
        tables["features"] = _features(plan, cache, per_sample, profile)
    if plan.wheelbase:
        tables["wheelbase"] = _wheelbase(plan, cache)
    tables["coverage"] = {label: c["coverage"] for label, c in conformal.items()}
    tables["aci"] = {label: c["aci"] for label, c in conformal.items()}
    tables["training"] = _training(plan, summary)
    return tables, curves


def _paired(tables: dict, per_sample: dict, profile) -> dict:
    """For each table: every learned predictor against the best baseline and against the best learned one,
    and every physics-constrained one against the LSTM and CV where those comparisons do not already pair
    them (`vs_lstm`, `vs_cv`)."""
    out: dict = {}
    for name in ("id", "id_blocks", "ood", "ood_speed", "tracks"):
        table = tables.get(name)
        if not table:
            continue
        learned = [k for k, r in table.items() if r.get("learned")]
        baselines = [k for k, r in table.items() if not r.get("learned")]
        best = {}
        if baselines:
            best["baseline"] = min(baselines, key=lambda k: table[k]["ade"]["mean"])
        if learned:
            best["learned"] = min(learned, key=lambda k: table[k]["ade"]["mean"])
        rows = {}
        for label in learned:
            a = per_sample[(name, label)]
            against = dict(best)
            if is_physics(label):  # the physics verdict's comparisons, where the best ones do not make them
                if "lstm" in table and best.get("learned") not in (label, "lstm"):
                    against["lstm"] = "lstm"
                if "cv" in table and best.get("baseline") != "cv":
                    against["cv"] = "cv"
            for kind, other in against.items():
                if other == label:
                    continue
                b = per_sample[(name, other)]
                _same_samples(a, b, name, label, other)
                result = stats.paired_bootstrap(
                    a["ade"].mean(axis=0),
                    b["ade"].mean(axis=0),
                    stats.clusters(a["trace"], a["window"]),
                    profile.bootstrap,
                )
                key = f"vs_{kind}" if kind in ("lstm", "cv") else f"vs_best_{kind}"
                rows.setdefault(label, {})[key] = {"against": other, **result}
        out[name] = rows
    return out


def _same_samples(a, b, name, la, lb) -> None:
    if not np.array_equal(a["sample_id"], b["sample_id"]):
        raise RuntimeError(f"table {name}: {la} and {lb} were scored on different samples; cannot pair them")


def _ablations(plan: Plan, cache, tables: dict, per_sample: dict, profile) -> dict:
    """Every ablation row, with its ADE difference to its predictor's reference row (`vs_<predictor>`)."""
    out = {}
    groups = _group(plan.ablations)
    for ref, variants in ABLATIONS.items():
        reference_label = variants[0][0]
        if (reference_label, "id") not in groups:
            continue
        reference = _runs(groups[(reference_label, "id")], cache, "test")
        for label, _ in variants:
            tasks = groups[(label, "id")]
            runs = reference if label == reference_label else _runs(tasks, cache, "test")
            row = _row(runs, len(tasks))
            row["config"] = tasks[0].entry.config
            row["epochs"] = tasks[0].epochs
            if label != reference_label:
                _same_samples(runs, reference, "ablations", label, ref)
                row[f"vs_{ref}"] = stats.paired_bootstrap(
                    runs["ade"].mean(axis=0),
                    reference["ade"].mean(axis=0),
                    stats.clusters(runs["trace"], runs["window"]),
                    profile.bootstrap,
                )
            out[label] = row
    if "ctrv" in tables.get("id", {}) and "ctrv_paper" in tables.get("id", {}):
        a, b = per_sample[("id", "ctrv_paper")], per_sample[("id", "ctrv")]
        out["ctrv: yaw rate from the last two samples (paper)"] = {
            **{k: tables["id"]["ctrv_paper"][k] for k in ("ade", "fde", "iou", "heading", "miss_rate", "n_samples")},
            "config": {"mode": "paper"},
            "vs_ctrv": stats.paired_bootstrap(
                a["ade"].mean(axis=0), b["ade"].mean(axis=0), stats.clusters(a["trace"], a["window"]), profile.bootstrap
            ),
        }
    return out


def _features(plan: Plan, cache, per_sample: dict, profile) -> dict:
    """The feature ablations on the race-line split: per variant its OOD row with the ID reference and the
    OOD / ID ratio, and paired OOD ADE differences to constant velocity and to the predictor's reference."""
    out = {}
    cv = per_sample.get(("ood", "cv"))
    groups = _group(plan.features)
    race_line = {label: _runs(tasks, cache, "test_ood") for (label, _), tasks in groups.items()}
    for (label, _), tasks in groups.items():
        predictor = tasks[0].entry.predictor
        ood = race_line[label]
        row = _row(ood, len(tasks))
        same_lines = _runs(tasks, cache, "test_id")
        row["id"] = {m: stats.cell(same_lines[m]) for m in ("ade", "fde", "iou")}
        row["ratio_ade"] = row["ade"]["mean"] / row["id"]["ade"]["mean"]
        row["predictor"], row["config"], row["epochs"] = predictor, tasks[0].entry.config, tasks[0].epochs
        reference = feature_label(predictor, FEATURE_REFERENCE)
        against = {"vs_cv": cv} if cv is not None else {}
        if label != reference:
            against["vs_reference"] = race_line[reference]
        for key, other in against.items():
            _same_samples(ood, other, "features", label, "cv" if key == "vs_cv" else reference)
            row[key] = stats.paired_bootstrap(
                ood["ade"].mean(axis=0),
                other["ade"].mean(axis=0),
                stats.clusters(ood["trace"], ood["window"]),
                profile.bootstrap,
            )
        out[label] = row
    return out


#: Edges (m/s) of the speed bins of the "speed" table: the car's speed at the last observed step.
SPEED_BINS = (0.0, 2.0, 4.0, 6.0, 7.0, math.inf)


def _by_speed(plan: Plan, per_sample: dict, id_table: dict) -> dict:
    """In-distribution ADE by the car's speed at the last observed step, for every predictor of the "id"
    table, with the test windows' mean speed and each predictor's ADE per unit speed (the least-squares
    slope through 0, in seconds). Every error grows with the distance a car covers in the 0.6 s horizon, so a
    track driven faster gives larger errors for the same predictor."""
    if not id_table:
        return {}
    ds = plan.data.load(progress=False)
    position = {int(i): k for k, i in enumerate(ds.meta["sample_id"])}
    some = per_sample[("id", next(iter(id_table)))]
    speed = ds.history[[position[int(i)] for i in some["sample_id"]], -1, 3].astype(np.float64)
    bins = np.digitize(speed, SPEED_BINS[1:-1])
    out = {
        "mean_speed": float(speed.mean()),
        "bins": [[lo, hi] for lo, hi in zip(SPEED_BINS[:-1], SPEED_BINS[1:], strict=True)],
        "counts": [int(np.count_nonzero(bins == b)) for b in range(len(SPEED_BINS) - 1)],
        "ade": {},
        "ade_per_speed_s": {},
    }
    for label in id_table:
        runs = per_sample[("id", label)]
        _same_samples(runs, some, "speed", label, next(iter(id_table)))
        ade = runs["ade"].mean(axis=0)
        out["ade"][label] = [float(ade[bins == b].mean()) if n else None for b, n in enumerate(out["counts"])]
        out["ade_per_speed_s"][label] = float(np.sum(ade * speed) / np.sum(speed * speed))
    return out


#: Bins of the Frenet s along the lap for the where-on-the-track curves.
ALONG_TRACK_BINS = 48
#: The tests whose errors are placed along the track: the paper's split and the held-out race line.
ALONG_TRACK_TESTS = ("id", "ood")


def _along_track(plan: Plan, per_sample: dict) -> dict:
    """Where on the track the errors occur: every predictor's ADE (mean over runs and the windows of a bin) by
    the centerline's Frenet s at the last observed step, on the in-distribution and race-line tests, with the
    centerline's curvature along the lap to read the bends from."""
    tests = [name for name in ALONG_TRACK_TESTS if any(key == name for key, _ in per_sample)]
    if not tests:
        return {}
    ds = plan.data.load(progress=False)
    track = plan.data.tracks[0].load()
    position = {int(i): k for k, i in enumerate(ds.meta["sample_id"])}
    edges = np.linspace(0.0, track.length, ALONG_TRACK_BINS + 1)
    grid = np.linspace(0.0, track.length, 8 * ALONG_TRACK_BINS, endpoint=False)
    out = {
        "length": track.length,
        "edges": edges.tolist(),
        "curvature": {"s": grid.tolist(), "kappa": track.curvature(grid).tolist()},
        "tests": {},
    }
    for name in tests:
        labels = [label for key, label in per_sample if key == name]
        some = per_sample[(name, labels[0])]
        s = ds.context[[position[int(i)] for i in some["sample_id"]], -1].astype(np.float64)
        bins = np.clip(np.digitize(s, edges[1:-1]), 0, ALONG_TRACK_BINS - 1)
        counts = np.bincount(bins, minlength=ALONG_TRACK_BINS)
        ade = {}
        for label in labels:
            runs = per_sample[(name, label)]
            _same_samples(runs, some, "along-track", label, labels[0])
            sums = np.bincount(bins, weights=runs["ade"].mean(axis=0), minlength=ALONG_TRACK_BINS)
            ade[label] = [float(v / n) if n else None for v, n in zip(sums, counts, strict=True)]
        out["tests"][name] = {"counts": counts.tolist(), "ade": ade}
    return out


def _wheelbase(plan: Plan, cache) -> dict:
    points = []
    for (_, _), tasks in _group(plan.wheelbase).items():
        runs = _runs(tasks, cache, "test")
        points.append(
            {"wheelbase": tasks[0].entry.config["wheelbase"], **{m: stats.cell(runs[m]) for m in ("ade", "fde", "iou")}}
        )
    points.sort(key=lambda p: p["wheelbase"])
    w = [p["wheelbase"] for p in points]
    return {"points": points, "r": {m: stats.pearson(w, [p[m]["mean"] for p in points]) for m in ("ade", "fde", "iou")}}


def _training(plan: Plan, summary: dict) -> dict:
    out: dict = {}
    for t in plan.tasks:
        r = summary[t.train_key()]
        if r["learned"]:
            cell = out.setdefault(t.entry.label, {}).setdefault(t.split, {"seconds": [], "n_parameters": 0})
            cell["seconds"].append(r["seconds"])
            cell["n_parameters"] = r["n_parameters"]
            cell["n_train"] = r["n_train"]
    return out


# --- markdown ----------------------------------------------------------------------------------------------


def _ms(c: dict, digits: int = 4) -> str:
    return f"{c['mean']:.{digits}f} ± {c['std']:.{digits}f}"


def _p(values, i: int) -> str:
    return "" if values is None else f"{values[i]:.4f}"


def _table(heads: list[str], rows: list[list[str]]) -> str:
    lines = ["| " + " | ".join(heads) + " |", "|" + "|".join("---" for _ in heads) + "|"]
    return "\n".join(lines + ["| " + " | ".join(r) + " |" for r in rows])


def _sorted(table: dict) -> list[str]:
    return sorted(table, key=lambda k: table[k]["ade"]["mean"])


def id_table(results: dict, name: str = "id") -> str:
    table = results["tables"].get(name, {})
    miss = f"miss rate (FDE > {results['config']['miss_threshold']:g} m)"
    heads = [
        "predictor",
        "ADE m",
        "FDE m",
        "IoU",
        "heading rad",
        miss,
        f"paper ADE ({paper.PAPER_TRACK})",
        "paper FDE",
        "paper IoU",
    ]
    rows = []
    for label in _sorted(table):
        r = table[label]
        ref = paper.ID.get(paper.paper_row(label) or "") if name == "id" else None
        rows.append(
            [
                f"`{label}`",
                _ms(r["ade"]),
                _ms(r["fde"]),
                _ms(r["iou"], 3),
                _ms(r["heading"], 4),
                _ms(r["miss_rate"], 3),
                _p(ref, 0),
                _p(ref, 1),
                _p(ref, 2),
            ]
        )
    return _table(heads, rows)


def ood_table(results: dict, name: str = "ood") -> str:
    table = results["tables"].get(name, {})
    with_paper = name == "ood"
    heads = ["predictor", "ID ADE", "ID FDE", "ID IoU", "OOD ADE", "OOD FDE", "OOD IoU", "OOD / ID ADE"]
    if with_paper:
        heads += [f"paper ID ADE ({paper.PAPER_TRACK})", "paper OOD ADE", "paper OOD / ID"]
    rows = []
    for label in _sorted(table):
        r = table[label]
        row = [
            f"`{label}`",
            _ms(r["id"]["ade"]),
            _ms(r["id"]["fde"]),
            _ms(r["id"]["iou"], 3),
            _ms(r["ade"]),
            _ms(r["fde"]),
            _ms(r["iou"], 3),
            f"{r['ratio_ade']:.2f}",
        ]
        if with_paper:
            ref = paper.OOD.get(paper.paper_row(label) or "")
            row += (
                ["", "", ""]
                if ref is None
                else [f"{ref[0][0]:.4f}", f"{ref[1][0]:.4f}", f"{ref[1][0] / ref[0][0]:.2f}"]
            )
        rows.append(row)
    return _table(heads, rows)


def paired_table(results: dict) -> str:
    rows = []
    for name, table in results["tables"].get("paired", {}).items():
        for label, comparisons in table.items():
            for kind, c in comparisons.items():
                verdict = ("better" if c["high"] < 0 else "worse") if c["significant"] else "no clear difference"
                rows.append(
                    [
                        name,
                        f"`{label}`",
                        f"`{c['against']}`"
                        + (f" (best {kind.removeprefix('vs_best_')})" if kind.startswith("vs_best_") else ""),
                        f"{c['diff']:+.4f}",
                        f"[{c['low']:+.4f}, {c['high']:+.4f}]",
                        verdict,
                    ]
                )
    return _table(["table", "predictor", "against", "ADE difference m", "95% interval", "verdict"], rows)


#: The paper's best row (lowest ADE), which the physics verdict holds the best physics-constrained predictor to.
PAPER_BEST = min(paper.ID, key=lambda k: paper.ID[k][0])


def is_physics(label: str) -> bool:
    """A physics-constrained predictor: PCMP and its variants (a network's controls through a vehicle model)."""
    return label.startswith("pcmp")


def best_physics(table: dict) -> str | None:
    """The learned physics-constrained predictor of `table` with the lowest ADE (None: there is none)."""
    physics = [k for k in table if table[k].get("learned") and is_physics(k)]
    return min(physics, key=lambda k: table[k]["ade"]["mean"]) if physics else None


def paired_difference(paired: dict, label: str, other: str) -> dict | None:
    """The paired ADE difference `label` - `other` of one table's comparisons, found from either side."""
    for c in paired.get(label, {}).values():
        if c["against"] == other:
            return c
    for c in paired.get(other, {}).values():
        if c["against"] == label:
            return {**c, "diff": -c["diff"], "low": -c["high"], "high": -c["low"]}
    return None


def _beats(paired: dict, label: str, other: str) -> tuple[bool | None, str]:
    """Whether `label` has the lower ADE than `other` with a paired 95% interval below zero (None: the run
    did not pair them), and the evidence as text."""
    c = paired_difference(paired, label, other)
    if c is None:
        return None, "not paired"
    return c["high"] < 0, f"{c['diff']:+.4f} [{c['low']:+.4f}, {c['high']:+.4f}]"


def _word(better: bool | None) -> str:
    return "" if better is None else (": better" if better else ": not better")


def _status(checks: list[bool | None]) -> str:
    """A goal's mark: met if every check passed, missed if one failed, else not measured."""
    if any(c is False for c in checks):
        return "missed"
    return "met" if all(c is True for c in checks) else "not measured"


#: The out-of-distribution tables the physics verdict reads, with how it names each.
OOD_SPLITS = (("ood", "Race line"), ("ood_speed", "Speed factor {fastest} unseen"), ("tracks", "Held-out tracks"))


def speed_factors(results: dict) -> tuple[float, ...]:
    """The speed factors of a run's datasets (the dataset's own unless the run set them with --speeds)."""
    return tuple(results.get("config", {}).get("speeds") or SPEED_FACTORS)


def _factor(value: float) -> str:
    """A speed factor as the leaderboard writes it: 0.85, 1.0."""
    text = f"{value:g}"
    return text if "." in text else f"{text}.0"


def _listed(values) -> str:
    """'a', 'a and b', 'a, b and c' of speed factors."""
    words = [_factor(v) for v in values]
    return words[0] if len(words) == 1 else ", ".join(words[:-1]) + " and " + words[-1]


def physics_verdict(results: dict) -> str:
    """Does physics help? The best physics-constrained predictor in distribution against the paper's best row
    and the LSTM, then on each out-of-distribution table against CV and the LSTM, whichever way it comes out;
    empty without an in-distribution table holding a physics-constrained predictor and the LSTM. Where the
    best is not in an OOD table, the physics-constrained predictor of that table with the lowest ID ADE
    stands in (chosen before looking at its OOD error)."""
    tables, paired = results["tables"], results["tables"].get("paired", {})
    table = tables.get("id", {})
    best = best_physics(table)
    if best is None or "lstm" not in table:
        return ""
    r = table[best]
    ade, fde, iou = r["ade"]["mean"], r["fde"]["mean"], r["iou"]["mean"]
    p_ade, p_fde, p_iou = paper.ID[PAPER_BEST]
    matches = ade <= p_ade and fde <= p_fde and iou >= p_iou
    beats, evidence = _beats(paired.get("id", {}), best, "lstm")
    status = _status([matches, beats])
    verb = {True: "beats", False: "does not beat", None: "was not paired with"}[beats]
    lines = [
        f"- **In distribution** ({status}). The best physics-constrained predictor, `{best}`, reaches ADE "
        f"{ade:.4f}, FDE {fde:.4f}, IoU {iou:.3f}: it {'matches' if matches else 'does not match'} the "
        f"paper's best row (PCMP + curriculum on {paper.PAPER_TRACK}, {p_ade:.4f} / {p_fde:.4f} / "
        f"{p_iou:.4f}). Its ADE minus the LSTM's is {evidence}: it {verb} the LSTM (goal: a 95% interval "
        "below zero)."
    ]
    statuses = [status]
    fastest = _factor(max(speed_factors(results)))
    for name, title in OOD_SPLITS:
        title = title.format(fastest=fastest)
        ood = tables.get(name, {})
        candidates = [k for k in ood if ood[k].get("learned") and is_physics(k)]
        if "lstm" not in ood or "cv" not in ood or not candidates:
            continue
        label = best if best in ood else min(candidates, key=lambda k: ood[k]["id"]["ade"]["mean"])
        cv_ok, cv_text = _beats(paired.get(name, {}), label, "cv")
        lstm_ok, lstm_text = _beats(paired.get(name, {}), label, "lstm")
        ratio, lstm_ratio = ood[label]["ratio_ade"], ood["lstm"]["ratio_ade"]
        statuses.append(_status([cv_ok, lstm_ok, ratio < lstm_ratio]))
        stand_in = "" if label == best else f" (`{best}` is not in this table)"
        versus_cv = f"CV {ood['cv']['ade']['mean']:.4f} ({cv_text}{_word(cv_ok)})"
        versus_lstm = f"the LSTM {ood['lstm']['ade']['mean']:.4f} ({lstm_text}{_word(lstm_ok)})"
        digits = 2 if round(ratio, 2) != round(lstm_ratio, 2) else 3
        lines.append(
            f"- **{title}** ({statuses[-1]}). `{label}`{stand_in}: OOD ADE {ood[label]['ade']['mean']:.4f}, "
            f"against {versus_cv} and {versus_lstm}; OOD / ID ADE {ratio:.{digits}f} against the LSTM's "
            f"{lstm_ratio:.{digits}f} ({'lower' if ratio < lstm_ratio else 'not lower'})."
            + _ratio_reason(ood, label, lstm_ok, ratio >= lstm_ratio)
            + "".join(
                _where_behind(results.get("curves", {}).get("along_track", {}), name, label, other)
                for other, ok in (("cv", cv_ok), ("lstm", lstm_ok))
                if ok is False
            )
        )
    defaults = _defaults_versus_cv(tables.get("ood", {}), paired.get("ood", {}))
    if defaults:
        statuses.append(defaults[0])
        lines.append(defaults[1])
    intro = (
        "The goals: in distribution, the best physics-constrained predictor matches the paper's best row and "
        "beats the LSTM; out of distribution, it beats constant velocity and the LSTM with a lower OOD / ID "
        "ratio than the LSTM's; on the race line, every learned default beats constant velocity. Differences "
        "are paired (cluster bootstrap, as above); `better` needs the 95% interval below zero."
    )
    out = [intro, "", *lines]
    if any(s != "met" for s in statuses):
        out += [
            "",
            "Where a goal is missed, the error-by-speed table shows at which speeds the errors grow, the "
            "error-vs-horizon figure when, the error-along-the-track figure where on the lap, and the physics "
            "floor (below) the best ADE each vehicle model allows any network.",
        ]
    return "\n".join(out)


def _defaults_versus_cv(ood: dict, paired: dict) -> tuple[str, str] | None:
    """(status, line) of the goal that every learned default (every learned predictor but the `*_paper`
    presets, which are held to the paper's table) beats constant velocity on the race line; None without CV or
    a learned default in the table."""
    defaults = [k for k in _sorted(ood) if ood[k].get("learned") and not k.endswith("_paper")]
    if "cv" not in ood or not defaults:
        return None
    checks = [(k, *_beats(paired, k, "cv")) for k in defaults]
    status = _status([ok for _, ok, _ in checks])
    cells = "; ".join(f"`{k}` {ood[k]['ade']['mean']:.4f} ({text}{_word(ok)})" for k, ok, text in checks)
    return status, (
        f"- **Every learned default beats CV on the race line** ({status}). OOD ADE against CV "
        f"{ood['cv']['ade']['mean']:.4f}: {cells}. The `*_paper` presets keep the paper's inputs and training "
        "and are held to the paper's table instead."
    )


def stretches_behind(along: dict, test: str, label: str, other: str) -> list[tuple[float, float]]:
    """The stretches of the lap (start and end s, m; neighbouring bins merged) where `label`'s ADE on `test`
    exceeds `other`'s, from the along-the-track curves."""
    t = along.get("tests", {}).get(test, {}).get("ade", {})
    if label not in t or other not in t:
        return []
    edges, out = along["edges"], []
    for i, (a, b) in enumerate(zip(t[label], t[other], strict=True)):
        if a is None or b is None or a <= b:
            continue
        if out and out[-1][1] == edges[i]:
            out[-1] = (out[-1][0], edges[i + 1])
        else:
            out.append((edges[i], edges[i + 1]))
    return out


#: How the verdict names the predictors it compares with.
NAMES = {"cv": "CV", "lstm": "the LSTM"}


def _where_behind(along: dict, test: str, label: str, other: str) -> str:
    """Where on the lap `label` loses to `other` (a sentence; empty without along-the-track curves)."""
    if test not in along.get("tests", {}):
        return ""
    stretches = stretches_behind(along, test, label, other)
    name = NAMES.get(other, f"`{other}`")
    if not stretches:
        return f" Along the lap its mean ADE is at most {name}'s in every stretch."
    where = ", ".join(f"{lo:.0f}-{hi:.0f}" for lo, hi in stretches)
    n = round(sum(hi - lo for lo, hi in stretches) / (along["edges"][1] - along["edges"][0]))
    return (
        f" Along the lap (the error-along-the-track figure) its ADE exceeds {name}'s in {n} of "
        f"{len(along['edges']) - 1} stretches, at s = {where} m."
    )


#: How far (relative) from the paper's ADE and FDE a row may be to count as reproducing it (issue 14's bar).
REPRODUCED_WITHIN = 0.2


def _test_speed(results: dict) -> float | None:
    return results["tables"].get("speed", {}).get("mean_speed")


def _ratio_reason(ood: dict, label: str, beats_lstm: bool | None, ratio_missed: bool) -> str:
    """Why a predictor that beats the LSTM out of distribution can miss the ratio goal: its in-distribution
    error (the denominator) is lower by more, in proportion."""
    if not (beats_lstm and ratio_missed):
        return ""
    mine, lstm = ood[label], ood["lstm"]
    id_gain = 1.0 - mine["id"]["ade"]["mean"] / lstm["id"]["ade"]["mean"]
    ood_gain = 1.0 - mine["ade"]["mean"] / lstm["ade"]["mean"]
    return (
        f" It beats the LSTM on both sides, by {100 * id_gain:.1f}% in distribution (the ratio's denominator) and "
        f"{100 * ood_gain:.1f}% out of it, so its ratio is the higher one."
    )


def _reproduction(ratios: tuple[float, ...]) -> str:
    """ "yes" when every ratio to the paper's number lies within `REPRODUCED_WITHIN` of 1, else "no" with the
    direction when all ratios share one."""
    if all(abs(r - 1.0) <= REPRODUCED_WITHIN for r in ratios):
        return "yes"
    if all(r < 1.0 for r in ratios):
        return "no: lower error"
    return "no: higher error" if all(r > 1.0 for r in ratios) else "no"


def _reproduction_summary(where: str, verdicts: dict[str, str]) -> str:
    """One sentence: which rows reproduce the paper's, and which miss it on either side."""

    def named(labels) -> str:
        return ", ".join(f"`{k}`" for k in labels) or "none"

    yes = [k for k, v in verdicts.items() if v == "yes"]
    lower = [k for k, v in verdicts.items() if v == "no: lower error"]
    higher = [k for k, v in verdicts.items() if v == "no: higher error"]
    return (
        f"{where} {len(yes)} of {len(verdicts)} reproduce the paper's row ({named(yes)}); lower error than the "
        f"paper's: {named(lower)}; higher: {named(higher)}."
    )


def speeds_section(runs: list[dict], default: dict | None) -> str:
    """The body of the leaderboard's section on runs at other speed factors (`--speeds`): for each run, every
    predictor the paper has a row for, its in-distribution ADE, FDE and IoU beside the paper's and, for a run
    on the track of `default` (the published run at the dataset's own speeds, if any), beside the same
    predictor there; and whether it comes within `REPRODUCED_WITHIN` of the paper's ADE and FDE."""
    low, high = paper.PAPER_MEAN_SPEED
    out = [
        f"Every error grows with the distance a car covers in the 0.6 s horizon (the error-by-speed table), and "
        f"the tables above drive the default track more than twice as fast as the paper's traces ({low:.1f} to "
        f"{high:.1f} m/s on {paper.PAPER_TRACK}). These runs drive slower (`--speeds`), to compare with the "
        f"paper's columns at the paper's speeds. A row reproduces the paper when its ADE and FDE both lie within "
        f"{REPRODUCED_WITHIN:.0%} of the paper's."
    ]
    for run in runs:
        c, table = run["config"], run["tables"].get("id", {})
        same_track = default is not None and default["track"] == run["track"]
        base = default["tables"].get("id", {}) if same_track else {}
        speed, base_speed = _test_speed(run), _test_speed(default) if same_track else None
        out += [
            "",
            f"`{run['command']}` at commit `{run['commit']}`, {run_time(run)}: track `{run['track']}`, speed factors "
            f"{_listed(speed_factors(run))}, {c['train_seeds']} training seed(s), {c['epochs']} epochs, "
            f"{c['noise_seeds']} noise seeds; its in-distribution test windows average {speed:.2f} m/s"
            + (f", those of the tables above {base_speed:.2f} m/s." if base_speed else "."),
            "",
        ]
        heads = ["predictor", "paper ADE / FDE / IoU", "ADE / FDE / IoU here", "x paper (ADE, FDE)", "reproduced"]
        if base:
            heads[4:4] = ["at the default speeds", "x paper (ADE, FDE)"]
        rows, verdicts = [], {"here": {}, "default": {}}
        for label in _sorted(table):
            ref = paper.ID.get(paper.paper_row(label) or "")
            if ref is None:
                continue
            cells = [f"`{label}`", f"{ref[0]:.4f} / {ref[1]:.4f} / {ref[2]:.4f}"]
            for where, row in (("here", table[label]), ("default", base.get(label))):
                if where == "default" and not base:
                    continue
                if row is None:
                    cells += ["", ""]
                    continue
                ade, fde, iou = (row[m]["mean"] for m in ("ade", "fde", "iou"))
                ratios = (ade / ref[0], fde / ref[1])
                verdicts[where][label] = _reproduction(ratios)
                cells += [f"{ade:.4f} / {fde:.4f} / {iou:.3f}", f"{ratios[0]:.2f}, {ratios[1]:.2f}"]
            cells.append(verdicts["here"][label])
            rows.append(cells)
        out += [_table(heads, rows), "", _reproduction_summary("At these speeds", verdicts["here"])]
        if base:
            out[-1] += " " + _reproduction_summary("At the default speeds", verdicts["default"])
        if "cv" in table:
            out[-1] += (
                f" Constant velocity, which the paper does not report, scores ADE {table['cv']['ade']['mean']:.4f}"
                + (f" here and {base['cv']['ade']['mean']:.4f} at the default speeds" if "cv" in base else " here")
                + ": how much a track at a speed asks of a predictor."
            )
    return "\n".join(out)


def coverage_table(results: dict) -> str:
    rows = []
    for label, kinds in results["tables"].get("coverage", {}).items():
        for kind, levels in kinds.items():
            for level, cells in levels.items():
                what = "single-step" if level == "single" else "trajectory"
                vals = []
                for test in ("all_lines", "id", "ood"):
                    c = cells.get(test)
                    if c is None:
                        vals += ["", ""]
                        continue
                    if math.isfinite(c["area_m2"]):
                        vals += [f"{100 * c['coverage']:.2f}", f"{c['area_m2']:.3f}"]
                    else:
                        vals += [f"unbounded (n_cal {c['n_cal']})", "∞"]
                rows.append([f"`{label}`", kind, f"{level} ({what})", *vals])
    heads = [
        "predictor",
        "region",
        "level (coverage of)",
        "all lines %",
        "area m²",
        "ID lines %",
        "area m²",
        "race line (OOD) %",
        "area m²",
    ]
    return _table(heads, rows)


def aci_table(results: dict) -> str:
    rows = []
    for label, kinds in results["tables"].get("aci", {}).items():
        for kind, c in kinds.items():
            rows.append(
                [
                    f"`{label}`",
                    kind,
                    f"{100 * c['static_coverage']:.2f}",
                    f"{100 * c['aci_coverage']:.2f}",
                    f"{100 * c['unbounded_fraction']:.1f}",
                    "yes" if c["within_bound"] else "NO",
                ]
            )
    return _table(
        ["predictor", "region (joint level)", "static %", "ACI %", "ACI unbounded %", "within ACI's bound"], rows
    )


def ablation_table(results: dict) -> str:
    rows = []
    for label, r in results["tables"].get("ablations", {}).items():
        key = next((k for k in r if k.startswith("vs_")), None)
        c, ref = (None, "") if key is None else (r[key], key.removeprefix("vs_"))
        rows.append(
            [
                label,
                _ms(r["ade"]),
                _ms(r["fde"]),
                _ms(r["iou"], 3),
                "" if c is None else f"{_interval(c)} vs `{ref}`",
            ]
        )
    return _table(
        ["variant (same epochs and seeds as its reference)", "ADE m", "FDE m", "IoU", "ADE difference, 95% interval"],
        rows,
    )


def _interval(c: dict | None) -> str:
    return "" if c is None else f"{c['diff']:+.4f} [{c['low']:+.4f}, {c['high']:+.4f}]"


def feature_table(results: dict) -> str:
    table = results["tables"].get("features", {})
    order = {variant: i for i, (variant, _) in enumerate(FEATURE_ABLATIONS)}

    def variant(label: str) -> str:
        return label.removeprefix(f"{table[label]['predictor']}: ")

    rows = []
    for label in sorted(table, key=lambda k: (table[k]["predictor"], order.get(variant(k), len(order)))):
        r = table[label]
        rows.append(
            [
                f"`{r['predictor']}`",
                variant(label),
                _ms(r["id"]["ade"]),
                _ms(r["ade"]),
                f"{r['ratio_ade']:.2f}",
                _interval(r.get("vs_cv")),
                _interval(r.get("vs_reference")),
            ]
        )
    return _table(
        [
            "predictor",
            "inputs",
            "ID ADE m",
            "OOD ADE m",
            "OOD / ID",
            "OOD ADE vs `cv`, 95% interval",
            "OOD ADE vs all inputs, 95% interval",
        ],
        rows,
    )


def speed_table(results: dict) -> str:
    t = results["tables"].get("speed")
    if not t:
        return ""
    edges = [f"{lo:g}-{hi:g} m/s" if math.isfinite(hi) else f">= {lo:g} m/s" for lo, hi in t["bins"]]
    heads = ["predictor", *(f"{e} ({n:,})" for e, n in zip(edges, t["counts"], strict=True)), "ADE / speed s"]
    ids = results["tables"]["id"]
    rows = [
        [
            f"`{label}`",
            *("" if v is None else f"{v:.4f}" for v in t["ade"][label]),
            f"{t['ade_per_speed_s'][label]:.4f}",
        ]
        for label in _sorted(ids)
        if label in t["ade"]
    ]
    low, high = paper.PAPER_MEAN_SPEED
    return (
        f"The test windows' mean speed is {t['mean_speed']:.2f} m/s; the paper's traces average about {low:.1f} to "
        f"{high:.1f} m/s (two laps of {paper.PAPER_TRACK}'s 343.4 m in 225 to 254 s). Every error grows with "
        "the distance a car covers in the 0.6 s horizon, so the paper's columns compare with ours only at "
        "similar speeds: CTRV as in the authors' code (`ctrv_paper`) grows almost in proportion (its yaw rate "
        "from two noisy headings is about 1.4 rad/s off), so its ADE / speed times the paper's mean speed "
        "estimates its ADE on the paper's traces. Cells: ADE (m) in distribution by the speed at the last "
        "observed step (windows per bin in the header); the last column is the least-squares slope of ADE "
        "against speed through 0.\n\n" + _table(heads, rows)
    )


def wheelbase_table(results: dict) -> str:
    w = results["tables"].get("wheelbase")
    if not w:
        return ""
    rows = [[f"{p['wheelbase']:.4g}", _ms(p["ade"]), _ms(p["fde"]), _ms(p["iou"], 3)] for p in w["points"]]
    r = w["r"]
    return _table(["wheelbase m", "ADE m", "FDE m", "IoU"], rows) + (
        f"\n\nPearson R against the wheelbase: ADE {r['ade']:.2f}, FDE {r['fde']:.2f}, IoU {r['iou']:.2f} "
        "(paper: ADE 0.95, IoU -0.93)."
    )


def run_time(results: dict, digits: int = 1) -> str:
    """How long the run took. A run that resumed from its stage cache says so: its duration is that of its last
    invocation only, so the trainings' own wall times (summed over tasks, from the cache) are given as well."""
    jobs = results["machine"].get("jobs", 1)
    trained = sum(
        sum(cell.get("seconds", [])) for splits in results["tables"].get("training", {}).values()
        for cell in splits.values()
    )  # fmt: skip
    return duration_text(results["duration_s"], trained, jobs, "trainings", digits)


def duration_text(duration_s: float, worked_s: float, jobs: int, what: str, digits: int = 1) -> str:
    """A run's duration; for a run that read finished work back from its cache (its `what`'s own wall times,
    `worked_s` in all, exceed what `jobs` workers could do in `duration_s`), says so and gives those times."""
    minutes = duration_s / 60
    if worked_s / 60 > 1.2 * jobs * minutes:
        return (
            f"{minutes:.{digits}f} min for its last invocation, which resumed from the stage cache (the {what}' "
            f"own wall times add up to {worked_s / 60:.0f} min over {jobs} workers)"
        )
    return f"{minutes:.{digits}f} min"


def render_leaderboard(results: dict, figures: dict[str, str]) -> str:
    """The whole leaderboard.md of a run."""
    c = results["config"]
    m = results["machine"]
    tables = results["tables"]
    speeds = sorted(speed_factors(results))
    out = [
        "# f1race leaderboard",
        "",
        f"Generated by `{results['command']}` at commit `{results['commit']}`, profile `{results['profile']}` "
        f"({c['profile_description']}), on {m['cpus']} CPUs ({m['platform']}), started {results['started']}, "
        f"{run_time(results)}. Do not edit by hand: rerun the command.",
        "",
        f"Track `{results['track']}`; {c['samples']:,} windows requested ({c['n_samples']:,} generated: "
        f"{4 * 2 * len(speeds)} traces of {c['duration_s']:g} s = 4 lines x 2 drivers x {len(speeds)} speed factors"
        f"{'' if c.get('speeds') is None else f' ({_listed(speeds)}, set with --speeds)'}"
        "); epochs "
        f"{c['epochs'] if c['epochs'] is not None else 'each predictor’s own'}; {c['train_seeds']} training "
        f"seed(s) on the paper's tables, {c['noise_seeds']} noise seeds (sigma 0.01 on x, y, theta, v of the "
        f"inputs). Cells are mean ± std over training seeds x noise seeds of the test-set mean. The paper's "
        f"columns are its own numbers on {paper.PAPER_TRACK} (350 epochs, 30 noise seeds).",
    ]
    if results["profile"] != "paper":
        out += [
            "",
            f"**Scale.** This is the `{results['profile']}` profile, not the paper's scale: "
            f"{c['epochs'] if c['epochs'] is not None else 'default'} epochs where the paper trains 350, "
            f"{c['train_seeds']} training seed(s) and {c['noise_seeds']} noise seeds where it uses 30. The "
            "`*_paper` presets (the authors' SGD or Adam at lr 1e-3 on raw world-frame inputs) converge far more "
            "slowly than the project's defaults, so at this budget their rows say little about the paper's "
            "method; `python -m benchmarks.run --profile paper` measures them at full length.",
        ]
    if results.get("track_problems"):
        out += ["", "**Track problems** (`track_problems`): " + "; ".join(results["track_problems"])]
    sections = [
        ("## In distribution (the paper's split: window-interleaved 80/10/10 of every trace)", id_table(results)),
        ("## Out of distribution: trained on center/left/right, tested on the race line", ood_table(results)),
        (
            "## In distribution, step-disjoint blocks (no recorded step shared between splits)",
            id_table(results, "id_blocks") if tables.get("id_blocks") else "",
        ),
        (
            f"## Speed shift: trained on speed factors {_listed(speeds[:-1])}, tested on {_factor(speeds[-1])}",
            ood_table(results, "ood_speed") if tables.get("ood_speed") else "",
        ),
        (
            "## Across tracks: trained on "
            + ", ".join(c.get("cross_train_tracks", []))
            + "; tested on held-out "
            + ", ".join(c.get("cross_test_tracks", [])),
            ood_table(results, "tracks") if tables.get("tracks") else "",
        ),
        ("## Paired comparisons (ADE difference on the same test samples, cluster bootstrap)", paired_table(results)),
        ("## Does physics help? The best physics-constrained predictor against the goals", physics_verdict(results)),
        ("## Conformal regions at 95% (delta = 0.05)", coverage_table(results) if tables.get("coverage") else ""),
        ("## Adaptive conformal inference on the race-line stream", aci_table(results) if tables.get("aci") else ""),
        ("## Error by speed (in distribution)", speed_table(results)),
        ("## Ablations (in distribution)", ablation_table(results) if tables.get("ablations") else ""),
        (
            "## Which inputs fail out of distribution (trained on center/left/right, tested on the race line)",
            feature_table(results) if tables.get("features") else "",
        ),
        ("## Wheelbase sweep (PCMP, in distribution)", wheelbase_table(results)),
    ]
    notes = {
        "## Which inputs fail": "Each variant hides some inputs from the network (`drop_inputs`) or changes "
        "its training; same epochs and seeds as its reference. A negative difference means a lower ADE on the "
        "race line. A network can tell the recorded lines apart by their constant offset d and learn the track "
        "by its Frenet s; the race line's offset varies along the lap.",
        "## Paired comparisons": "A negative difference means the predictor's ADE is lower. Clusters of 10 "
        "consecutive windows of a trace are resampled, since neighbouring windows overlap in time.",
        "## Conformal regions": "Calibrated on the validation windows (a fitting part of "
        f'{100 * c["conformal_fit_fraction"]:.0f}% and a calibration part sharing no recorded step; for "multi" '
        "the fitting part shrinks so that the calibration part holds the 2,399 windows its union bound needs), "
        "noise seed 0. "
        '"all lines": the model of the paper\'s split on its test windows. "ID lines" and "race line": the '
        "model trained on center/left/right, calibrated on those lines, evaluated on their test windows and on "
        "the held-out race line. single = every step (union over x/y), multi = the whole trajectory by a union "
        "bound over steps and dims, joint = one max-normalised score per trajectory. Paper (rectangle, "
        "single-step x and y): 94.95%; multi-step: 99.84%.",
    }
    for title, body in sections:
        if not body:
            continue
        out += ["", title, ""]
        for prefix, note in notes.items():
            if title.startswith(prefix):
                out += [note, ""]
        out.append(body)
    if figures:
        out += ["", "## Figures", ""]
        for caption, path in figures.items():
            out += [f"**{caption}**", "", f"![{caption}]({path})", ""]
    return "\n".join(out).rstrip() + "\n"


def terminal_summary(results: dict) -> str:
    return "In distribution (the paper's split):\n" + id_table(results)
