"""The RL benchmark's numbers: per-arm means over seeds with intervals, the goal check, the markdown section
and the learning-curve figure.

Each run (arm, seed) is first reduced to the means of its evaluation episodes; an arm's figure is the mean
of its runs, its spread their standard deviation, and its interval the 95% Student-t interval of the mean
over seeds (none for a single seed): the seeds are the independent replicates, the episodes of one run are
not.
"""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
from scipy import stats

from benchmarks.rl.profiles import ARMS, CURVE_FIELDS

#: Per-episode scores reported for every arm: (key, column head, digits).
SCORES = (
    ("overtakes", "overtakes / episode", 2),
    ("collision", "collision rate", 2),
    ("off_track", "off-track rate", 2),
    ("lap_time_s", "lap time (s)", 1),
    ("return", "mean return", 1),
)


def seed_means(runs: list[dict]) -> dict[str, np.ndarray]:
    """Per score, the (seeds,) means over each run's evaluation episodes."""
    return {key: np.array([np.mean([float(e[key]) for e in run["episodes"]]) for run in runs]) for key, *_ in SCORES}


def interval(values: np.ndarray) -> dict:
    """Mean, standard deviation and 95% t-interval of per-seed values."""
    n = len(values)
    mean = float(np.mean(values))
    sd = float(np.std(values, ddof=1)) if n > 1 else 0.0
    half = float(stats.t.ppf(0.975, n - 1) * sd / math.sqrt(n)) if n > 1 else float("nan")
    return {"mean": mean, "std": sd, "low": mean - half, "high": mean + half, "n": n}


def summarize(results: list[dict]) -> dict:
    """The per-arm table, the throughput and the goal check of a run's results."""
    arms = {}
    for arm in ARMS:
        runs = [r for r in results if r["arm"] == arm]
        if not runs:
            continue
        means = seed_means(runs)
        errors = [r["prediction_error"] for r in runs if r.get("prediction_error")]
        costs = [r["predictor_seconds_per_decision"] for r in runs if r.get("predictor_seconds_per_decision")]
        arms[arm] = {
            "scores": {key: interval(values) for key, values in means.items()},
            "steps_per_second": float(np.mean([r["steps_per_second"] for r in runs])),
            "train_minutes": float(np.mean([r["train_seconds"] for r in runs]) / 60),
            "predictor_ms_per_decision": 1e3 * float(np.mean(costs)) if costs else None,
            "ade_all": _mean_of(errors, "ade_all"),
            "ade_near": _mean_of(errors, "ade_near"),
            "seeds": sorted(r["seed"] for r in runs),
        }
    return {"arms": arms, "goal": goal(arms), "training_overtakes": training_overtakes(results)}


def training_overtakes(results: list[dict], share: float = 0.2) -> dict | None:
    """Overtakes per training episode over the first and the last `share` of the environment steps, pooled over
    every run and per arm (the learning curves' episodes: rows of steps, return, then `CURVE_FIELDS`)."""
    budget = max((r["timesteps"] for r in results), default=0)

    def trend(runs: list[dict]) -> dict | None:
        rows = [row for r in runs for row in r.get("curve", [])]
        if not rows:
            return None
        steps, overtakes = np.array([row[0] for row in rows], dtype=float), np.array([row[2] for row in rows])
        first, last = steps <= share * budget, steps > (1.0 - share) * budget
        if not first.any() or not last.any():
            return None
        return {"first": float(overtakes[first].mean()), "last": float(overtakes[last].mean())}

    pooled = trend(results)
    if pooled is None:
        return None
    arms = {arm: t for arm in ARMS if (t := trend([r for r in results if r["arm"] == arm])) is not None}
    return {"share": share, **pooled, "arms": arms}


def _mean_of(rows: list[dict], key: str) -> float | None:
    values = [row[key] for row in rows if row.get(key) is not None]
    return float(np.mean(values)) if values else None


def goal(arms: dict) -> dict | None:
    """Issue 10's goal: the learned arm closes >= half of the none-to-oracle gap in overtakes per episode, at
    no higher collision rate, with a seed interval that does not overlap the none arm's."""
    if not {"none", "oracle", "learned"} <= set(arms):
        return None
    s = {arm: arms[arm]["scores"] for arm in ("none", "oracle", "learned")}
    gap = s["oracle"]["overtakes"]["mean"] - s["none"]["overtakes"]["mean"]
    closed = (s["learned"]["overtakes"]["mean"] - s["none"]["overtakes"]["mean"]) / gap if gap > 0 else float("nan")
    separate = s["learned"]["overtakes"]["low"] > s["none"]["overtakes"]["high"]
    safer = s["learned"]["collision"]["mean"] <= s["none"]["collision"]["mean"]
    return {
        "gap_closed": closed,
        "oracle_beats_none": gap > 0,
        "intervals_separate": bool(separate),
        "collision_not_higher": bool(safer),
        "met": bool(gap > 0 and closed >= 0.5 and separate and safer),
    }


def _cell(c: dict, digits: int) -> str:
    if c["n"] > 1:
        return f"{c['mean']:.{digits}f} ± {c['std']:.{digits}f} [{c['low']:.{digits}f}, {c['high']:.{digits}f}]"
    return f"{c['mean']:.{digits}f}"


