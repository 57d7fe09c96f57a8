"""One PyBullet client that several teams share, and where each team sits in it.

A `PhysicsClient` owns one PyBullet connection (DIRECT, or the GUI): gravity, the physics step, the
solver iterations and the floor. Teams (`World`, `TreeWorld`) build their bodies into it at their
own `slot`, and `step()` advances them all with one `stepSimulation`.

Slots, and why a lone team and a team of a batch agree bit for bit: each team flies in its own
square of side `spacing` (a power of two, m), the squares laid out in rows of `SLOT_COLUMNS` inside
[E, 2E) x [E, 2E) of the world plane, E = SLOT_COLUMNS x spacing (also a power of two). Every x and
y coordinate PyBullet computes for any team therefore lies in one binade of the float64 grid,
where the grid is uniform (spacing E 2^-52) and a shift by the difference of two slot origins (a
multiple of that spacing) maps the grid onto itself: fl(X + a) - X is the same number for every
slot origin X. A team's physics is then the same to the last bit in whichever slot, client or
batch it flies, as long as it stays inside the binade (measured: tests/test_vector_env.py). Outside
it (a team blown more than E from its slot) only rounding changes. Teams do not collide with each
other (the collision filter); the floor is one infinite plane per client; a floor contact in one
team leaves the other teams of its client unchanged bit for bit (measured, ibid.). A lone env
flies in slot 0 of its own client. Every position that leaves `World` is relative to its slot
origin (an exact subtraction): the world frame the rest of the package sees.

Units SI, world frame z up; the slot origins have z = 0 (the floor is the plane z = 0 for all).
"""

from __future__ import annotations

import math
import weakref

import numpy as np
import pybullet as p
import pybullet_data

from coop_aerial_env.sim.vehicle import GRAVITY

# Constraint-solver iterations per physics step. PyBullet's default (50) leaves the closed chain
# compliant: on the two_bar yaw swing the two grippers tilt ~5 mrad relative to each other, which
# is larger than the tilt the heading estimators observe. 200 iterations cut it to ~0.15 mrad.
SOLVER_ITERATIONS = 200
ROBOT_GROUP, PLANE_GROUP = 1, 2   # collision filter groups: robots collide with the floor only
SLOT_COLUMNS = 16                 # slots per row; a client holds at most SLOT_COLUMNS ** 2 teams
MAX_TEAMS_PER_CLIENT = SLOT_COLUMNS ** 2
SLOT_MARGIN = 10.0                # m, beyond the mission's extent on every side of a slot


def slot_spacing(extent: float) -> float:
    """Side of a slot (m, a power of two) for a team that flies within `extent` m of its slot
    origin in x and y (the mission's reach plus the team's size), plus `SLOT_MARGIN`."""
    if not (math.isfinite(extent) and extent >= 0):
        raise ValueError(f"extent must be a finite number >= 0 (m), currently {extent!r}")
    return float(2.0 ** math.ceil(math.log2(2.0 * (extent + SLOT_MARGIN))))


def slot_origin(slot: int, spacing: float) -> np.ndarray:
    """(3,) world position (m) of slot `slot`'s origin: inside [E, 2E)^2 x {0}, E = SLOT_COLUMNS x
    spacing (module docstring)."""
    if not (0 <= slot < MAX_TEAMS_PER_CLIENT):
        raise ValueError(f"slot must be in [0, {MAX_TEAMS_PER_CLIENT}), currently {slot!r}")
    base = SLOT_COLUMNS * spacing
    row, col = divmod(slot, SLOT_COLUMNS)
    return np.array([base + spacing * (col + 0.5), base + spacing * (row + 0.5), 0.0])


