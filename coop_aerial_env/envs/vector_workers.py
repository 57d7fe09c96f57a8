"""K teams stepped in W worker processes: `coop_aerial_env.vector_env(..., num_workers=W)`.

## Description
`WorkerVectorEnv` has the API and the attributes of `CoopAerialVectorEnv` (`envs/vector.py`: its
tables of shapes, autoreset modes and infos hold here unchanged), so that an adapter can take
either. Worker w builds `CoopAerialVectorEnv(num_envs=K_w, **kwargs)` for its contiguous block of
teams k0 <= k < k0 + K_w (K split as evenly as possible, the first K mod W blocks one team
larger) and seeds its team k as the in-process env would (`reset(seed=s)`: the block gets
s + k0; a list of K seeds is split). Teams never touch each other, so the results are bit for bit
those of `num_workers=1` (`tests/test_vector_workers.py`), for any of the in-process env's
arguments (both grasp models, both action modes, the randomised family): the workers build the
in-process env from the same arguments, and raise what it raises.

## Processes
Start method `"forkserver"` (the default where the platform has it, else `"spawn"`;
`start_method=` overrides; `"fork"` is refused: it would copy the parent's PyBullet clients and
threads into the children). The fork server (one per parent process, started by the first env)
preloads this package's vector env (numpy, PyBullet, Pinocchio), so that a worker forks
ready-imported. Measured on a 2-core box, 2 workers of 4 teams: 0.4-0.6 s to a built env once the
fork server runs (1.1 s for the first env, which starts it), against 1.6-2.4 s every time with
`"spawn"` (every worker imports everything); each worker's PyBullet set-up (0.05-0.1 s per team)
is part of it, in parallel. Workers ignore SIGINT (the parent handles Ctrl-C). A script that builds a
`WorkerVectorEnv` at import must guard it with `if __name__ == "__main__":` (as any
multiprocessing code).

## Shared memory
One `multiprocessing.shared_memory` block per env, allocated once, holds one C-ordered (K, ...)
array per field, each at a 64-byte aligned offset; worker w maps rows k0:k0 + K_w of each (its
teams are contiguous), the parent maps the whole arrays (`SharedLayout`):

| field | shape | dtype | written by |
|---|---|---|---|
| `actions` | (K, N, A) | float64 | parent (validated, before each `step`) |
| `obs` | (K, N, D) | `obs_dtype` | workers |
| `rewards` | (K, N) | float64 | workers |
| `terminations`, `truncations` | (K, N) | bool | workers |
| `info.time` | (K,) | float64 | workers |
| `info.crash_code` | (K,) | int64 | workers |
| `info.reward_terms` | (K, N, 5) | float64 | workers |
| `info.agent_mask` | (K, N) | bool | workers |
| `info._ground_truth` | (K,) | bool | workers (`infos="full"`) |
| `final_obs`, `_final_obs` | (K, N, D), (K,) | `obs_dtype`, bool | workers (`autoreset_mode="same_step"`) |
| `final_state` | (K, 16 N + 13) | float64 | workers (`autoreset_mode="same_step"`) |

A step sends ("step",) down each worker's Pipe and gets back a small tuple (the infos' keys, and
whatever did not fit the table). Object-valued infos go over the pipe, pickled: `ground_truth`
(`infos="full"`; pickling a `GroundTruth` computes its lazily derived fields, so `infos="full"`
costs more here than in process) and `final_info` on steps where a team ended
(`autoreset_mode="same_step"`); so does any array the table does not hold (an infos key added
later, a dtype that differs): it still works, only slower. The parent returns copies (the arrays
are overwritten by the next call). `state()`, `ground_truth(k)` and `render()` (worker 0: team 0)
go over the pipe.

## Errors
The parent checks what spans the teams before any worker moves - the actions (shape, finite values
of present agents), `reset`'s seed and options, stepping ended teams with
`autoreset_mode="disabled"` - and raises the in-process env's exception with its message (team
indices global). An exception raised in a worker is raised in the parent as the same type with the
same message, its `__cause__` holding the worker's traceback; the env stays usable. A worker that
dies (a signal, an exit) raises `WorkerDied` naming it (index, pid, teams, signal), a worker that
does not answer within `worker_timeout` seconds `TimeoutError`; either closes the env (its other
workers stopped, its shared memory unlinked) - create a new one.

## Arguments
`WorkerVectorEnv(scenario="two_bar", num_envs=16, num_workers=2, start_method=None,
worker_timeout=600.0, **kwargs)`: `kwargs` are `CoopAerialVectorEnv`'s. `num_workers` an integer
1 <= W <= K; `worker_timeout` seconds (a positive number, or None: no limit) per answer of a worker,
construction included; dead workers are found at once either way.

## Lifecycle
`close()` stops the workers and unlinks the shared memory (idempotent); so does garbage collection
or interpreter exit of an env not closed (`weakref.finalize`). Later calls but `close()` raise
`ClosedEnvError`. Not copied or pickled (TypeError), as the in-process env.
"""

