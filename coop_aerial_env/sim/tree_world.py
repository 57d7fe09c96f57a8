"""The team as one articulated body: the grasps are joints of a kinematic tree, not constraints.

N free-flying vehicles rigidly holding one payload form a tree, not a closed chain: the payload is
the root (a floating base) and every vehicle hangs from it by its gripper, its arm's joints taken in
reverse order,

    payload --fixed (grasp i)--> gripper_i --fixed--> link2_i --joint2_i--> link1_i --joint1_i--> base_i

so PyBullet's Featherstone solver integrates the rigid grasp exactly: no constraint solver, no
compliance, a grasp error of zero (to rounding), and a physics step a third to a seventh of
`World`'s 200-iteration constraint solve (`coop-aerial bench` measures both). `TreeWorld` has `World`'s
interface and conventions (same `TeamState`, `PayloadState`, `Actuation`, `grasp_wrench`); only
the PyBullet scene differs. Select it with `parallel_env(..., grasp="tree")`.

Reversing a joint: the URDF chain base -> link1 -> link2 -> gripper has child frames
F_child = F_parent T_j R(a_j, q_j). Each reversed link L is given the frame F'_L = F_L T_j of the
joint below it (at zero angle), so the reversed joint j' from the old child c to L has origin
X_c^-1 (X_L = T_j, X_gripper = identity), the same axis a_j and angle q' = -q_j; its motor torque
is -tau_j (the same power). Inertial, visual and collision poses move to L's new frame by X_L^-1.
The vehicles' base and gripper inertial frames are their URDF frames, as `World` requires.

The grasp wrench is not PyBullet's joint force/torque sensor: btMultiBody fills the sensor twice
per step, the second time in a "constraint pass" that adds the velocity-product (Coriolis,
centripetal) forces a second time (measured: on `three_triangle` the sensor's forces miss the
payload's own momentum balance by up to 0.05 N, 1.2 % of the load, growing with the square of the
rates). Instead `_GraspWrenches` recomputes it exactly with Pinocchio's RNEA on the same URDF: from
the state at the start of each physics substep, the accelerations PyBullet integrated over it
((v_end - v_start) / dt, exact for its semi-implicit Euler step) and the applied forces, the force
each vehicle's subtree needs from the payload is the force transmitted through its first arm
joint plus the inertial wrench of the links rigidly held (gripper, link2). tests/test_tree_world.py
checks it against the payload's momentum balance (to rounding) and against `World`'s constraint
reading on the same mission. The RNEA (~60 us a substep) runs when `grasp_wrench` is first read:
each step keeps its substeps' states, and `grasp_wrench_deferred()` hands the computation to the
ground truth, so a training loop that never reads the wrench does not pay for it.

A second PyBullet fact this module relies on (tested): `applyExternalForce` on a link (not the
base) uses the link transform cached at PyBullet's last kinematics update, which a
`stepSimulation` leaves one substep old - a thrust along the base's z axis would act along the
attitude of the substep before. `apply_substep` refreshes the kinematics (`getLinkStates(...,
computeForwardKinematics=1)`) before applying forces.

Units SI, world frame z up.
"""

from __future__ import annotations

import math
import tempfile
import xml.etree.ElementTree as ET
from pathlib import Path

import numpy as np
import pinocchio as pin
import pybullet as p

from coop_aerial_env.sim.payload import PayloadBody
from coop_aerial_env.sim.rotations import cross3, euler_to_matrix, matrix_to_quat, quat_to_matrix_batch, rot_z
from coop_aerial_env.sim.vehicle import GRAVITY, VehicleParams
from coop_aerial_env.sim.client import PLANE_GROUP as _PLANE_GROUP, ROBOT_GROUP as _ROBOT_GROUP
from coop_aerial_env.sim.world import _ZERO_ROW, Actuation, World

# --------------------------------------------------------------------------------- URDF geometry


def _transform(xyz, rpy) -> np.ndarray:
    """(4, 4) homogeneous transform of a URDF origin (xyz m, rpy rad: R = Rz(y) Ry(p) Rx(r))."""
    t = np.eye(4)
    t[:3, :3] = euler_to_matrix(np.asarray(rpy, dtype=float))
    t[:3, 3] = xyz
    return t


