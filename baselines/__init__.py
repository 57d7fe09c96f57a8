"""Baseline studies, the paper's scripted policy and the evaluation/leaderboard code.

Modules are imported on use (none is imported here: each pulls in the simulator or Pinocchio):

| module | idea |
|---|---|
| `observer_study` | tuning study of the two momentum observers: error vs convergence time, on recorded episodes (`python -m baselines.observer_study`; results in `docs/observer_study.md`) |
| `policy`, `planner`, `inverse_kinematics`, `sliding_mode`, `state_filter` | the paper's scripted baseline: estimators -> planner -> inverse kinematics -> sliding-mode controller |
| `evaluation` | seeded Monte Carlo evaluation, the paper's Table 2 redone, the leaderboard |
"""
