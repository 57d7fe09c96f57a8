"""coop-aerial: cooperative aerial manipulation of a payload with unknown mass and centre of mass.

Layout (the folders show the architecture):
- `sim/`: the simulation core - vehicle, payload, scenarios, PyBullet world, noise and odometry
  frames, mission, ground truth. Imports no RL library.
- `dynamics/`: the Pinocchio model of one aerial manipulator (M, C, g, Jacobians, input map).
- `estimation/`: observers and estimators of the paper (and ours).
- `control/`: controllers (the simple tracking controller; the paper's controller lives in `baselines`).
- `envs/`: the task's step over a batch of teams (`core.py`), the PettingZoo ParallelEnv (its K = 1
  view), the vector env (K teams; in worker processes), the Gymnasium views.
- `wrappers/`: observation wrappers.

Conventions: world frame z up, gravity -9.81 m/s^2 along z, SI units, angles in rad; paper-form agent
state q = [x, y, z, phi, theta, psi, eta1, eta2] (ZYX Euler) and its rate; Pinocchio's (q, v) with
a free-flyer base (quaternion x, y, z, w; body-frame base twist) where stated. Each agent measures in
its own odometry frame (`sim/noise.py`).

    import coop_aerial_env
    env = coop_aerial_env.parallel_env(scenario="two_bar", action_mode="thrust", noise="paper")
    venv = coop_aerial_env.vector_env(scenario="two_bar", num_envs=64)   # K teams as arrays
"""

from __future__ import annotations

__version__ = "0.1.0"
__all__ = ["parallel_env", "vector_env", "env", "raw_env", "__version__"]


def parallel_env(scenario="two_bar", action_mode="thrust", noise="paper", render_mode=None, **options):
    """The PettingZoo ParallelEnv (`coop_aerial_env.envs.transport.CoopAerialParallelEnv`; its
    docstring holds the tables of actions, observations, rewards and episode ends).

    `scenario="random"` gives the randomised-payload task family
    (`coop_aerial_env.envs.random_family`; `random_config=RandomPayloadConfig(...)` overrides its ranges).

        env = coop_aerial_env.parallel_env(scenario="two_bar", noise="paper")
        obs, infos = env.reset(seed=0)
        obs, rewards, terminations, truncations, infos = env.step(
            {agent: env.action_space(agent).sample() for agent in env.agents})

    Arguments (the `grasp`, `infos`, `obs_dtype` and the rest go through `options`):
    """
    if isinstance(scenario, str) and scenario == "random":
        from coop_aerial_env.envs.random_family import make_random_env

        return make_random_env(config=options.pop("random_config", None), action_mode=action_mode, noise=noise,
                               render_mode=render_mode, **options)
    from coop_aerial_env.envs.transport import CoopAerialParallelEnv

    return CoopAerialParallelEnv(scenario=scenario, action_mode=action_mode, noise=noise,
                                 render_mode=render_mode, **options)


