"""Evaluation of policies and estimators: seeded Monte Carlo runs, the paper's Table 2 redone,
and the leaderboard.

| module | idea |
|---|---|
| `metrics.py` | E_ae / E_me per run over the window t >= t_eval, mean/std over runs, tracking RMSE, success, IQM + bootstrap CI |
| `policies.py` | the policy protocol (`reset(seed)`, `act(observations)`) and policy specs (`random`, `hover`, baseline names, `module:callable`, `sb3:PATH.zip`) |
| `episode.py` | one episode: the policy flies, every named estimator runs side by side on the same observations |
| `runner.py` | episodes in worker processes, resumable output folder |
| `results.py` | `results.json` (SPEC.md's format), validator, Markdown table |
| `figures.py` | flight, estimates vs truth with the Monte Carlo spread, tracking error |
| `table2.py` | the paper's Table 2: published values, ours, ratios |
| `leaderboard.py` | the fixed, versioned task set and LEADERBOARD.md / leaderboard.json |
| `cli.py` | `evaluate_main`, `table2_main`, `leaderboard_main` |
"""
