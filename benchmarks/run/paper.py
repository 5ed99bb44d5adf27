"""The PCMP paper's own numbers (Tumu, Lindemann, Nghiem, Mangharam, IEEE IV 2023), shown beside ours.

The paper's data come from the F1TENTH gym on the Spielberg track (1:10 scale), two laps per trace; every
table of the leaderboard labels these columns with that track.
"""

PAPER_TRACK = "Spielberg"
#: The paper's traces' mean speed (m/s), low and high: two laps of Spielberg's 343.4 m centerline in 225 to
#: 254 s (22.5k to 25.4k steps at 100 Hz, REFERENCE section 2).
PAPER_MEAN_SPEED = (2 * 343.4 / 254.0, 2 * 343.4 / 225.0)

#: Test set, all race lines, 30 noise seeds: (ADE m, FDE m, IoU).
ID = {
    "ctrv": (0.2568, 0.7400, 0.4364),
    "lstm": (0.0774, 0.1485, 0.6644),
    "pcmp": (0.0492, 0.1202, 0.7825),
    "pcmp_curriculum": (0.0454, 0.1064, 0.7970),
}

#: Trained on the centerline offsets, tested on them (ID) and on the race line (OOD): (ADE, FDE, IoU) each.
OOD = {
    "ctrv": ((0.2541, 0.7322, 0.4373), (0.2679, 0.7717, 0.4306)),
    "lstm": ((0.0698, 0.1411, 0.7027), (0.1528, 0.3026, 0.5312)),
    "pcmp": ((0.0593, 0.1517, 0.7495), (0.0559, 0.1468, 0.7409)),
    "pcmp_curriculum": ((0.0513, 0.1235, 0.7748), (0.0466, 0.1149, 0.7696)),
}

#: Conformal coverage (%) at 1 - delta = 95% on the test set: single-step and multi-step, per dim and joint.
COVERAGE = {
    "rectangle": {"single": (94.69, 94.86, 94.95), "multi": (99.61, 99.68, 99.84)},
    "frenet": {"single": (95.52, 94.87, 95.55), "multi": (98.65, 98.59, 99.49)},
}


def paper_row(label: str) -> str | None:
    """The paper's method a predictor of ours corresponds to: "pcmp_paper" and "pcmp" both to "pcmp"."""
    base = label.removesuffix("_paper")
    return base if base in ID else None