class PhysicsClient:
    """A PyBullet connection with gravity, the physics step and the floor (module docstring).

    Args:
        physics_dt: the physics step, s.
        gui: open PyBullet's GUI (one per process) instead of a headless DIRECT client.
        visuals: build the visual shapes of the bodies loaded into it (the worlds read `visuals`);
            False for a client nothing renders: a team's URDF then loads ~8x faster (its meshes
            are not read), its physics is the same (visual shapes take no part in it). The GUI
            always has them.

    `id` is PyBullet's client id (-1 once closed). The client is disconnected by `close()`, or when
    it is garbage-collected or the interpreter exits (a finalizer holding only the id).
    """

    def __init__(self, physics_dt: float, gui: bool = False, visuals: bool = True):
        if gui:
            from coop_aerial_env.sim.world import require_display

            require_display()
        try:
            self.id = p.connect(p.GUI if gui else p.DIRECT)
        except p.error as exc:  # a second GUI in this process
            self.id, reason = -1, str(exc)
        else:
            reason = "connect returned -1"
        if self.id < 0:
            raise RuntimeError("could not connect to PyBullet" + (
                " in GUI mode (PyBullet allows one GUI connection per process: is another env with "
                "render_mode='human' open?)" if gui else "") + f": {reason}")
        self.gui, self.physics_dt = gui, float(physics_dt)
        self.visuals = bool(visuals or gui)
        self.teams = 0  # teams built into this client (`World` counts itself in and out)
        self._finalizer = weakref.finalize(self, _disconnect, self.id)
        self._visual_floors: set[int] = set()
        c = self.id
        p.setGravity(0, 0, -GRAVITY, physicsClientId=c)
        p.setPhysicsEngineParameter(fixedTimeStep=self.physics_dt, numSolverIterations=SOLVER_ITERATIONS,
                                    physicsClientId=c)
        p.setAdditionalSearchPath(pybullet_data.getDataPath(), physicsClientId=c)
        # the floor: an infinite plane (a box or mesh floor ends somewhere; the slots span E..2E)
        shape = p.createCollisionShape(p.GEOM_PLANE, physicsClientId=c)
        self.floor = p.createMultiBody(0.0, shape, physicsClientId=c)
        p.setCollisionFilterGroupMask(self.floor, -1, PLANE_GROUP, ROBOT_GROUP, physicsClientId=c)
        if gui:
            p.configureDebugVisualizer(p.COV_ENABLE_GUI, 0, physicsClientId=c)

    @property
    def urdf_flags(self) -> int:
        """PyBullet's loadURDF flags of this client's bodies: the URDF's inertia, and no visual
        shapes where nothing renders (`visuals`)."""
        return p.URDF_USE_INERTIA_FROM_FILE | (0 if self.visuals else p.URDF_IGNORE_VISUAL_SHAPES)

    def step(self) -> None:
        """One physics step of every team in the client."""
        p.stepSimulation(self.id)

    def show_floor(self, origin: np.ndarray) -> None:
        """A visual-only floor tile (PyBullet's checkered 100 m plane, no collision) under the slot at
        `origin`, for rendering; once per slot."""
        key = hash(tuple(np.asarray(origin, dtype=float).tolist()))
        if key in self._visual_floors:
            return
        path = pybullet_data.getDataPath() + "/plane100.obj"
        vis = p.createVisualShape(p.GEOM_MESH, fileName=path, rgbaColor=[1, 1, 1, 1], physicsClientId=self.id)
        p.createMultiBody(0.0, -1, vis, basePosition=list(np.asarray(origin, dtype=float)), physicsClientId=self.id)
        self._visual_floors.add(key)

    @property
    def closed(self) -> bool:
        return self.id < 0

    def close(self) -> None:
        """Disconnect (idempotent); `id` becomes -1, so a stray call with it raises PyBullet's
        "not connected" error instead of driving a client that a later one got with the same id."""
        if self.id >= 0:
            self._finalizer()
            self.id = -1

    def __reduce__(self):
        raise TypeError("a PhysicsClient owns a PyBullet connection and cannot be pickled or copied; copy the env "
                        "that owns it (its copies rebuild their own)")


def _disconnect(client: int) -> None:
    try:
        p.disconnect(physicsClientId=client)
    except p.error:  # already disconnected
        pass
