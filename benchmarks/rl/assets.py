"""What the learned arms need, prepared once per run: the harness's trained predictor and its conformal regions.

The predictor is the harness's own: the in-distribution training (split "id", seed 0) of `benchmarks.run`'s
profile `harness_profile` on the RL track, trained through the harness's stage cache (so a finished
``python -m benchmarks.run`` run of that profile is reused, and this run's training is reused by it). By
default it is the learned predictor with the lowest in-distribution ADE in the harness's published results
(`benchmarks/results/<profile>-<track>.json`). The regions are split-conformal rotated rectangles at the
"single" level, delta 0.05, calibrated on the validation windows under the dataset's sensor noise.
"""

from __future__ import annotations

import json
from dataclasses import dataclass
from pathlib import Path

import predictors
from benchmarks.run.plan import build_plan, split_indices, track_source
from benchmarks.run.profiles import PROFILES as HARNESS_PROFILES
from benchmarks.run.store import read_json, write_json
from benchmarks.run.tasks import trained
from predictors.conformal import ConformalRegions, Trajectories

ROOT = Path(__file__).resolve().parents[2]
#: The predictor of the learned arms when the harness has published no results for the profile and track.
FALLBACK_PREDICTOR = "pcmp"
REGION_KIND, REGION_LEVEL, REGION_DELTA = "rectangle", "single", 0.05


@dataclass(frozen=True)
class Assets:
    """Paths the workers load the learned arms' predictor and regions from."""

    predictor: str
    """Registry name of the learned predictor."""
    train_key: str
    """The harness's cache key of its training: what it is, whatever folder it was saved in."""
    predictor_dir: str
    """Its saved folder (`predictors.load`)."""
    regions_path: str
    """Its saved `ConformalRegions`."""
    chosen_by: str
    """Why this predictor: the harness result it was picked from, or the fallback."""

    def load_predictor(self):
        return predictors.load(self.predictor_dir)

    def load_regions(self) -> ConformalRegions:
        return ConformalRegions.load(self.regions_path)


def best_learned(
    harness_profile: str, track: str, results_dir: Path = ROOT / "benchmarks" / "results"
) -> tuple[str, str]:
    """(registry name, reason) of the learned predictor with the lowest ID ADE in the harness's published
    results for `harness_profile` on `track`; `FALLBACK_PREDICTOR` when there are none."""
    path = results_dir / f"{harness_profile}-{track}.json"
    try:
        table = json.loads(path.read_text())["tables"]["id"]
    except (OSError, ValueError, KeyError):
        return FALLBACK_PREDICTOR, f"no published harness results at {path.name}: fallback {FALLBACK_PREDICTOR}"
    learned = {label: row for label, row in table.items() if row.get("learned") and label in predictors.available()}
    if not learned:
        return FALLBACK_PREDICTOR, f"no learned predictor in {path.name}: fallback {FALLBACK_PREDICTOR}"
    name = min(learned, key=lambda label: learned[label]["ade"]["mean"])
    return name, f"lowest ID ADE ({learned[name]['ade']['mean']:.4f} m) in {path.name}"


def prepare(harness_profile: str, track: str, cache: Path, out: Path, predictor: str | None = None) -> Assets:
    """Train (or reuse) the learned predictor through the harness's stage cache `cache`, calibrate its regions
    once, and return where they are (under `out`)."""
    name, reason = (predictor, "given with --predictor") if predictor else best_learned(harness_profile, track)
    plan = build_plan(HARNESS_PROFILES[harness_profile], track_source(track), (name,))
    task = next(t for t in plan.main if t.split == "id" and t.seed == 0)
    model, _ = trained(task, cache)
    model_dir = Path(cache) / "train" / task.train_key() / "model"
    regions_path = Path(out) / "regions" / f"{task.train_key()}-{REGION_KIND}-{REGION_LEVEL}"
    record = read_json(regions_path.with_suffix(".done.json"))
    if record is None or record.get("train_key") != task.train_key():
        ds = task.load_data()
        val = ds.subset(split_indices(ds, task.split)["val"]).noisy(0)
        regions = ConformalRegions.calibrate(
            None, Trajectories.from_data(model, val), kind=REGION_KIND, level=REGION_LEVEL, delta=REGION_DELTA, seed=0
        )
        regions.save(regions_path)
        write_json(regions_path.with_suffix(".done.json"), {"train_key": task.train_key()})
    return Assets(name, task.train_key(), str(model_dir), str(regions_path), reason)
