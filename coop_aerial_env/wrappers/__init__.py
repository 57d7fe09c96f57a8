"""Wrappers of the transport env and of the random family (PettingZoo ParallelEnv API).

| wrapper | file | what it does |
|---|---|---|
| `EstimatesWrapper(env, config="paper")` | `estimates.py` | runs `estimation.pipeline` inside each agent, appends its estimates (`est_*`) |
| `PrivilegedTruthWrapper(env)` | `privileged.py` | PRIVILEGED: appends the ground truth (`true_*`, same layout) |
| `ResidualActionWrapper(env, base="paper", scale=0.2)` | `residual.py` | action = base policy's + scale x agent's; the base injected (`base_policies.py`: a policy, a factory or a name) |
| `AgentIndexWrapper(env)` | `agent_id.py` | appends the agent's one-hot index, for parameter sharing |
| `TeamGymEnv(par_env)` | `gym_view.py` | Gymnasium single-agent view of any wrapped ParallelEnv |
| `EnvSpec(...).make()` | `factory.py` | picklable description of a wrapped env (subprocess vector envs, checkpoints) |

The appended slices are in `_layout.py`; `info[agent]["obs_slices"]` names every slice.
"""

from coop_aerial_env.wrappers.agent_id import AgentIndexWrapper
from coop_aerial_env.wrappers.estimates import EstimatesWrapper, pipeline_config
from coop_aerial_env.wrappers.factory import EnvSpec
from coop_aerial_env.wrappers.gym_view import TeamGymEnv
from coop_aerial_env.wrappers.privileged import PrivilegedTruthWrapper
from coop_aerial_env.wrappers.residual import ResidualActionWrapper

__all__ = ["AgentIndexWrapper", "EnvSpec", "EstimatesWrapper", "PrivilegedTruthWrapper", "ResidualActionWrapper",
           "TeamGymEnv", "pipeline_config"]