def _inverse(t: np.ndarray) -> np.ndarray:
    out = np.eye(4)
    out[:3, :3] = t[:3, :3].T
    out[:3, 3] = -t[:3, :3].T @ t[:3, 3]
    return out


def _rpy(r: np.ndarray) -> tuple[float, float, float]:
    """URDF rpy of a rotation matrix, well defined at pitch +-90 deg (roll taken as 0 there)."""
    s = -float(np.clip(r[2, 0], -1.0, 1.0))
    pitch = math.asin(s)
    if abs(s) > 1.0 - 1e-12:
        return 0.0, math.copysign(math.pi / 2, s), math.atan2(-r[0, 1], r[1, 1])
    return math.atan2(r[2, 1], r[2, 2]), pitch, math.atan2(r[1, 0], r[0, 0])


def _origin_xml(t: np.ndarray) -> str:
    xyz = " ".join(repr(float(v)) for v in t[:3, 3])
    rpy = " ".join(repr(v) for v in _rpy(t[:3, :3]))
    return f'<origin xyz="{xyz}" rpy="{rpy}"/>'


def _origin_of(elem) -> np.ndarray:
    o = elem.find("origin") if elem is not None else None
    if o is None:
        return np.eye(4)
    return _transform([float(v) for v in o.get("xyz", "0 0 0").split()],
                      [float(v) for v in o.get("rpy", "0 0 0").split()])


class _VehicleChain:
    """The vehicle URDF read as the serial chain base -> ... -> gripper: per link its inertial,
    visual and collision elements; per joint its type, origin, axis and limits."""

    def __init__(self, vehicle: VehicleParams):
        root = ET.parse(vehicle.urdf_path).getroot()
        self.materials = {m.get("name"): m.find("color").get("rgba") for m in root.iter("material")
                          if m.find("color") is not None}
        self.links = {link.get("name"): link for link in root.findall("link")}
        joints = {j.find("child").get("link"): j for j in root.findall("joint")}
        chain, link = [], vehicle.gripper_link
        while link != vehicle.base_link:
            if link not in joints:
                raise ValueError(f"vehicle {vehicle.name!r}: no joint chain from {vehicle.gripper_link!r} "
                                 f"up to {vehicle.base_link!r} (stuck at {link!r})")
            chain.append(joints[link])
            link = joints[link].find("parent").get("link")
        self.joints = chain[::-1]  # base first
        for j in self.joints:
            if j.get("type") not in ("fixed", "revolute", "continuous"):
                raise ValueError(f"vehicle {vehicle.name!r}: joint {j.get('name')!r} of type {j.get('type')!r} "
                                 "cannot be reversed (fixed, revolute or continuous only)")
        names = [j.get("name") for j in self.joints if j.get("type") != "fixed"]
        if names != list(vehicle.arm_joints):
            raise ValueError(f"vehicle {vehicle.name!r}: the chain's moving joints {names} are not its arm_joints "
                             f"{list(vehicle.arm_joints)}")
        self.base_link, self.gripper_link = vehicle.base_link, vehicle.gripper_link

    def inertia(self, name: str, pose: np.ndarray) -> pin.Inertia:
        """The link's spatial inertia in the frame `pose` (4x4, that frame <- the link's URDF frame)."""
        inertial = self.links[name].find("inertial")
        if inertial is None:
            return pin.Inertia.Zero()
        i = inertial.find("inertia")
        v = {k: float(i.get(k, "0")) for k in ("ixx", "ixy", "ixz", "iyy", "iyz", "izz")}
        local = np.array([[v["ixx"], v["ixy"], v["ixz"]], [v["ixy"], v["iyy"], v["iyz"]], [v["ixz"], v["iyz"], v["izz"]]])
        t = pose @ _origin_of(inertial)
        return pin.Inertia(float(inertial.find("mass").get("value")), t[:3, 3].copy(),
                           t[:3, :3] @ local @ t[:3, :3].T)

    def link_xml(self, name: str, new_name: str, x_inv: np.ndarray) -> str:
        """The link's elements with every origin moved to its reversed frame (X_L^-1 @ origin)."""
        link = self.links[name]
        parts = [f'<link name="{new_name}">']
        inertial = link.find("inertial")
        if inertial is not None:
            i = inertial.find("inertia")
            attrs = " ".join(f'{k}="{i.get(k, "0")}"' for k in ("ixx", "ixy", "ixz", "iyy", "iyz", "izz"))
            parts.append(f'<inertial>{_origin_xml(x_inv @ _origin_of(inertial))}'
                         f'<mass value="{inertial.find("mass").get("value")}"/><inertia {attrs}/></inertial>')
        for tag in ("visual", "collision"):
            for elem in link.findall(tag):
                geometry = ET.tostring(elem.find("geometry"), encoding="unicode")
                material = ""
                if tag == "visual" and elem.find("material") is not None:
                    m = elem.find("material")
                    rgba = m.find("color").get("rgba") if m.find("color") is not None else self.materials.get(m.get("name"))
                    if rgba is not None:
                        material = f'<material name="{m.get("name")}"><color rgba="{rgba}"/></material>'
                parts.append(f"<{tag}>{_origin_xml(x_inv @ _origin_of(elem))}{geometry}{material}</{tag}>")
        parts.append("</link>")
        return "".join(parts)