def table(summary: dict) -> str:
    """The per-arm markdown table."""
    heads = ["arm", *(head for _, head, _ in SCORES), "pred. error all / near (m)", "PPO steps/s", "predictor ms"]
    lines = ["| " + " | ".join(heads) + " |", "|" + "---|" * len(heads)]
    for arm, row in summary["arms"].items():
        scores = [_cell(row["scores"][key], digits) for key, _, digits in SCORES]
        ade = (
            "–"
            if row["ade_all"] is None
            else f"{row['ade_all']:.3f} / " + ("–" if row["ade_near"] is None else f"{row['ade_near']:.3f}")
        )
        cost = "–" if row["predictor_ms_per_decision"] is None else f"{row['predictor_ms_per_decision']:.2f}"
        lines.append("| " + " | ".join([arm, *scores, ade, f"{row['steps_per_second']:.0f}", cost]) + " |")
    return "\n".join(lines)


def goal_sentence(summary: dict) -> str:
    """What the numbers say about the goal, in one paragraph, whichever way they came out."""
    g = summary["goal"]
    if g is None:
        return "The goal check needs the none, oracle and learned arms."
    if not g["oracle_beats_none"]:
        return _not_measurable(summary) + _training_trend(summary.get("training_overtakes"))
    verdict = "**Goal met.**" if g["met"] else "**Goal missed.**"
    return (
        f"{verdict} The learned arm closes {100 * g['gap_closed']:.0f}% of the gap between the no-prediction and "
        f"the oracle arm in overtakes per episode (goal: at least 50%); its seed interval "
        f"{'does not overlap' if g['intervals_separate'] else 'overlaps'} the no-prediction arm's; its collision "
        f"rate is {'not higher' if g['collision_not_higher'] else 'higher'}."
    )


def _training_trend(trend: dict | None) -> str:
    if trend is None:
        return ""
    pct = f"{100 * trend['share']:.0f}%"
    text = (
        f" In training, all arms together overtook {trend['first']:.3f} cars per episode over the first {pct} "
        f"of the steps and {trend['last']:.3f} over the last {pct}"
    )
    if trend["last"] < trend["first"]:
        text += (
            ": the passes of the exploring policies fell away as PPO learned to avoid the contacts that passing risks"
        )
    per_arm = trend.get("arms")  # absent from runs recorded before it was
    if per_arm:
        text += "; per arm, " + ", ".join(f"{arm} {t['first']:.2f} to {t['last']:.2f}" for arm, t in per_arm.items())
    return text + "."


def _not_measurable(summary: dict) -> str:
    """Why the goal cannot be checked: the oracle arm did not beat the no-prediction arm."""
    most = max(row["scores"]["overtakes"]["mean"] for row in summary["arms"].values())
    if most == 0.0:
        return (
            "**Goal not measurable here:** no arm overtook a single car in evaluation, the oracle included. "
            "At this budget PPO learns to drive behind the slower opponents without contact rather than to "
            "pass them, so there is no gap between the no-prediction and the oracle arm for predictions to "
            "close (see the learning curves)."
        )
    rates = {arm: summary["arms"][arm]["scores"]["overtakes"]["mean"] for arm in ("oracle", "none")}
    return (
        f"**Goal not measurable here:** the oracle arm overtook {rates['oracle']:.2f} cars per episode, not more "
        f"than the no-prediction arm's {rates['none']:.2f}, so there is no gap for the learned predictor to "
        "close; at this budget PPO has not learned to use future information (see the learning curves)."
    )


def _binned(steps: np.ndarray, values: np.ndarray, edges: np.ndarray) -> np.ndarray:
    """Mean of `values` in each bin of `steps` (NaN for an empty bin)."""
    n = len(edges) - 1
    bins = np.clip(np.digitize(steps, edges) - 1, 0, n - 1)
    counts = np.bincount(bins, minlength=n)
    sums = np.bincount(bins, values, minlength=n)
    return np.where(counts > 0, sums / np.maximum(counts, 1), np.nan)


def curves_figure(results: list[dict], timesteps: int, points: int, path: Path) -> str:
    """Learning curves (mean over seeds of the binned training-episode return and overtakes) as a PNG."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    edges = np.linspace(0, timesteps, points + 1)
    centers = 0.5 * (edges[1:] + edges[:-1])
    fig, axes = plt.subplots(1, 2, figsize=(11, 4))
    for arm in ARMS:
        runs = [r for r in results if r["arm"] == arm]
        if not runs:
            continue
        returns, overtakes = [], []
        for run in runs:
            rows = np.array(run["curve"], dtype=float).reshape(-1, 2 + len(CURVE_FIELDS))  # steps, return, fields
            returns.append(_binned(rows[:, 0], rows[:, 1], edges))
            overtakes.append(_binned(rows[:, 0], rows[:, 2], edges))
        label = f"{arm} ({len(runs)} seeds)"
        axes[0].plot(centers, np.nanmean(np.stack(returns), axis=0), label=label)
        axes[1].plot(centers, np.nanmean(np.stack(overtakes), axis=0), label=label)
    axes[0].set(xlabel="environment steps (decisions)", ylabel="training episode return", title="Return")
    axes[1].set(xlabel="environment steps (decisions)", ylabel="overtakes per training episode", title="Overtakes")
    for ax in axes:
        ax.grid(alpha=0.3)
    axes[1].legend(fontsize=8)
    fig.suptitle("PPO on F1RaceOvertake-v0: mean over seeds of the training episodes in each step bin")
    fig.tight_layout()
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return str(path)
