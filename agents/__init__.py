"""Learning agents: Stable-Baselines3 PPO / SAC with parameter sharing (docs/agents.md).

`train.py` (`coop-aerial train`, `train_main(argv)`), `sb3_adaptor.py` (team ParallelEnv -> SB3
VecEnv slots), `policy.py` (checkpoint format, `TrainedPolicy` on the bare env), `compare.py`
(baseline-alone reference, learning-curve plot, throughput), `entries.py` (shipped checkpoints as
evaluation policies), `checkpoints/` (the trained entries and their logs).
"""
