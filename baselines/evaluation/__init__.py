"""Evaluation of policies and estimators: seeded Monte Carlo runs, the paper's Table 2 redone,
and the leaderboard.

| module | idea |
|---|---|
| `metrics.py` | E_ae / E_me per run over the window t >= t_eval, mean/std over runs, tracking RMSE, success, IQM + bootstrap CI |
| `policies.py` | the policy protocol (`reset(seed)`, `act(observations)`) and policy specs (`random`, `hover`, baseline names, `module:callable`, `sb3:PATH.zip`); their batched forms |
| `episode.py` | the episodes: the policy flies, every named estimator runs side by side on the same observations; `run_episodes` K at once on a vector env, `run_episode` one on the single env |
| `runner.py` | episodes in worker processes (`--batch` at once each), resumable output folder |
| `results.py` | `results.json` (SPEC.md's format), validator, Markdown table |
| `figures.py` | flight, estimates vs truth with the Monte Carlo spread, tracking error |
| `table2.py` | the paper's Table 2: published values, ours, ratios |
| `leaderboard.py` | the fixed, versioned task set and LEADERBOARD.md / leaderboard.json |
| `cli.py` | `evaluate_main`, `table2_main`, `leaderboard_main` |
"""