def _payload_xml(body: PayloadBody, mesh: str | None) -> str:
    """The payload link: inertial frame at the COM along the principal axes, payload-frame shapes
    as `create_payload_multibody` makes them (a box for a bar, the footprint prism otherwise)."""
    spec = body.spec
    inertial = np.eye(4)
    inertial[:3, :3], inertial[:3, 3] = body.principal_axes, body.com
    m = [float(v) for v in body.principal_moments]
    if mesh is None:
        a, b = spec.grasp_points[:, :2]
        length = float(np.linalg.norm(b - a))
        shape = np.eye(4)
        shape[:3, :3] = rot_z(float(np.arctan2(b[1] - a[1], b[0] - a[0])))
        geometry = f'<geometry><box size="{length!r} {float(spec.width)!r} {float(spec.thickness)!r}"/></geometry>'
    else:
        shape, geometry = np.eye(4), f'<geometry><mesh filename="{mesh}"/></geometry>'
    return ('<link name="payload">'
            f'<inertial>{_origin_xml(inertial)}<mass value="{float(body.mass)!r}"/>'
            f'<inertia ixx="{m[0]!r}" ixy="0" ixz="0" iyy="{m[1]!r}" iyz="0" izz="{m[2]!r}"/></inertial>'
            f'<visual>{_origin_xml(shape)}{geometry}<material name="payload"><color rgba="0.55 0.35 0.2 1"/>'
            f'</material></visual><collision>{_origin_xml(shape)}{geometry}</collision></link>')


def _payload_obj(body: PayloadBody) -> str:
    """Wavefront OBJ of the footprint prism (the triangles of `create_payload_multibody`)."""
    spec = body.spec
    half_t, poly = spec.thickness / 2, spec.footprint()
    k = len(poly)
    lines = [f"v {float(x)!r} {float(y)!r} {float(z)!r}" for z in (-half_t, half_t) for x, y in poly]
    faces = []
    for i in range(1, k - 1):
        faces += [(0, i + 1, i), (k, k + i, k + i + 1)]
    for i in range(k):
        j = (i + 1) % k
        faces += [(i, j, k + j), (i, k + j, k + i)]
    lines += [f"f {a + 1} {b + 1} {c + 1}" for a, b, c in faces]
    return "\n".join(lines) + "\n"


