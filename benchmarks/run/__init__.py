"""The benchmark harness: `python -m benchmarks.run [--profile smoke|quick|paper] ...` (see `cli`).

Modules: `profiles` (what a run measures, at what scale), `plan` (tracks, splits, predictor entries, tasks),
`tasks` (train + evaluate, conformal regions; run in workers), `executor` (local processes), `store` (the
stage cache), `stats` (means, paired bootstrap), `report` (tables, leaderboard.md), `figures`, `paper` (the
paper's numbers), `cli` (the command).
"""