def vector_env(scenario="two_bar", num_envs: int = 16, num_workers: int = 1, wrapper=None, residual=None,
               residual_scale: float = 0.2, pipeline="paper", agent_index: bool = False, uncertainty: bool = False,
               **options):
    """K = `num_envs` teams of the task stepped as arrays (`coop_aerial_env.envs.vector.CoopAerialVectorEnv`;
    its docstring holds the shapes, the autoreset modes and the infos): observations (K, N, D),
    actions (K, N, A), rewards, terminations and truncations (K, N).

        venv = coop_aerial_env.vector_env(scenario="two_bar", num_envs=64)
        obs, infos = venv.reset(seed=0)              # team k seeded 0 + k
        obs, rewards, terminations, truncations, infos = venv.step(venv.action_space.sample())

    `options`: `autoreset_mode` ("next_step", "same_step", "disabled"), `teams_per_client`,
    `infos` ("minimal" by default here), and the single env's arguments.

    `num_workers` = W > 1 steps the teams in W worker processes, K / W each, through shared memory
    (`coop_aerial_env.envs.vector_workers.WorkerVectorEnv`: the same API and the same results, bit
    for bit; `start_method` "forkserver" (default) or "spawn", `worker_timeout` s); W = 1 (the
    default) is the in-process env (those two options then unused).

    The research configuration in the same call (`coop_aerial_env/wrappers/vector.py`; the same
    slices as the ParallelEnv wrappers): `wrapper` None, "estimates" (each agent's own estimates of
    the `pipeline` preset, "paper" / "first_order" / "improved", appended as `est_*`),
    "privileged" (the ground truth as `true_*`; sets `infos="full"`) or "estimates+privileged";
    `residual` None or a baseline variant ("paper", "first_order", "improved", "nominal"): actions
    become residuals, clip(base + residual_scale * a, -1, 1), over the batched scripted baseline;
    `agent_index` appends the agent one-hot; `uncertainty=True` (with "estimates") also the
    estimates' standard errors and converged flags (opt-in, docs/uncertainty.md). The wrappers run in this process (on the workers'
    shared observations when num_workers > 1).

        venv = coop_aerial_env.vector_env("two_bar", num_envs=64, wrapper="estimates", residual="paper")
    """
    from coop_aerial_env.wrappers.vector import WRAPPERS

    if wrapper not in WRAPPERS:
        raise ValueError(f"wrapper must be one of {WRAPPERS}, currently {wrapper!r}")
    if wrapper is not None and "privileged" in wrapper:
        options.setdefault("infos", "full")
    env = _vector_env(scenario, num_envs, num_workers, **options)
    if wrapper is None and residual is None and not agent_index and not uncertainty:
        return env
    from coop_aerial_env.wrappers.vector import wrap_vector_env

    try:
        return wrap_vector_env(env, wrapper=wrapper, residual=residual, residual_scale=residual_scale,
                               pipeline=pipeline, agent_index=agent_index, uncertainty=uncertainty)
    except Exception:
        env.close()
        raise


def _vector_env(scenario, num_envs, num_workers, **options):
    from coop_aerial_env.envs.vector_workers import DEFAULT_WORKER_TIMEOUT, check_worker_options

    num_workers, start_method, worker_timeout = check_worker_options(
        num_workers, options.pop("start_method", None), options.pop("worker_timeout", DEFAULT_WORKER_TIMEOUT))
    if num_workers == 1:
        from coop_aerial_env.envs.vector import CoopAerialVectorEnv

        return CoopAerialVectorEnv(scenario=scenario, num_envs=num_envs, **options)
    from coop_aerial_env.envs.vector_workers import WorkerVectorEnv

    return WorkerVectorEnv(scenario=scenario, num_envs=num_envs, num_workers=num_workers, start_method=start_method,
                           worker_timeout=worker_timeout, **options)


def _with_arguments(func):
    from coop_aerial_env.envs.arguments import ARGUMENTS_TABLE

    func.__doc__ = func.__doc__.rstrip() + "\n\n" + "\n".join("    " + line for line in ARGUMENTS_TABLE.splitlines())
    return func


parallel_env = _with_arguments(parallel_env)


def raw_env(**kwargs):
    """The AEC view, without PettingZoo's default wrappers; `kwargs` are `parallel_env`'s
    (`help(coop_aerial_env.parallel_env)`)."""
    from pettingzoo.utils.conversions import parallel_to_aec

    return parallel_to_aec(parallel_env(**kwargs))


def env(**kwargs):
    """The AEC view (PettingZoo's `parallel_to_aec` converter, with its order-enforcing wrapper);
    `kwargs` are `parallel_env`'s (`help(coop_aerial_env.parallel_env)`)."""
    from pettingzoo.utils import wrappers

    return wrappers.OrderEnforcingWrapper(raw_env(**kwargs))


def _register() -> None:
    try:
        import gymnasium
    except ImportError:  # pragma: no cover - gymnasium is a core dependency
        return
    if "CoopAerial-v0" not in gymnasium.registry:
        # make_vec("CoopAerial-v0", num_envs=K) without a vectorization mode takes the batched team
        # view (envs/gym_vector.py), as Gymnasium does for CartPole
        gymnasium.register(id="CoopAerial-v0", entry_point="coop_aerial_env.envs.gym_env:CoopAerialGymEnv",
                           vector_entry_point="coop_aerial_env.envs.gym_vector:CoopAerialTeamVectorEnv")


_register()