def team_urdf(vehicle: VehicleParams, body: PayloadBody, grasp_yaw: np.ndarray, mesh: str | None = None) -> str:
    """URDF text of the team tree (module docstring): link `payload`, and per agent i the links
    `<gripper>_i` ... `<base>_i` and joints `grasp_i` (fixed) and `<arm joint>_i` (reversed).
    `grasp_yaw` (N,): each gripper's yaw in the payload frame, rad. `mesh`: the payload's OBJ file
    for a polygon payload (None for a two-point bar, which is a box)."""
    chain = _VehicleChain(vehicle)
    # X_L per link: the frame of the joint below it (zero angle), identity for the gripper
    x_of = {j.find("parent").get("link"): _origin_of(j) for j in chain.joints}
    x_of[chain.gripper_link] = np.eye(4)
    parts = ['<?xml version="1.0"?>', '<robot name="coop_aerial_team">', _payload_xml(body, mesh)]
    for i, (grasp, yaw) in enumerate(zip(body.spec.grasp_points, grasp_yaw)):
        at = np.eye(4)
        at[:3, :3], at[:3, 3] = rot_z(float(yaw)), np.asarray(grasp, dtype=float)
        gripper = f"{chain.gripper_link}_{i}"
        parts.append(f'<joint name="grasp_{i}" type="fixed"><parent link="payload"/><child link="{gripper}"/>'
                     f"{_origin_xml(at)}</joint>")
        parts.append(chain.link_xml(chain.gripper_link, gripper, np.eye(4)))
        for j in chain.joints[::-1]:  # from the gripper up to the base
            child, parent = j.find("child").get("link"), j.find("parent").get("link")
            parts.append(chain.link_xml(parent, f"{parent}_{i}", _inverse(x_of[parent])))
            kind = j.get("type")
            axis = j.find("axis").get("xyz") if j.find("axis") is not None else "1 0 0"
            extra = ""
            if kind != "fixed":
                extra = f'<axis xyz="{axis}"/>'
                lim = j.find("limit")
                if lim is not None:
                    lower, upper = float(lim.get("lower", "0")), float(lim.get("upper", "0"))
                    extra += (f'<limit lower="{-upper!r}" upper="{-lower!r}" effort="{lim.get("effort", "0")}" '
                              f'velocity="{lim.get("velocity", "0")}"/>')
                extra += '<dynamics damping="0" friction="0"/>'
            parts.append(f'<joint name="{j.get("name")}_{i}" type="{kind}"><parent link="{child}_{i}"/>'
                         f'<child link="{parent}_{i}"/>{_origin_xml(_inverse(x_of[child]))}{extra}</joint>')
    parts.append("</robot>")
    return "\n".join(parts)


