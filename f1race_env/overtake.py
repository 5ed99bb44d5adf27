"""The overtaking task of F1Race-v0 (``task="overtake"``, registered as ``F1RaceOvertake-v0``).

The ego car starts behind 1 to 3 slower scripted opponents, all rolling, and scores by passing them:

- **Start** (`overtake_start`): the ego car at a random arc length on the centerline; the opponents
  ahead of it, each `gap` metres (uniform in its range) ahead of the car before it, on its own race line, at
  its line's profile speed times its speed factor (uniform in `speed_factors`). The ego car starts at the
  speed of the car just ahead of it. Cars beyond the episode's count (drawn from `opponents`) are taken off
  the track at once: absent from observations and contacts.
- **Overtake** (`PassCounter`): the ego car passes an opponent when its Frenet progress gets ahead of the
  opponent's; the pass counts once the ego car has *stayed* ahead for `hold` seconds. An opponent that
  gets back ahead after a counted pass costs the place again (``places_lost``), and a pass-and-fall-back
  within `hold` counts nothing. Crashed opponents are obstacles, not places.
- **Reward**: the race's reward terms plus ``overtake``: +`reward` per counted pass, -`reward` per lost place;
  and with `chase` > 0 the term ``chase``, a potential-based shaping term (`chase_potential`): `chase` per
  metre by which the ego car's lead over each racing opponent grows on the step, the lead clipped to
  +-`chase_reach` metres, so closing on a car ahead pays, and so does pulling away until `chase_reach`. The
  potential's change over an episode is bounded (by 2 `chase_reach` per opponent), so the shaping cannot
  outweigh what it leads to; dropping behind costs what closing in earned.
- **Line changes** (`line_changes` > 0): each opponent heads for another line at random moments
  (`f1race_env.line_changes.LineChangingCars`), so that its present state no longer gives its future away.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from f1race_env.racelines import RaceLine
from f1race_env.sim import states_on_path
from f1race_env.track import Track
from f1race_env.validation import check_int, coerce_finite_fields

TASKS = ("race", "overtake")


@dataclass(frozen=True)
class OvertakeTask:
    """Settings of the overtaking task (see the module docstring)."""

    opponents: tuple[int, int] = (1, 3)
    """Fewest and most opponents on the track in an episode (drawn uniformly; at most the env's n_opponents)."""
    speed_factors: tuple[float, float] = (0.7, 0.9)
    """Range of the opponents' speed factors (fractions of their line's speed profile), drawn uniformly."""
    gap: tuple[float, float] = (5.0, 10.0)
    """Range (m) of the start gap between consecutive cars, drawn uniformly."""
    hold: float = 1.0
    """Seconds the ego car must stay ahead of an opponent for the pass to count."""
    reward: float = 10.0
    """Reward per counted pass (and penalty per place lost again)."""
    chase: float = 0.0
    """Shaping reward per metre of lead gained on each racing opponent (module docstring); 0 for none."""
    chase_reach: float = 10.0
    """Metres of lead (either way) beyond which the shaping stops counting."""
    line_changes: float = 0.0
    """Line changes per second of each opponent, on average (0: every opponent holds its line). At random
    moments, which its present state does not give away, an opponent heads for another of the env's
    `opponent_lines` (`f1race_env.line_changes`)."""

    def __post_init__(self) -> None:
        lo, hi = (check_int("opponents", n, 0) for n in self.opponents)
        if not 1 <= lo <= hi:
            raise ValueError(f"opponents must be (fewest, most) with 1 <= fewest <= most, got {self.opponents!r}")
        for name in ("speed_factors", "gap"):
            pair = tuple(float(x) for x in getattr(self, name))
            if len(pair) != 2 or not (np.all(np.isfinite(pair)) and 0 < pair[0] <= pair[1]):
                raise ValueError(
                    f"{name} must be a range (low, high) with 0 < low <= high, got {getattr(self, name)!r}"
                )
            object.__setattr__(self, name, pair)
        if self.speed_factors[1] > 2.0:
            raise ValueError(f"speed_factors must lie in (0, 2], got {self.speed_factors!r}")
        object.__setattr__(self, "opponents", (lo, hi))
        coerce_finite_fields(self, ("hold", "reward", "chase", "chase_reach", "line_changes"))
        if self.hold < 0:
            raise ValueError(f"hold must be >= 0 s, got {self.hold!r}")
        if self.chase < 0 or self.chase_reach <= 0:
            raise ValueError(f"chase must be >= 0 and chase_reach > 0 m, got {self.chase!r} and {self.chase_reach!r}")
        if self.line_changes < 0:
            raise ValueError(f"line_changes must be >= 0 per second, got {self.line_changes!r}")


def chase_potential(lead: np.ndarray, racing: np.ndarray, reach: float) -> float:
    """The shaping potential: the sum over the racing opponents of the ego car's lead (m; negative behind)
    clipped to [-reach, reach]."""
    return float(np.clip(lead[racing], -reach, reach).sum())


def overtake_start(
    track: Track, lines: list[RaceLine], factors: np.ndarray, gaps: np.ndarray, s_ego: float
) -> np.ndarray:
    """Start states (1 + M, 7): the ego car at `s_ego` on the centerline, opponent k on `lines[k]` the sum
    of `gaps[:k + 1]` metres of centerline ahead, at `factors[k]` times its line's profile speed there; the
    ego car at the speed of the car just ahead."""
    s_opp = track.wrap_s(s_ego + np.cumsum(gaps))
    states = np.empty((1 + len(lines), 7))
    for k, (line, s) in enumerate(zip(lines, s_opp, strict=True)):
        s_line, _ = line.path.to_frenet(track.to_cartesian(np.array([s]), np.zeros(1)))
        speed = factors[k] * line.speed(s_line)
        states[1 + k] = states_on_path(line.path, s_line, 0.0, speed)[0]
    v_ego = states[1, 3] if len(lines) else 0.0
    states[0] = states_on_path(track, np.array([s_ego]), 0.0, v_ego)[0]
    return states


class PassCounter:
    """Counts the ego car's overtakes of M opponents from their Frenet progress (see the module docstring)."""

    def __init__(self, n_opponents: int, hold: float):
        self.hold = float(hold)
        self.ahead_since = np.full(n_opponents, np.nan)  # time the ego car got ahead (NaN: not ahead)
        self.counted = np.zeros(n_opponents, dtype=bool)  # the pass of the current lead is counted
        self.overtakes = 0
        self.places_lost = 0

    def update(self, lead: np.ndarray, racing: np.ndarray, now: float) -> tuple[int, int]:
        """One check at time `now` (s): `lead` (M,) metres the ego car is ahead of each opponent (negative:
        behind), `racing` (M,) whether each opponent is still a place to win. Returns (passes counted now,
        places lost now)."""
        ahead = (lead > 0.0) & racing
        lost = self.counted & ~ahead & racing
        self.counted &= ~lost
        self.ahead_since = np.where(ahead, np.where(np.isnan(self.ahead_since), now, self.ahead_since), np.nan)
        passed = ahead & ~self.counted & (now - self.ahead_since >= self.hold - 1e-9)
        self.counted |= passed
        gained, dropped = int(np.count_nonzero(passed)), int(np.count_nonzero(lost))
        self.overtakes += gained
        self.places_lost += dropped
        return gained, dropped
