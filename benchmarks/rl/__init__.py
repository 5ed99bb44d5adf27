"""The RL benchmark, `python -m benchmarks.rl`: PPO agents that see the opponents' predicted trajectories.

Modules: `profiles` (budgets), `assets` (the harness's predictor and regions), `arms` (what each arm observes),
`train` (one PPO run and its evaluation), `report` (tables, goal check, figure), `cli` (the command),
`scripted` (scripted reference policies on the same task).
"""