class _GraspWrenches:
    """Exact grasp wrenches of the team tree from Pinocchio's RNEA (module docstring).

    `substep(start, end, dt, force, torque, force_in_world)` takes the tree's state at the start and
    the end of one physics substep (`TreeWorld._tree_state`: the payload's COM position (m),
    inertial-frame quaternion, COM velocity (m/s) and angular velocity (rad/s), world axes, then
    the arm joints' reversed angles (rad) and rates (rad/s), agent after agent, shoulder first -
    PyBullet's own state) and the actuation applied
    over it, and returns (N, 6): the force (N) and moment (N m, about the grasp point) that each
    gripper applies on the payload during the substep, world axes. `residual` is then the root's
    generalized force (6,) RNEA found - zero to rounding when Pinocchio's dynamics are PyBullet's.
    """

    def __init__(self, urdf: str, vehicle: VehicleParams, body: PayloadBody, grasp_yaw: np.ndarray):
        chain = _VehicleChain(vehicle)
        model = pin.buildModelFromXML(urdf, pin.JointModelFreeFlyer())
        model.gravity = pin.Motion(np.array([0.0, 0.0, -GRAVITY, 0.0, 0.0, 0.0]))
        self.model, self.data, self.n = model, model.createData(), len(grasp_yaw)
        x_of = {j.find("parent").get("link"): _origin_of(j) for j in chain.joints}
        x_of[chain.gripper_link] = np.eye(4)
        up = chain.joints[::-1]  # from the gripper up to the base
        moving = [j for j in up if j.get("type") != "fixed"]
        rigid = [chain.gripper_link] + [j.find("parent").get("link") for j in up[:up.index(moving[0])]]
        base_joint = moving[-1].get("name")
        self.first = [model.getJointId(f"{moving[0].get('name')}_{i}") for i in range(self.n)]  # below the grippers
        self.base_ids = [model.getJointId(f"{base_joint}_{i}") for i in range(self.n)]
        self.arm_q = np.array([[model.joints[model.getJointId(f"{jn}_{i}")].idx_q for jn in vehicle.arm_joints]
                               for i in range(self.n)]).reshape(-1)
        self.arm_v = np.array([[model.joints[model.getJointId(f"{jn}_{i}")].idx_v for jn in vehicle.arm_joints]
                               for i in range(self.n)]).reshape(-1)
        # base URDF frame (= its inertial frame) in its joint's frame
        self.base_in_joint = pin.SE3(_inverse(x_of[chain.base_link]))
        self.grasp_points, self.rigid = [], []  # the grasp points (payload axes) and the rigid parts' inertias
        self._rigid_parts = []  # per agent, each rigid link's inertia (payload frame): domain randomisation
        for grasp, yaw in zip(body.spec.grasp_points, grasp_yaw):
            g = np.eye(4)
            g[:3, :3], g[:3, 3] = rot_z(float(yaw)), np.asarray(grasp, dtype=float)
            inertia, new_frame = pin.Inertia.Zero(), g  # F'_L: the reversed frame of each rigid link
            parts = []
            for link in rigid:
                urdf_frame = new_frame @ _inverse(x_of[link])
                parts.append(chain.inertia(link, urdf_frame))
                inertia = inertia + parts[-1]
                new_frame = urdf_frame  # the next link's reversed frame is this link's URDF frame
            self.grasp_points.append(pin.SE3(np.eye(3), g[:3, 3].copy()))
            self.rigid.append(inertia)
            self._rigid_parts.append(parts)
        self._zero3, self._nj = np.zeros(3), len(self.arm_q)
        # the payload's COM (inertial) frame in the payload frame, and its inverse
        self.com_frame = pin.SE3(body.principal_axes.copy(), np.asarray(body.com, dtype=float).copy())
        self.com_frame_inv = self.com_frame.inverse()
        self.residual = np.zeros(6)
        self._fext = pin.StdVec_Force()
        self._fext.extend([pin.Force.Zero() for _ in range(model.njoints)])
        self._q, self._v, self._a = np.zeros(model.nq), np.zeros(model.nv), np.zeros(model.nv)
        self._out = np.empty((self.n, 6))

    def set_vehicle_factors(self, factors: np.ndarray) -> None:
        """Mirror `TreeWorld.set_vehicle_dynamics` (factors (N, 3): base mass, inertia, arm-link
        mass) in the model: each base's and first arm link's body, the rigid parts (gripper, last
        arm link) and the root body they are merged into, so that the wrenches stay exact."""
        model = self.model
        if not hasattr(self, "_nominal"):
            copy = lambda x: pin.Inertia(x.mass, x.lever.copy(), x.inertia.copy())  # noqa: E731
            self._nominal = ({j: copy(model.inertias[j]) for j in [1, *self.base_ids, *self.first]},
                             [copy(r) for r in self.rigid])

        def scaled(x, fm, fi):
            return pin.Inertia(x.mass * fm, x.lever.copy(), x.inertia * (fm * fi))

        joints, rigid = self._nominal
        root = joints[1].toDynamicParameters()
        for i, (fm, fi, fa) in enumerate(np.asarray(factors, dtype=float).tolist()):
            model.inertias[self.base_ids[i]] = scaled(joints[self.base_ids[i]], fm, fi)
            model.inertias[self.first[i]] = scaled(joints[self.first[i]], fa, fi)
            new = pin.Inertia.Zero()
            for part in self._rigid_parts[i]:  # each link scaled as PyBullet scales it
                new = new + scaled(part, fa, fi)
            self.rigid[i] = new
            # the rigid parts are merged into the root body (payload frame): swap their share
            root = root + (new.toDynamicParameters() - rigid[i].toDynamicParameters())
        model.inertias[1] = pin.Inertia.FromDynamicParameters(root)

    def substep(self, start: np.ndarray, end: np.ndarray, dt: float, force: np.ndarray, torque: np.ndarray,
                force_in_world: bool) -> np.ndarray:
        model, data, fext, nj = self.model, self.data, self._fext, self._nj
        # the root's state: PyBullet's COM frame -> the payload frame (Pinocchio's root joint frame)
        com_pose = pin.XYZQUATToSE3(start[0:7])  # world <- COM frame
        payload = com_pose * self.com_frame_inv  # world <- payload
        axes = pin.SE3(com_pose.rotation, self._zero3)
        v_com = axes.actInv(pin.Motion(start[7:13]))  # COM velocity and rate, COM-frame axes
        rates = (end[7:] - start[7:]) / dt  # classical accelerations (world) and joint accelerations
        a_com = axes.actInv(pin.Motion(rates[0:6])).vector
        a_com[0:3] -= cross3(v_com.angular, v_com.linear)  # d/dt of the COM-frame components
        q, v, a = self._q, self._v, self._a
        q[0:7] = pin.SE3ToXYZQUAT(payload)
        q[self.arm_q] = start[13:13 + nj]
        v[0:6] = self.com_frame.act(v_com).vector
        v[self.arm_v] = start[13 + nj:]
        a[0:6] = self.com_frame.act(pin.Motion(a_com)).vector
        a[self.arm_v] = rates[6 + nj:]
        if force_in_world:  # world axes -> base axes at the substep's start
            pin.forwardKinematics(model, data, q)
            force = np.array([(data.oMi[jb].rotation @ self.base_in_joint.rotation).T @ f
                              for jb, f in zip(self.base_ids, force)])
        base_in_joint = self.base_in_joint
        for jb, ft in zip(self.base_ids, np.concatenate([force, torque], axis=1)):
            fext[jb] = base_in_joint.act(pin.Force(ft))
        self.residual = pin.rnea(model, data, q, v, a, fext)[:6]
        v_root, a_root, f_all, li = data.v[1], data.a_gf[1], data.f, data.liMi
        out = self._out
        for i, (j, inertia, at) in enumerate(zip(self.first, self.rigid, self.grasp_points)):
            need = li[j].act(f_all[j]) + inertia * a_root + v_root.cross(inertia * v_root)
            out[i] = at.actInv(need).vector  # the payload's wrench on vehicle i: payload axes, at the grasp
        # the gripper's wrench on the payload, world axes
        return -(out.reshape(-1, 3) @ payload.rotation.T).reshape(self.n, 6)