from __future__ import annotations

import copy
import dataclasses
import math
import multiprocessing as mp
import numbers
import pickle
import signal
import time
import weakref
from multiprocessing import shared_memory
from multiprocessing.connection import wait

import numpy as np
from gymnasium.vector.utils import batch_space

from coop_aerial_env.envs.core import REWARD_TERMS, state_size
from coop_aerial_env.envs.lifecycle import ClosedEnvError
from coop_aerial_env.envs.vector import CoopAerialVectorEnv, check_actions, reset_mask
from coop_aerial_env.processes import describe_exit

__all__ = ["WorkerVectorEnv", "WorkerDied", "SharedLayout", "START_METHODS", "check_worker_options", "split_teams"]

START_METHODS = ("forkserver", "spawn")
DEFAULT_WORKER_TIMEOUT = 600.0  # s, per answer of a worker
STARTUP_TIMEOUT = 120.0  # s, the least a worker is given to build its teams and answer
_ALIGN = 64  # bytes
_STEP_ARRAYS = ("obs", "rewards", "terminations", "truncations")
_FINAL_KEYS = ("final_obs", "_final_obs", "final_info", "_final_info", "final_state")
# the in-process env's attributes that do not depend on its number of teams (copied from worker 0)
_SHARED_ATTRIBUTES = ("n_agents", "possible_agents", "dt", "obs_slices", "single_observation_space",
                      "single_action_space", "autoreset_mode", "infos_mode", "obs_dtype", "render_mode",
                      "render_size", "scenario", "family", "config", "action_mode", "noise", "vehicle",
                      "grasp_points")


class WorkerDied(RuntimeError):
    """A worker process of a `WorkerVectorEnv` ended (killed by a signal, or exited). worker: its
    index; pid; teams: the `range` of teams it stepped; exitcode: -N when killed by signal N."""

    def __init__(self, message: str, worker: int, pid: int | None, teams: range, exitcode: int | None):
        super().__init__(message)
        self.worker, self.pid, self.teams, self.exitcode = worker, pid, teams, exitcode

    def __reduce__(self):
        return type(self), (str(self), self.worker, self.pid, self.teams, self.exitcode)


class _RemoteTraceback(Exception):
    """The traceback text of an exception raised in a worker (the `__cause__` of its re-raise)."""

    def __str__(self) -> str:
        return self.args[0]


def split_teams(num_envs: int, num_workers: int) -> list[range]:
    """The contiguous blocks of teams of W workers over K teams, as even as possible (the first
    K mod W one team larger)."""
    base, extra = divmod(num_envs, num_workers)
    blocks, k0 = [], 0
    for w in range(num_workers):
        k1 = k0 + base + (1 if w < extra else 0)
        blocks.append(range(k0, k1))
        k0 = k1
    return blocks


def _is_int(x) -> bool:
    return isinstance(x, numbers.Integral) and not isinstance(x, bool)


