"""The harness's profiles: how much data, training and repetition a run spends, in one frozen dataclass each.

`smoke` exercises every stage on a tiny grid (CI runs it), `quick` (the default) is the paper's grid on the
default track with short training, `paper` is the paper's scale plus the sweeps. Pick one with
`python -m benchmarks.run --profile NAME`; `--seeds`, `--predictors` and `--track` override parts of it.
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass

import predictors

#: The paper's dataset size (Tumu et al. 2023: 43,358 windows of 24 traces).
PAPER_SAMPLES = 43_358
#: The paper's wheelbase sweep runs from 0.0802 to 1.5002 m.
PAPER_WHEELBASES = (0.0802, 0.165, 0.2476, 0.3302, 0.5, 0.75, 1.0, 1.5002)


@dataclass(frozen=True)
class Profile:
    """What one run of the harness measures, and at what scale."""

    name: str
    """Profile name (`--profile`)."""
    description: str
    """One line for `--help` and the leaderboard header."""
    samples: int
    """Windows of the main dataset: each of the 24 traces records a fixed duration chosen to give this many
    (the paper's 43,358 by default), so the size does not depend on the track's length."""
    epochs: int | None
    """Training epochs of every learned predictor; None keeps each predictor's own default (350 for the
    `*_paper` presets, 100 for the project's)."""
    train_seeds: int
    """Independent trainings per predictor and split (table rows: mean +- std over training x noise seeds)."""
    noise_seeds: int
    """Sensor-noise draws of every test set (the paper averages over 30)."""
    predictors: tuple[str, ...] | None = None
    """Predictors of the main tables; None means every registered predictor but those in `leave_out`."""
    leave_out: tuple[str, ...] = ()
    """Registered predictors the main tables skip when `predictors` is None (unless `--predictors` names
    them)."""
    splits: tuple[str, ...] = ("id", "id_blocks", "ood_line", "ood_speed")
    """Splits of the main tables (`benchmarks.run.plan.SPLITS`)."""
    ood_seeds: int | None = None
    """Training seeds of the "ood_line" table (the paper's second); None means `train_seeds`."""
    side_seeds: int = 1
    """Training seeds of the side tables (ablations, wheelbase sweep, across tracks, and the splits other
    than "id" and "ood_line")."""
    side_epochs: int | None = None
    """Epochs of the side tables' trainings; None means `epochs`."""
    ablations: bool = True
    """Train the ablations in distribution (`benchmarks.run.plan.ABLATIONS`) of the predictors in the run: PCMP's
    the paper leaves open (dynamics, integrator, bounds, input frame), `pcmp_st`'s start and corrections."""
    feature_ablations: tuple[str, ...] = ("lstm", "pcmp")
    """Predictors (those in the run) of the feature ablations on the race-line split
    (`benchmarks.run.plan.FEATURE_ABLATIONS`: which inputs let a predictor fail out of distribution); empty
    for none."""
    wheelbases: tuple[float, ...] = ()
    """PCMP wheelbases of the sweep (the paper's figure); empty for none."""
    speeds: tuple[float, ...] | None = None
    """Speed factors of every dataset's grid (fractions of each line's speed profile, at least two: the speed
    shift holds out the fastest); None: the dataset's own, `f1race_env.controllers.SPEED_FACTORS` (0.75, 0.85,
    1.0). `--speeds 0.32,0.36,0.42` drives the default track at about the paper's mean speed."""
    cross_tracks: tuple[tuple[str, ...], tuple[str, ...]] | None = None
    """(training tracks, held-out test tracks) of the across-tracks table; None for none."""
    cross_samples: int = 0
    """Windows per track of the across-tracks datasets."""
    cross_predictors: tuple[str, ...] = ("cv", "ctrv", "lstm", "pcmp", "pcmp_curriculum", "pcmp_st")
    """Predictors of the across-tracks table (those registered)."""
    conformal_top: int = 2
    """Conformal regions are calibrated for the best this-many predictors (by in-distribution ADE) and CTRV."""
    conformal_fit_fraction: float = 0.4
    """Share of the validation windows that fits the CQR quantiles; the rest calibrates (0.4 leaves the 2,399
    calibration windows that bounded "multi" regions need on a paper-size split)."""
    bootstrap: int = 2000
    """Bootstrap resamples of the paired comparisons."""
    miss_threshold: float = 1.0
    """A sample is a miss when its final displacement error exceeds this (m)."""

    def __post_init__(self) -> None:
        for name in ("samples", "train_seeds", "noise_seeds", "side_seeds", "bootstrap", "ood_seeds"):
            value = getattr(self, name)
            if name == "ood_seeds" and value is None:
                continue
            if isinstance(value, bool) or not isinstance(value, int) or value < 1:
                raise ValueError(f"profile {self.name!r}: {name} must be an integer >= 1, got {value!r}")
        for name in ("epochs", "side_epochs"):
            value = getattr(self, name)
            if value is not None and (isinstance(value, bool) or not isinstance(value, int) or value < 1):
                raise ValueError(f"profile {self.name!r}: {name} must be an integer >= 1 or None, got {value!r}")
        if not 0.0 < self.conformal_fit_fraction < 1.0:
            raise ValueError(
                f"profile {self.name!r}: conformal_fit_fraction must lie in (0, 1), got {self.conformal_fit_fraction!r}"
            )
        if not self.miss_threshold > 0:
            raise ValueError(f"profile {self.name!r}: miss_threshold must be > 0, got {self.miss_threshold!r}")
        if not isinstance(self.leave_out, tuple) or any(n not in predictors.available() for n in self.leave_out):
            raise ValueError(
                f"profile {self.name!r}: leave_out must be a tuple of registered predictors "
                f"({', '.join(predictors.available())}), got {self.leave_out!r}"
            )
        if any(not w > 0 for w in self.wheelbases):
            raise ValueError(f"profile {self.name!r}: wheelbases must be > 0, got {self.wheelbases!r}")
        if self.speeds is not None:
            speeds = tuple(float(v) for v in self.speeds)
            if len(set(speeds)) < 2 or any(not 0.0 < v <= 2.0 for v in speeds):
                raise ValueError(
                    f"profile {self.name!r}: speeds must be at least two distinct speed factors in (0, 2], got "
                    f"{self.speeds!r}"
                )
            object.__setattr__(self, "speeds", tuple(sorted(set(speeds))))

    @property
    def speeds_suffix(self) -> str:
        """What names a run at its own speed factors: "" for the dataset's, else "-speeds-<factors>"."""
        return speeds_suffix(self.speeds)

    def default_predictors(self) -> tuple[str, ...]:
        """The predictors of the main tables when `--predictors` is not given."""
        if self.predictors is not None:
            return self.predictors
        return tuple(name for name in predictors.available() if name not in self.leave_out)

    def replace(self, **changes) -> Profile:
        """A copy with some fields changed (e.g. from command-line options)."""
        return dataclasses.replace(self, **changes)


PROFILES: dict[str, Profile] = {
    p.name: p
    for p in (
        Profile(
            name="smoke",
            description="every stage on a tiny grid (under a minute; CI runs it)",
            samples=1_200,
            epochs=2,
            train_seeds=1,
            noise_seeds=2,
            predictors=("cv", "ctrv", "lstm", "pcmp"),
            feature_ablations=("pcmp",),
            wheelbases=(0.2, 0.5),
            cross_tracks=(("hairpin",), ("generated-1",)),
            cross_samples=480,
            cross_predictors=("cv", "pcmp"),
            bootstrap=200,
        ),
        Profile(
            name="quick",
            description="the paper's grid on the default track, every predictor, short training, 5 noise seeds",
            samples=PAPER_SAMPLES,
            epochs=20,
            train_seeds=1,
            noise_seeds=5,
            cross_tracks=(("sweeper", "hairpin", "chicane", "speedway"), ("generated-1", "generated-2")),
            cross_samples=10_800,
            cross_predictors=("cv", "ctrv", "lstm", "pcmp", "pcmp_st"),
        ),
        Profile(
            name="paper",
            description="the paper's scale (350 epochs, 3 training seeds in distribution, 30 noise seeds) plus "
            "the sweeps (100 epochs)",
            samples=PAPER_SAMPLES,
            epochs=350,
            train_seeds=3,
            ood_seeds=1,
            noise_seeds=30,
            side_epochs=100,
            # pcmp_st trains at about half PCMP's speed (docs/performance.md): each single-track predictor
            # adds some 50 CPU-minutes, and both would take the profile past its 2 hours. The curriculum
            # variant trailed plain pcmp_st in distribution on the quick profile (ADE 0.0358 against 0.0346,
            # benchmarks/results/archive/quick-speedway-pcmp_st-6a2600a.json).
            leave_out=("pcmp_st_curriculum",),
            wheelbases=PAPER_WHEELBASES,
            cross_tracks=(("sweeper", "hairpin", "chicane", "speedway"), ("generated-1", "generated-2")),
            cross_samples=10_800,
        ),
    )
}
DEFAULT_PROFILE = "quick"


def speeds_suffix(speeds) -> str:
    """ "-speeds-0.32-0.36-0.42" for speed factors set with --speeds, "" for None (the dataset's own): the suffix
    of a run's default output folder and of its published name."""
    return "" if speeds is None else "-speeds-" + "-".join(f"{v:g}" for v in speeds)