# --------------------------------------------------------------------------------------- the world


class TreeWorld(World):
    """`World` with the team built as one PyBullet multibody tree (module docstring).

    Same arguments, attributes and methods as `World`, except: `robots` and `constraints` are
    empty (there is one body, `team`, which is also `payload`: the payload is the tree's base);
    `base_links`, `gripper_links`, `grasp_joints` (N,) and `arm_joints` (N, 2) index the team's
    links and joints (`arm_joint_ids` are the joints' indices in the vehicle URDF, as in `World`,
    for the models that read it).
    """

    def _build(self) -> None:
        c = self.client
        veh = self.vehicle
        # the gripper's nominal pose in the base frame, from a throwaway copy of the vehicle (never drawn)
        probe = p.loadURDF(veh.urdf_path, basePosition=list(self.origin),
                           flags=p.URDF_USE_INERTIA_FROM_FILE | p.URDF_IGNORE_VISUAL_SHAPES, physicsClientId=c)
        info = [p.getJointInfo(probe, j, physicsClientId=c) for j in range(p.getNumJoints(probe, physicsClientId=c))]
        self.arm_joint_ids = [next(k for k, f in enumerate(info) if f[1].decode() == n) for n in veh.arm_joints]
        self.gripper_link = next(k for k, f in enumerate(info) if f[12].decode() == veh.gripper_link)
        for j, a in zip(self.arm_joint_ids, veh.arm_nominal):
            p.resetJointState(probe, j, a, 0.0, physicsClientId=c)
        ls = p.getLinkState(probe, self.gripper_link, computeForwardKinematics=1, physicsClientId=c)
        self.gripper_offset = np.array(ls[0]) - self.origin  # the link COM = the gripper origin (ls[4] is float32)
        p.removeBody(probe, physicsClientId=c)
        self._initial = self._initial_configuration()
        body = self.payload_body
        urdf_text = getattr(self, "_urdf_text", None)
        with tempfile.TemporaryDirectory(prefix="coop_aerial_team_") as tmp:
            mesh = None
            if body.spec.n_points > 2:
                mesh = str(Path(tmp) / "payload.obj")
                Path(mesh).write_text(_payload_obj(body))
            urdf = Path(tmp) / "team.urdf"
            urdf_text = team_urdf(veh, body, self._initial["yaw"], mesh)
            urdf.write_text(urdf_text)
            self.team = p.loadURDF(str(urdf), basePosition=list(self.origin), flags=self.physics.urdf_flags,
                                   physicsClientId=c)
        self._bodies.append(self.team)
        self.payload = self.team
        self.robots, self.constraints = [], []
        names = {p.getJointInfo(self.team, j, physicsClientId=c)[1].decode(): j
                 for j in range(p.getNumJoints(self.team, physicsClientId=c))}
        n = self.n_agents
        self.grasp_joints = [names[f"grasp_{i}"] for i in range(n)]
        self.gripper_links = list(self.grasp_joints)  # a link's index is its parent joint's
        self.arm_joints = np.array([[names[f"{jn}_{i}"] for jn in veh.arm_joints] for i in range(n)])
        base_child_joint = next(f[1].decode() for f in info if f[16] == -1)  # the joint hanging on the base
        self.base_links = [names[f"{base_child_joint}_{i}"] for i in range(n)]
        self._read_links = self.base_links + self.gripper_links  # one getLinkStates per read
        for link in range(-1, p.getNumJoints(self.team, physicsClientId=c)):
            p.changeDynamics(self.team, link, linearDamping=0.0, angularDamping=0.0, jointDamping=0.0,
                             physicsClientId=c)
            p.setCollisionFilterGroupMask(self.team, link, _ROBOT_GROUP, _PLANE_GROUP, physicsClientId=c)
        self._all_arm_joints = self.arm_joints.reshape(-1).tolist()
        p.setJointMotorControlArray(self.team, self._all_arm_joints, p.VELOCITY_CONTROL,
                                    forces=[0.0] * len(self._all_arm_joints), physicsClientId=c)
        self._wrenches = _GraspWrenches(urdf_text, veh, body, self._initial["yaw"])
        self._place_initial()

    def _place_initial(self) -> None:
        c = self.client
        pos, rot, _, _ = self._start_pose()  # the vehicles hang on the payload (the tree's base)
        com, r_in = self.payload_body.inertial_pose_from_payload(pos, rot)
        p.resetBasePositionAndOrientation(self.team, list(com + self.origin), list(matrix_to_quat(r_in)),
                                          physicsClientId=c)
        p.resetBaseVelocity(self.team, [0, 0, 0], [0, 0, 0], physicsClientId=c)
        for joints in self.arm_joints:
            for j, a in zip(joints.tolist(), self.vehicle.arm_nominal):
                p.resetJointState(self.team, j, -float(a), 0.0, physicsClientId=c)

    # ------------------------------------------------------------------ run
    def begin_lists(self, act: Actuation, forces: list, torques: list, joints: list) -> None:
        self._forces, self._torques = forces, torques
        self._joint_cmd = [-t for row in joints for t in row]  # reversed joints: the opposite torque
        self._in_world = act.force_in_world
        if self._record_wrench:
            self._act_arrays = (np.array(act.force, dtype=float), np.array(act.torque, dtype=float))
            self._states = [self._tree_state()]
        else:
            self._states = None
        self.last_actuation = act

    def apply_substep(self, first: bool = False) -> None:
        c, team, in_world = self.client, self.team, self._in_world
        if in_world:
            # forward kinematics first: PyBullet applies link forces with the link transforms it
            # cached at its last kinematics update, which a stepSimulation leaves one substep old
            coms = p.getLinkStates(team, self.base_links, 0, 1, physicsClientId=c)
            for link, com, force, torque in zip(self.base_links, coms, self._forces, self._torques):
                p.applyExternalForce(team, link, force, com[0], p.WORLD_FRAME, c)
                p.applyExternalTorque(team, link, torque, p.LINK_FRAME, c)
        else:
            # the same refresh, except before a step's first substep: the state read that ended the
            # last step (or the reset) computed the kinematics of this very state (the same bits
            # with or without the refresh, tests/test_vector_env.py)
            if not first:
                p.getLinkStates(team, self.base_links, 0, 1, physicsClientId=c)
            origin = (0.0, 0.0, 0.0)
            for link, force, torque in zip(self.base_links, self._forces, self._torques):
                p.applyExternalForce(team, link, force, origin, p.LINK_FRAME, c)
                p.applyExternalTorque(team, link, torque, p.LINK_FRAME, c)
        p.setJointMotorControlArray(team, self._all_arm_joints, p.TORQUE_CONTROL, forces=self._joint_cmd,
                                    physicsClientId=c)
        if self.payload_wrench is not None:
            self._apply_payload_wrench()

    def end_substep(self) -> None:
        if self._states is not None:
            self._states.append(self._tree_state())

    def finish_step(self) -> None:
        if self._states is not None:
            force, torque = self._act_arrays
            self._wrench, self._deferred = None, self._wrench_of(self._states, force, torque, self._in_world)
        else:
            self._wrench, self._deferred = np.full((self.n_agents, 6), np.nan), None
        self.time += self.dt

    def _tree_state(self) -> tuple:
        """The state `_GraspWrenches.substep` takes (flat, as a tuple: converted when the wrench is
        computed; the COM position absolute), read from PyBullet now."""
        c, team = self.client, self.team
        com, quat = p.getBasePositionAndOrientation(team, c)
        lin, ang = p.getBaseVelocity(team, c)
        js = p.getJointStates(team, self._all_arm_joints, c)
        return com + quat + lin + ang + tuple(s[0] for s in js) + tuple(s[1] for s in js)

    def vehicle_links(self, i: int) -> list:
        links = self.__dict__.get("_agent_links")
        if links is None:
            c = self.client
            names = [p.getJointInfo(self.team, j, physicsClientId=c)[1].decode()
                     for j in range(p.getNumJoints(self.team, physicsClientId=c))]
            links = self._agent_links = [
                [(self.team, self.base_links[a], True)] +
                [(self.team, j, False) for j, nm in enumerate(names) if nm.endswith(f"_{a}") and j != self.base_links[a]]
                for a in range(self.n_agents)]
        return links[i]

    def _vehicle_factors_changed(self, factors: np.ndarray) -> None:
        self._wrenches.set_vehicle_factors(factors)

    def _remove_bodies(self) -> None:
        c = self.client
        for uid in self._bodies:
            p.removeBody(uid, physicsClientId=c)
        self._bodies = []

    # The grasp wrench is computed when first read: a training loop that never reads it does not
    # pay for the RNEA (about 60 us a substep); the substeps' states are kept for it.
    @property
    def grasp_wrench(self) -> np.ndarray:
        """(N, 6): as `World.grasp_wrench` (force, N, and moment about the grasp point, N m, that
        each gripper applies on the payload, world axes, averaged over the last step's substeps)."""
        if self._wrench is None:
            self._wrench = self._deferred()
        return self._wrench

    @grasp_wrench.setter
    def grasp_wrench(self, value: np.ndarray) -> None:
        self._wrench, self._deferred = value, None

    def grasp_wrench_deferred(self):
        """A function of no arguments that returns this step's `grasp_wrench`, also after later
        steps (it holds the step's substep states; computed once, whoever reads it first)."""
        if self._wrench is not None:
            value = self._wrench
            return lambda: value
        return self._deferred

    def _wrench_of(self, states: list, force: np.ndarray, torque: np.ndarray, in_world: bool):
        wrenches, dt, k, memo, origin = self._wrenches, self.physics_dt, len(states) - 1, [], self.origin

        def compute() -> np.ndarray:
            if not memo:
                x = [np.array(st) for st in states]
                for xi in x:
                    xi[0:3] -= origin  # the slot-relative COM (exact)
                acc = wrenches.substep(x[0], x[1], dt, force, torque, in_world)
                for s in range(1, k):  # summed in substep order, as World does
                    acc = acc + wrenches.substep(x[s], x[s + 1], dt, force, torque, in_world)
                memo.append(acc / k)
            return memo[0]

        return compute

    # ------------------------------------------------------------------ read
    def raw_rows(self, pad_to: int | None = None) -> tuple[list, list, tuple]:
        c, team = self.client, self.team
        links = p.getLinkStates(team, self._read_links, 1, 1, physicsClientId=c)
        js = p.getJointStates(team, self._all_arm_joints, physicsClientId=c)
        n = self.n_agents
        pad = (pad_to or n) - n
        rows = [ls[0] + ls[1] + ls[6] + ls[7] for ls in links]  # bases, then grippers
        joints = [(-s[0], -s[1]) for s in js]  # reversed joints: q = -q'
        if pad:
            rows = rows[:n] + [_ZERO_ROW] * pad + rows[n:] + [_ZERO_ROW] * pad
            joints = joints + [(0.0, 0.0)] * (pad * self.arm_joints.shape[1])
        com, q = p.getBasePositionAndOrientation(team, c)
        lin, ang = p.getBaseVelocity(team, c)
        return rows, joints, com + q + lin + ang

    def base_rotations(self) -> np.ndarray:
        bases = p.getLinkStates(self.team, self.base_links, 0, 0, physicsClientId=self.client)
        return quat_to_matrix_batch(np.array([b[1] for b in bases]))