def check_worker_options(num_workers, start_method=None, worker_timeout=DEFAULT_WORKER_TIMEOUT) -> tuple:
    """(num_workers, start method, timeout) validated; start_method None gives the default."""
    if not _is_int(num_workers) or num_workers < 1:
        raise ValueError(f"num_workers must be an integer >= 1, currently {num_workers!r}")
    if start_method is None:
        start_method = "forkserver" if "forkserver" in mp.get_all_start_methods() else "spawn"
    elif start_method == "fork":
        raise ValueError("start_method='fork' is not supported: a forked worker would share the parent's PyBullet "
                         f"clients and threads; use one of {START_METHODS}")
    elif start_method not in START_METHODS:
        raise ValueError(f"start_method must be one of {START_METHODS} or None, currently {start_method!r}")
    elif start_method not in mp.get_all_start_methods():
        raise ValueError(f"start_method {start_method!r} is not available on this platform "
                         f"({mp.get_all_start_methods()})")
    if worker_timeout is not None:
        if isinstance(worker_timeout, bool) or not isinstance(worker_timeout, numbers.Real) \
                or not math.isfinite(worker_timeout) or worker_timeout <= 0:
            raise ValueError(f"worker_timeout must be a positive number of seconds or None, currently "
                             f"{worker_timeout!r}")
        worker_timeout = float(worker_timeout)
    return int(num_workers), start_method, worker_timeout


