"""`PrivilegedTruthWrapper`: PRIVILEGED information - appends the simulator's ground truth.

Not something a real agent has: for teacher-student distillation and asymmetric critics only.
Appends, per agent i, the `true_*` slices of `wrappers/_layout.py` (the same layout as the
estimates wrapper's `est_*`): the true payload mass (kg), COM offset (2, payload frame, m), own
force share c_i (from the grasp reactions), centroid r_g = mean_j rho^i_j (own gripper frame, m),
rho^i_j and psi^i_j to every other agent (own gripper frame, m; rad; padded to M - 1), and flags
that are all 1. Read from `info[agent]["ground_truth"]` (`coop_aerial_env/sim/truth.py`) of the
same step; on a non-finite crash (no truth) the slices are 0 with flags 0.

    env = PrivilegedTruthWrapper(coop_aerial_env.parallel_env("two_bar"))
"""

from __future__ import annotations

from coop_aerial_env.wrappers import _layout
from coop_aerial_env.wrappers._base import AppendingWrapper, n_slots

_ALL_VALID = {k: True for k in _layout.VALID_KEYS}


class PrivilegedTruthWrapper(AppendingWrapper):
    """Appends the ground truth (module docstring). PRIVILEGED: not for deployable policies."""

    def __init__(self, env):
        self._m = n_slots(env)
        super().__init__(env)
        if getattr(self._base, "infos_mode", "full") != "full":
            raise ValueError(f"PrivilegedTruthWrapper reads the ground truth from the infos: it needs the env's "
                             f"infos='full', currently infos={self._base.infos_mode!r}")

    def extra_sizes(self):
        return _layout.layout("true", self._m)

    def extra(self, i, agent, infos):
        truth = infos.get(agent, {}).get("ground_truth")
        if truth is None:
            return _layout.zeros(self._m)
        return _layout.pack(i, self._m, truth.payload_mass, truth.payload_com_offset[:2], truth.force_share[i],
                            truth.rho[i].mean(axis=0), truth.rho[i], truth.heading[i], _ALL_VALID)