# ------------------------------------------------------------------ shared memory
@dataclasses.dataclass(frozen=True)
class SharedLayout:
    """Where each field's (K, *shape) C-ordered array sits in the shared block: fields are
    (name, per-team shape, dtype string, byte offset); size in bytes."""

    num_envs: int
    fields: tuple
    size: int

    @classmethod
    def build(cls, num_envs: int, specs) -> "SharedLayout":
        """specs: (name, per-team shape, dtype) in order; offsets aligned to 64 bytes."""
        fields, offset = [], 0
        for name, shape, dtype in specs:
            dtype = np.dtype(dtype)
            fields.append((name, tuple(int(n) for n in shape), dtype.str, offset))
            nbytes = num_envs * int(np.prod(shape, dtype=np.int64)) * dtype.itemsize
            offset += -(-nbytes // _ALIGN) * _ALIGN
        return cls(num_envs, tuple(fields), max(offset, _ALIGN))

    def views(self, buf, teams: range) -> dict:
        """numpy views of rows `teams` (contiguous) of every field, on the buffer `buf`."""
        out = {}
        for name, shape, dtype, offset in self.fields:
            dtype = np.dtype(dtype)
            row = int(np.prod(shape, dtype=np.int64)) * dtype.itemsize
            out[name] = np.ndarray((len(teams),) + shape, dtype=dtype, buffer=buf, offset=offset + teams.start * row)
        return out


def _layout(num_envs: int, attrs: dict) -> SharedLayout:
    n, d = attrs["single_observation_space"].shape
    obs_dtype = attrs["obs_dtype"]
    specs = [("actions", attrs["single_action_space"].shape, np.float64), ("obs", (n, d), obs_dtype),
             ("rewards", (n,), np.float64), ("terminations", (n,), bool), ("truncations", (n,), bool),
             ("info.time", (), np.float64), ("info.crash_code", (), np.int64),
             ("info.reward_terms", (n, len(REWARD_TERMS)), np.float64), ("info.agent_mask", (n,), bool)]
    if attrs["infos_mode"] == "full":
        specs.append(("info._ground_truth", (), bool))
    if attrs["autoreset_mode"] == "same_step":
        specs += [("final_obs", (n, d), obs_dtype), ("_final_obs", (), bool),
                  ("final_state", (state_size(n),), np.float64)]  # the in-process env's infos["final_state"]
    return SharedLayout.build(num_envs, specs)


def _release(shm: shared_memory.SharedMemory | None, unlink: bool) -> None:
    if shm is None:
        return
    try:
        shm.close()
    except BufferError:  # pragma: no cover - a view still referenced somewhere: unmapped when collected
        pass
    if unlink:
        try:
            shm.unlink()
        except FileNotFoundError:
            pass


# ------------------------------------------------------------------ the worker process
def _send_error(conn, exc: BaseException) -> None:
    import traceback

    tb = "".join(traceback.format_exception(type(exc), exc, exc.__traceback__))
    try:
        back = pickle.loads(pickle.dumps(exc))
        if type(back) is not type(exc) or str(back) != str(exc):
            raise TypeError("changed by pickling")
    except Exception:  # an exception that does not survive pickling: its type's name and text
        exc = RuntimeError(f"{type(exc).__name__}: {exc}")
    conn.send(("error", exc, tb))


def _reply(conn, command, *args) -> None:
    """Run command(*args) and send ("ok", its result), or ("error", exception, traceback)."""
    try:
        if command is None:
            raise ValueError("unknown worker command")
        result = command(*args)
    except Exception as exc:
        _send_error(conn, exc)
        return
    try:
        conn.send(("ok", result))
    except (pickle.PicklingError, TypeError, AttributeError) as exc:  # pickling failed: nothing was sent
        _send_error(conn, exc)


class _Server:
    """A worker's end: its in-process vector env, the shared views of its teams, and the commands."""

    def __init__(self, num_envs: int, kwargs: dict):
        self.env = CoopAerialVectorEnv(num_envs=num_envs, **kwargs)
        self.shm = None
        self.views: dict = {}
        self.same_step = self.env.autoreset_mode == "same_step"

    def attributes(self) -> dict:
        env = self.env
        attrs = {name: getattr(env, name) for name in _SHARED_ATTRIBUTES if hasattr(env, name)}
        attrs["metadata"] = dict(env.metadata)
        return attrs

    def serve(self, conn) -> None:
        while True:
            cmd, *args = conn.recv()
            if cmd == "close":
                self.close()
                conn.send(("ok", None))
                return
            _reply(conn, getattr(self, "do_" + cmd, None), *args)

    def close(self) -> None:
        self.env.close()
        self.views = {}
        _release(self.shm, unlink=False)
        self.shm = None

    # ---------------------------------------------------------- commands
    def do_attach(self, name: str, layout: SharedLayout, teams: range) -> None:
        self.shm = shared_memory.SharedMemory(name=name)
        self.views = layout.views(self.shm.buf, teams)

    def do_reset(self, seed, options):
        obs, infos = self.env.reset(seed=seed, options=options)
        return self._pack({"obs": obs}, infos)

    def do_step(self):
        obs, rewards, terminations, truncations, infos = self.env.step(self.views["actions"])
        return self._pack({"obs": obs, "rewards": rewards, "terminations": terminations,
                           "truncations": truncations}, infos)

    def do_state(self):
        return self.env.state()

    def do_ground_truth(self, k: int):
        return self.env.ground_truth(k)

    def do_render(self):
        return self.env.render()

    def _put(self, name: str, value) -> bool:
        view = self.views.get(name)
        if view is None or not isinstance(value, np.ndarray) or value.dtype != view.dtype or value.shape != view.shape:
            return False
        view[...] = value
        return True

    def _pack(self, arrays: dict, infos: dict) -> tuple:
        """Write what the shared table holds; return (the infos' keys in order, {what did not fit},
        whether a team of this block ended with autoreset_mode="same_step")."""
        extras = {}
        for name, value in arrays.items():
            if not self._put(name, value):
                extras[name] = value
        keys = [key for key in infos if key not in _FINAL_KEYS]
        for key in keys:
            if not self._put("info." + key, infos[key]):
                extras["info." + key] = infos[key]
        ended = self.same_step and "final_obs" in infos
        if ended:
            for name in ("final_obs", "_final_obs", "final_state"):
                if not self._put(name, infos[name]):
                    extras[name] = infos[name]
            extras["final_info"] = infos["final_info"]
        elif self.same_step and "final_obs" in self.views:
            self.views["final_obs"][...] = 0
            self.views["_final_obs"][...] = False
            self.views["final_state"][...] = 0
        return keys, extras, ended


def _worker_main(conn, num_envs: int, kwargs: dict) -> None:
    """A worker process: build the env, answer ("ok", attributes) or ("error", exception, traceback),
    then serve commands until ("close",) or the parent goes away."""
    signal.signal(signal.SIGINT, signal.SIG_IGN)  # the parent handles Ctrl-C and closes the workers
    server = None
    try:
        try:
            server = _Server(num_envs, kwargs)
        except Exception as exc:
            _send_error(conn, exc)
            return
        _reply(conn, server.attributes)
        server.serve(conn)
    except (EOFError, BrokenPipeError, ConnectionResetError):  # the parent went away
        pass
    finally:
        if server is not None:
            server.close()
        conn.close()


# ------------------------------------------------------------------ the parent's side
class _Pool:
    """The worker processes, their pipes and the shared block of one env; `shutdown` (the env's
    finalizer) holds no reference to the env."""

    def __init__(self):
        self.processes: list = []
        self.conns: list = []
        self.shm: shared_memory.SharedMemory | None = None
        self.full: dict = {}      # views of the whole arrays
        self.blocks: list = []    # views of each worker's rows

    def shutdown(self, timeout: float = 10.0) -> None:
        """Ask every worker to close, wait for them (reading what they still send), end the ones
        that do not exit, close the pipes, unlink the shared block."""
        for conn, p in zip(self.conns, self.processes):
            if p.is_alive():
                try:
                    conn.send(("close",))
                except (OSError, ValueError):
                    pass
        deadline = time.monotonic() + timeout
        live = [i for i, p in enumerate(self.processes) if p.is_alive()]
        while live and time.monotonic() < deadline:
            ready = wait([self.processes[i].sentinel for i in live] + [self.conns[i] for i in live],
                         timeout=max(0.0, deadline - time.monotonic()))
            for i in list(live):
                conn = self.conns[i]
                if conn in ready:
                    try:
                        conn.recv()  # drain, so that a worker blocked in send can go on to exit
                    except Exception:
                        pass
                if not self.processes[i].is_alive():
                    live.remove(i)
        for p in self.processes:
            if p.is_alive():
                p.terminate()
                p.join(1.0)
            if p.is_alive():  # pragma: no cover - stopped, or stuck in C code
                p.kill()
            p.join()
        for conn in self.conns:
            conn.close()
        self.full, self.blocks = {}, []
        _release(self.shm, unlink=True)
        self.shm = None


class WorkerVectorEnv:
    """K teams of the transport task stepped in W worker processes (module docstring); the API of
    `CoopAerialVectorEnv`."""

    metadata = dict(CoopAerialVectorEnv.metadata)

    def __init__(self, scenario="two_bar", num_envs: int = 16, num_workers: int = 2, start_method: str | None = None,
                 worker_timeout: float | None = DEFAULT_WORKER_TIMEOUT, **kwargs):
        self._closed, self._why_closed = True, ""  # until built
        if isinstance(num_envs, bool) or not isinstance(num_envs, numbers.Integral) or num_envs < 1:
            raise ValueError(f"num_envs must be an integer >= 1, currently {num_envs!r}")
        num_workers, start_method, worker_timeout = check_worker_options(num_workers, start_method, worker_timeout)
        if num_workers > num_envs:
            raise ValueError(f"num_workers={num_workers} is more than num_envs={num_envs}: every worker needs at "
                             "least one team")
        self.num_envs, self.num_workers = int(num_envs), num_workers
        self.start_method, self.worker_timeout = start_method, worker_timeout
        self.team_blocks = split_teams(self.num_envs, num_workers)
        self._pool = _Pool()
        self._finalizer = weakref.finalize(self, self._pool.shutdown)
        self._outstanding: set[int] = set()
        try:
            self._start(dict(kwargs, scenario=scenario))
        except BaseException:
            self._finalizer()
            raise
        self._closed = False
        self._started = False
        self._ended = np.zeros(self.num_envs, dtype=bool)  # teams that ended (autoreset_mode="disabled")
        self._agent_mask = None

    def _start(self, kwargs: dict) -> None:
        ctx = mp.get_context(self.start_method)
        if self.start_method == "forkserver":  # no effect once the fork server runs
            ctx.set_forkserver_preload(["__main__", "coop_aerial_env.envs.vector"])
        pool = self._pool
        for w, teams in enumerate(self.team_blocks):
            worker_kwargs = dict(kwargs)
            if w > 0 and worker_kwargs.get("render_mode") is not None:
                worker_kwargs["render_mode"] = None  # team 0 renders; the others build nothing to show
            parent, child = ctx.Pipe()
            p = ctx.Process(target=_worker_main, args=(child, len(teams), worker_kwargs), daemon=True,
                            name=f"coop-aerial-vector-worker-{w}")
            pool.conns.append(parent)
            pool.processes.append(p)
            p.start()
            child.close()
        self._outstanding = set(range(self.num_workers))
        # building the teams (imports, URDFs) takes seconds on a loaded machine: the start-up answer
        # may take up to STARTUP_TIMEOUT s even with a shorter per-step worker_timeout
        attrs = self._gather(range(self.num_workers), timeout=None if self.worker_timeout is None
                             else max(self.worker_timeout, STARTUP_TIMEOUT))[0]
        for name, value in attrs.items():
            if name != "metadata":
                setattr(self, name, value)
        single_obs, single_act = attrs["single_observation_space"], attrs["single_action_space"]
        self.observation_space = batch_space(single_obs, self.num_envs)
        self.action_space = batch_space(single_act, self.num_envs)
        layout = _layout(self.num_envs, attrs)
        pool.shm = shared_memory.SharedMemory(create=True, size=layout.size)
        pool.full = layout.views(pool.shm.buf, range(self.num_envs))
        pool.blocks = [layout.views(pool.shm.buf, teams) for teams in self.team_blocks]
        self._call({w: ("attach", pool.shm.name, layout, teams) for w, teams in enumerate(self.team_blocks)})

    # ------------------------------------------------------------ API
    def reset(self, seed=None, options: dict | None = None):
        """Reset every team (or those of `options["reset_mask"]`, (K,) bool). seed: an int s (team k
        seeded s + k), a list of K ints or None (each team continues its generator)."""
        self._check_open("reset")
        mask = reset_mask(options, self.num_envs, self._started)
        seeds = self._block_seeds(seed)
        cmds = {}
        for w, teams in enumerate(self.team_blocks):
            opts = None if mask is None else {"reset_mask": mask[teams.start:teams.stop].copy()}
            cmds[w] = ("reset", seeds[w], opts)
        replies = self._call(cmds)
        (obs,), infos = self._assemble(replies, ("obs",))
        self._ended[mask if mask is not None else slice(None)] = False
        self._started = True
        return obs, infos

    def step(self, actions):
        self._check_open("step")
        if not self._started:
            raise RuntimeError("step() called before reset()")
        a = self._actions(actions)
        if self.autoreset_mode == "disabled" and self._ended.any():
            raise RuntimeError(f"teams {np.flatnonzero(self._ended).tolist()} ended their episode; reset them with "
                               "reset(options={'reset_mask': mask}) before stepping (autoreset_mode='disabled')")
        np.copyto(self._pool.full["actions"], a)
        replies = self._call({w: ("step",) for w in range(self.num_workers)})
        (obs, rewards, terminations, truncations), infos = self._assemble(replies, _STEP_ARRAYS)
        if self.autoreset_mode == "disabled":
            self._ended = terminations.any(axis=1) | truncations.any(axis=1)
        return obs, rewards, terminations, truncations, infos

    def state(self) -> np.ndarray:
        """(K, S) the single env's `state()` of every team, after the last reset or step."""
        self._check_open("state")
        replies = self._call({w: ("state",) for w in range(self.num_workers)})
        return np.concatenate([replies[w] for w in range(self.num_workers)])

    def ground_truth(self, k: int):
        """Team k's `GroundTruth` of the last reset or step (computed in its worker, pickled)."""
        self._check_open("ground_truth")
        if not (0 <= k < self.num_envs):
            raise IndexError(f"team {k!r} out of range for {self.num_envs} teams")
        w = next(w for w, teams in enumerate(self.team_blocks) if k in teams)
        return self._call({w: ("ground_truth", int(k) - self.team_blocks[w].start)})[w]

    def render(self):
        """Team 0's frame ((H, W, 3) uint8) with `render_mode="rgb_array"`, else None."""
        self._check_open("render")
        if self.render_mode != "rgb_array":
            return None
        return self._call({0: ("render",)})[0]

    def close(self) -> None:
        """Stop the workers and unlink the shared memory (idempotent)."""
        self._closed = True
        self._finalizer()

    @property
    def closed(self) -> bool:
        return self._closed

    @property
    def worker_pids(self) -> list:
        """The workers' process ids (None once closed)."""
        return [p.pid if p.is_alive() else None for p in self._pool.processes]

    @property
    def shm_name(self) -> str | None:
        """The name of the shared block (None once closed)."""
        return None if self._pool.shm is None else self._pool.shm.name

    def __reduce__(self):
        raise TypeError("a WorkerVectorEnv owns worker processes and is not copied or pickled; build another with "
                        "the same arguments (coop_aerial_env.vector_env(..., num_workers=W))")

    # ------------------------------------------------------------ checks done here, before any worker moves
    def _check_open(self, call: str) -> None:
        if self._closed:
            raise ClosedEnvError(f"{call}() called on a closed {type(self).__name__}{self._why_closed}; "
                                 "create a new env")

    def _block_seeds(self, seed) -> list:
        """Each worker's seed argument: s + k0 for an int s, its slice of a list, or None."""
        if seed is None:
            return [None] * self.num_workers
        if _is_int(seed):
            return [int(seed) + teams.start for teams in self.team_blocks]
        if isinstance(seed, (list, tuple, np.ndarray)) and len(seed) == self.num_envs and all(_is_int(s) for s in seed):
            return [[int(s) for s in seed[teams.start:teams.stop]] for teams in self.team_blocks]
        raise TypeError(f"seed must be an int, a list of {self.num_envs} ints or None, currently {seed!r}"[:300])

    def _actions(self, actions) -> np.ndarray:
        return check_actions(actions, self.action_space.shape, self._agent_mask)  # the workers' own check, clip

    # ------------------------------------------------------------ talking to the workers
    def _call(self, cmds: dict) -> dict:
        """Send each worker w its command cmds[w], wait for every answer; raise the first worker's
        exception (after all have answered, so that the pipes stay in step)."""
        if self._outstanding:  # answers left by an interrupted call
            self._gather(sorted(self._outstanding), raise_errors=False)
        pool = self._pool
        for w, cmd in cmds.items():
            try:
                pool.conns[w].send(cmd)
            except (BrokenPipeError, ConnectionResetError, EOFError):
                self._died(w)
            self._outstanding.add(w)
        return self._gather(list(cmds))

    def _gather(self, workers, raise_errors: bool = True, timeout: float | None = -1.0) -> dict:
        pool = self._pool
        pending = list(workers)
        replies = {}
        timeout = self.worker_timeout if timeout == -1.0 else timeout
        deadline = None if timeout is None else time.monotonic() + timeout
        while pending:
            remaining = None if deadline is None else max(0.0, deadline - time.monotonic())
            objs = [pool.conns[w] for w in pending] + [pool.processes[w].sentinel for w in pending]
            ready = wait(objs, timeout=remaining)
            if not ready:
                pool.processes[pending[0]].kill()  # hung: it gets no grace
                self._abort(f" (worker {pending[0]} did not answer within {timeout} s)")
                raise TimeoutError(f"worker {pending[0]} ({self._worker_name(pending[0])}) did not answer within "
                                   f"worker_timeout={timeout} s; the env is closed (its workers "
                                   "stopped): create a new one")
            for w in list(pending):
                conn, proc = pool.conns[w], pool.processes[w]
                if conn not in ready and proc.sentinel not in ready:
                    continue
                msg = None
                if conn.poll():
                    try:
                        msg = conn.recv()
                    except (EOFError, OSError):  # its end closed: it is exiting
                        msg = None
                    except Exception as exc:  # an answer that does not unpickle here
                        msg = ("error", RuntimeError(f"an answer of worker {w} could not be read: "
                                                     f"{type(exc).__name__}: {exc}"), "")
                if msg is None:
                    self._died(w)
                pending.remove(w)
                self._outstanding.discard(w)
                replies[w] = msg
        if raise_errors:
            for w in sorted(replies):
                if replies[w][0] == "error":
                    _, exc, tb = replies[w]
                    raise exc from _RemoteTraceback(f"raised in worker {w} ({self._worker_name(w)}):\n{tb}")
        return {w: msg[1] for w, msg in replies.items()}

    def _worker_name(self, w: int) -> str:
        teams = self.team_blocks[w]
        return f"pid {self._pool.processes[w].pid}, teams {teams.start}..{teams.stop - 1}"

    def _died(self, w: int):
        proc = self._pool.processes[w]
        proc.join(5.0)
        name, how = self._worker_name(w), describe_exit(proc.exitcode)
        self._abort(f" (worker {w} died: {how})")
        raise WorkerDied(f"worker {w} of the vector env ({name}) died: {how}; the env is closed (its other workers "
                         "stopped): create a new one", worker=w, pid=proc.pid, teams=self.team_blocks[w],
                         exitcode=proc.exitcode)

    def _abort(self, why: str) -> None:
        """Close after a worker died or hung: the others get 2 s to exit before they are ended."""
        self._closed, self._why_closed = True, why
        self._outstanding.clear()
        if self._finalizer.detach() is not None:
            self._pool.shutdown(timeout=2.0)

    def _assemble(self, replies: dict, names) -> tuple:
        """The (K, ...) outputs `names` and the infos from the workers' answers (module docstring)."""
        metas = [replies[w] for w in range(self.num_workers)]
        keys = metas[0][0]
        for w, meta in enumerate(metas):
            if meta[0] != keys:
                raise RuntimeError(f"worker {w} returned infos keys {meta[0]}, worker 0 {keys}")
        arrays = [self._array(name, metas) for name in names]
        infos = {key: self._array("info." + key, metas) for key in keys}
        if "agent_mask" in infos:
            self._agent_mask = infos["agent_mask"].copy()
        if any(meta[2] for meta in metas):
            final_info = self._final_info(metas, infos)
            ended = self._array("_final_obs", metas)
            infos["final_obs"], infos["_final_obs"] = self._array("final_obs", metas), ended
            infos["final_info"], infos["_final_info"] = final_info, ended
            infos["final_state"] = self._array("final_state", metas)
        return arrays, infos

    def _array(self, name: str, metas: list) -> np.ndarray:
        if all(name not in meta[1] for meta in metas):
            return self._pool.full[name].copy()
        return np.concatenate([meta[1][name] if name in meta[1] else self._pool.blocks[w][name]
                               for w, meta in enumerate(metas)])

    def _final_info(self, metas: list, infos: dict) -> dict:
        """final_info over K: the ended blocks' own; a block where no team ended has its step's
        infos (as the in-process env's final_info holds for the teams that did not end)."""
        blocks = []
        for teams, meta in zip(self.team_blocks, metas):
            if meta[2]:
                blocks.append(meta[1]["final_info"])
            else:
                part = {}
                for key, value in infos.items():
                    value = value[teams.start:teams.stop]
                    part[key] = copy.deepcopy(value) if value.dtype == object else value
                blocks.append(part)
        keys = next(meta[1]["final_info"] for meta in metas if meta[2]).keys()
        return {key: np.concatenate([b[key] for b in blocks]) for key in keys}
