"""The MuJoCo scene, built in code with MjSpec: the right Allegro Hand V4 palm up, the ReSkin palm
pad with its 16 taxel sites, and one object. Used by the training environments, ``sim_node`` and
the device emulators alike.

Kinematics, collision primitives and compiled masses/inertias follow facts/allegro_model.md
(Menagerie ``wonik_allegro/right_hand.xml``). Hand tilt rotates gravity relative to the palm
(positive tilt makes the translation direction, world +y, uphill).
"""
from __future__ import annotations

from dataclasses import dataclass, field

import mujoco
import numpy as np

from .. import constants as C
from ..pd import PDGains, apply_to_model
from ..transforms import mat_to_quat
from .objects import ObjectSpec, get_object

MAX_TILT_DEG = 45.0

# Palm body pose in the world: palm +x -> world +z (palm faces up), palm +z -> world +x.
PALM_QUAT = (0.0, 0.7071067811865476, 0.0, 0.7071067811865476)

# Group bits: the hand and the pad collide with the object and the floor only, never with each
# other (fewer contact pairs; finger-finger contact is rare in this task and not in the paper).
HAND_CONTYPE, HAND_CONAFFINITY = 2, 1
OBJ_CONTYPE, OBJ_CONAFFINITY = 1, 2

# name, parent, pos, quat, joint axis, (mass, ipos, iquat, diaginertia) from the compiled Menagerie model.
_FINGER_INERTIA = {
    "base": (0.007232, (-0.00078, -0.00001, 0.00828), (0.6841, 0.6859, -0.1754, 0.1752), (7.654e-7, 6.888e-7, 3.550e-7)),
    "proximal": (0.027276, (0.0, -0.00009, 0.02700), (1.0, 0.0, 0.0, 0.0), (1.186e-5, 1.128e-5, 2.266e-6)),
    "medial": (0.018464, (-0.00019, -0.00008, 0.02259), (0.9999, -0.0003, 0.0139, 0.0002), (4.287e-6, 3.636e-6, 1.674e-6)),
    "distal": (0.007512, (-0.00052, 0.0, 0.00725), (0.6878, 0.6877, 0.1645, -0.1643), (7.964e-7, 7.282e-7, 3.778e-7)),
    "tip": (0.006845, (0.0, 0.0, 0.02540), (1.0, 0.0, 0.0, 0.0), (4.558e-7, 4.558e-7, 4.496e-7)),
}
_THUMB_INERTIA = {
    "base": (0.038258, (-0.01792, 0.00802, 0.01231), (0.7009, 0.0591, -0.0632, 0.7080), (1.075e-5, 9.166e-6, 7.109e-6)),
    "proximal": (0.007219, (-0.00078, -0.00001, 0.00810), (0.6839, 0.6857, -0.1762, 0.1760), (7.637e-7, 6.874e-7, 3.539e-7)),
    "medial": (0.022496, (-0.00016, 0.00002, 0.02111), (1.0, 0.0, -0.0090, 0.0001), (7.528e-6, 6.583e-6, 2.141e-6)),
    "distal": (0.016334, (0.0, 0.0, 0.01308), (1.0, 0.0019, 0.0, 0.0), (2.914e-6, 2.590e-6, 1.357e-6)),
    "tip": (0.006845, (0.0, 0.0, 0.04100), (1.0, 0.0, 0.0, 0.0), (4.558e-7, 4.558e-7, 4.496e-7)),
}
# collision boxes (half-extents, pos) per link, and the tip capsule (radius, half-length, z)
_FINGER_BOX = {"base": ((0.0098, 0.01375, 0.0082), (0, 0, 0.0082)),
               "proximal": ((0.0098, 0.01375, 0.027), (0, 0, 0.027)),
               "medial": ((0.0098, 0.01375, 0.0192), (0, 0, 0.0192)),
               "distal": ((0.0098, 0.01375, 0.008), (0, 0, 0.008))}
_THUMB_BOX = {"base": ((0.0179, 0.017, 0.02275), (-0.0179, 0.009, 0.0145)),
              "proximal": ((0.0098, 0.01375, 0.00885), (0, 0, 0.00885)),
              "medial": ((0.0098, 0.01375, 0.0257), (0, 0, 0.0257)),
              "distal": ((0.0098, 0.01375, 0.0157), (0, 0, 0.0157))}
_FINGER_TIP = (0.012, 0.01, 0.019)
_THUMB_TIP = (0.012, 0.008, 0.035)

# (prefix, base pos, base quat) for the three fingers, CAN order.
_FINGERS = (("ff", (0.0, 0.0435, -0.001542), (0.999048, -0.0436194, 0.0, 0.0)),
            ("mf", (0.0, 0.0, 0.0007), (1.0, 0.0, 0.0, 0.0)),
            ("rf", (0.0, -0.0435, -0.001542), (0.999048, 0.0436194, 0.0, 0.0)))
_LINK_OFFSETS = {"proximal": (0, 0, 0.0164), "medial": (0, 0, 0.054), "distal": (0, 0, 0.0384)}
_THUMB_OFFSETS = {"base": ((-0.0182, 0.019333, -0.045987), (0.477714, -0.521334, -0.521334, -0.477714)),
                  "proximal": ((-0.027, 0.005, 0.0399), None), "medial": ((0, 0, 0.0177), None),
                  "distal": ((0, 0, 0.0514), None)}
_THUMB_AXES = ((-1, 0, 0), (0, 0, 1), (0, 1, 0), (0, 1, 0))
LINKS = ("base", "proximal", "medial", "distal")
FINGERTIP_BODIES = ("ff_tip", "mf_tip", "rf_tip", "th_tip")  # CAN finger order


@dataclass
class SceneConfig:
    """Everything that changes the compiled scene."""

    object: str = "cylinder_train"
    """Object name (see tactile_iht.sim.objects.OBJECTS), or "none" for the bare hand."""
    scale: float = 1.0
    """Object scale across its long axis (radius, thickness; 0.5-1.5), and along it unless
    `length_scale` is given."""
    length_scale: float | None = None
    """Object scale along its long axis (local z; 0.5-1.5); None = `scale` (uniform)."""
    object_mass: float | None = None
    """Total object mass in kg; None = the object's nominal mass."""
    com_offset: tuple[float, float, float] = (0.0, 0.0, 0.0)
    """Object COM offset in its own frame, m."""
    friction: float = 1.0
    """Sliding friction of every hand shape and the object (MuJoCo takes the max of a pair)."""
    pad_friction: float | None = None
    """Override of the palm pad's friction (e.g. the PET sheet); None = `friction`."""
    tilt_deg: float = 0.0
    """Hand tilt: rotation of gravity about the finger axis (world x), degrees in [-45, 45]; positive
    puts the translation direction (world +y) uphill."""
    gains: PDGains = field(default_factory=PDGains)
    """The joint PD (runs inside each physics step)."""
    joint_damping: float = 0.01
    """Passive joint damping, N*m*s/rad."""
    armature: float = 0.001
    """Joint armature, kg*m^2 (the release's value)."""
    timestep: float = C.SIM_DT
    """Physics step, s (one PD update)."""
    floor: bool = True
    """A floor plane 0.25 m below the palm so a dropped object comes to rest."""

    def validate(self) -> None:
        if self.object != "none":
            get_object(self.object)
        if not (0.5 <= float(self.scale) <= 1.5):
            raise ValueError(f"scale must be in [0.5, 1.5], got {self.scale}")
        if self.length_scale is not None and not (0.5 <= float(self.length_scale) <= 1.5):
            raise ValueError(f"length_scale must be in [0.5, 1.5] or None, got {self.length_scale}")
        if not (-MAX_TILT_DEG <= float(self.tilt_deg) <= MAX_TILT_DEG):
            raise ValueError(f"tilt_deg must be in [-{MAX_TILT_DEG:g}, {MAX_TILT_DEG:g}] degrees, got {self.tilt_deg}")
        if self.object_mass is not None and not (0.005 <= float(self.object_mass) <= 5.0):
            raise ValueError(f"object_mass must be in [0.005, 5.0] kg or None, got {self.object_mass}")
        if len(self.com_offset) != 3 or max(abs(float(c)) for c in self.com_offset) > 0.05:
            raise ValueError(f"com_offset must be 3 values within +-0.05 m, got {self.com_offset}")
        for name in ("friction",) + (("pad_friction",) if self.pad_friction is not None else ()):
            v = float(getattr(self, name))
            if not (0.01 <= v <= 10.0):
                raise ValueError(f"{name} must be in [0.01, 10], got {v}")
        if not (1e-4 <= self.timestep <= 0.01):
            raise ValueError(f"timestep must be in [1e-4, 0.01] s, got {self.timestep}")


def gravity_vector(tilt_deg: float) -> np.ndarray:
    """Gravity (m/s^2, world frame) for a hand tilted by tilt_deg about world x; positive tilt
    gives gravity a component along -y, so moving the object toward +y goes uphill."""
    t = np.deg2rad(tilt_deg)
    return 9.81 * np.array([0.0, -np.sin(t), -np.cos(t)])


def pad_pose_world() -> tuple[np.ndarray, np.ndarray]:
    """Pad frame origin (3,) and rotation (3, 3) in the world for the untilted scene."""
    # palm->world: palm x -> world z, palm y -> world -y, palm z -> world x
    r_palm = np.column_stack([[0, 0, 1], [0, -1, 0], [1, 0, 0]]).astype(np.float64)
    return r_palm @ C.PAD_ORIGIN_IN_PALM, r_palm @ C.PAD_AXES_IN_PALM


def object_start_pose(spec: ObjectSpec, scale: float, length_scale: float | None = None) -> tuple[np.ndarray, np.ndarray]:
    """A resting pose on the pad, axis along world +-y (spec.start_axis_sign), origin shifted along y
    by spec.start_shift (scaled by the length scale). (pos (3,), quat wxyz (4,))."""
    pad_pos, _ = pad_pose_world()
    ls = scale if length_scale is None else length_scale
    pos = pad_pos + np.array([0.0, spec.start_shift * ls, spec.rest_height * scale + 0.001])
    if spec.start_axis_sign >= 0:
        quat = np.array([np.sqrt(0.5), -np.sqrt(0.5), 0.0, 0.0])  # local z -> world +y
    else:
        quat = np.array([np.sqrt(0.5), np.sqrt(0.5), 0.0, 0.0])   # local z -> world -y
    return pos, quat


def _add_link(parent, name, pos, quat, axis, joint_range, inertia, box, tip, cfg: SceneConfig):
    body = parent.add_body(name=name, pos=list(pos))
    if quat is not None:
        body.quat = list(quat)
    mass, ipos, iquat, diag = inertia
    body.mass, body.ipos, body.iquat, body.inertia = mass, list(ipos), list(iquat), list(diag)
    body.explicitinertial = True
    if axis is not None:
        body.add_joint(name=name.replace("_", "j_", 1), type=mujoco.mjtJoint.mjJNT_HINGE, axis=list(axis),
                       range=list(joint_range), limited=mujoco.mjtLimited.mjLIMITED_TRUE,
                       damping=cfg.joint_damping, armature=cfg.armature)
    if box is not None:
        body.add_geom(name=f"{name}_col", type=mujoco.mjtGeom.mjGEOM_BOX, size=list(box[0]), pos=list(box[1]),
                      contype=HAND_CONTYPE, conaffinity=HAND_CONAFFINITY, friction=[cfg.friction, 0.005, 0.0001],
                      rgba=[0.2, 0.2, 0.2, 1], mass=0)
    if tip is not None:
        r, half, z = tip
        body.add_geom(name=f"{name}_col", type=mujoco.mjtGeom.mjGEOM_CAPSULE, size=[r, half, 0], pos=[0, 0, z],
                      contype=HAND_CONTYPE, conaffinity=HAND_CONAFFINITY, friction=[cfg.friction, 0.005, 0.0001],
                      rgba=[0.9, 0.9, 0.9, 1], mass=0)
    return body


def _add_hand(spec: mujoco.MjSpec, cfg: SceneConfig) -> None:
    palm = spec.worldbody.add_body(name="palm", pos=[0, 0, 0], quat=list(PALM_QUAT))
    palm.mass, palm.ipos = 0.351356, [-0.00899, -0.00396, -0.04027]
    palm.iquat, palm.inertia = [0.4718, 0.8817, 0.0030, -0.0041], [4.477e-4, 3.007e-4, 2.435e-4]
    palm.explicitinertial = True
    palm.add_geom(name="palm_col", type=mujoco.mjtGeom.mjGEOM_BOX, size=[0.0204, 0.0565, 0.0475],
                  pos=[-0.0093, 0, -0.0475], contype=HAND_CONTYPE, conaffinity=HAND_CONAFFINITY,
                  friction=[cfg.friction, 0.005, 0.0001], rgba=[0.2, 0.2, 0.2, 1], mass=0)
    # ReSkin pad: a rigid plate, the continuous collision surface; taxel sites in the pad frame.
    pad = palm.add_body(name=C.FRAME_PAD, pos=C.PAD_ORIGIN_IN_PALM.tolist(),
                        quat=mat_to_quat(C.PAD_AXES_IN_PALM).tolist())
    pad.mass, pad.inertia, pad.explicitinertial = 0.01, [1e-6, 1e-6, 1e-6], True
    hx, hy, hz = (s / 2 for s in C.PAD_SIZE)
    mu = cfg.friction if cfg.pad_friction is None else cfg.pad_friction
    pad.add_geom(name="pad_col", type=mujoco.mjtGeom.mjGEOM_BOX, size=[hx, hy, hz], pos=[0, 0, -hz],
                 contype=HAND_CONTYPE, conaffinity=HAND_CONAFFINITY, friction=[mu, 0.005, 0.0001],
                 rgba=[0.15, 0.35, 0.15, 1], mass=0)
    for k, p in enumerate(C.TAXEL_POS_PAD):
        pad.add_site(name=f"taxel_{k}", pos=p.tolist(), size=[0.003, 0, 0], rgba=[1, 0, 0, 1])
    lo, hi = C.JOINT_LOWER, C.JOINT_UPPER
    for f, (prefix, pos, quat) in enumerate(_FINGERS):
        parent = palm
        for j, link in enumerate(LINKS):
            lpos, lquat = (pos, quat) if link == "base" else (_LINK_OFFSETS[link], None)
            axis = (0, 0, 1) if link == "base" else (0, 1, 0)
            parent = _add_link(parent, f"{prefix}_{link}", lpos, lquat, axis, (lo[4 * f + j], hi[4 * f + j]),
                               _FINGER_INERTIA[link], _FINGER_BOX[link], None, cfg)
        _add_link(parent, f"{prefix}_tip", (0, 0, 0), None, None, None, _FINGER_INERTIA["tip"], None, _FINGER_TIP, cfg)
    parent = palm
    for j, link in enumerate(LINKS):
        lpos, lquat = _THUMB_OFFSETS[link]
        parent = _add_link(parent, f"th_{link}", lpos, lquat, _THUMB_AXES[j], (lo[12 + j], hi[12 + j]),
                           _THUMB_INERTIA[link], _THUMB_BOX[link], None, cfg)
    _add_link(parent, "th_tip", (0, 0, 0), None, None, None, _THUMB_INERTIA["tip"], None, _THUMB_TIP, cfg)
    spec.add_exclude(bodyname1="palm", bodyname2="th_proximal")
    # One position actuator per joint, CAN order; gains written from PDGains after compiling.
    for i in range(C.NUM_JOINTS):
        prefix = ("ff", "mf", "rf", "th")[i // 4]
        act = spec.add_actuator(name=C.JOINT_NAMES[i], target=f"{prefix}j_{LINKS[i % 4]}",
                                trntype=mujoco.mjtTrn.mjTRN_JOINT)
        act.set_to_position(kp=1.0)
        act.ctrlrange = [lo[i], hi[i]]
        act.ctrllimited = mujoco.mjtLimited.mjLIMITED_TRUE
        act.forcelimited = mujoco.mjtLimited.mjLIMITED_TRUE
        act.forcerange = [-1.0, 1.0]


def _add_object(spec: mujoco.MjSpec, cfg: SceneConfig) -> None:
    obj = get_object(cfg.object)
    s = float(cfg.scale)
    sl = s if cfg.length_scale is None else float(cfg.length_scale)
    pos, quat = object_start_pose(obj, s, sl)
    body = spec.worldbody.add_body(name="object", pos=pos.tolist(), quat=quat.tolist())
    body.add_freejoint(name="object_free")
    shell_mass = obj.mass - (obj.internal.mass if obj.internal else 0.0)
    if cfg.object_mass is not None:
        shell_mass = float(cfg.object_mass) - (obj.internal.mass if obj.internal else 0.0)
        if shell_mass <= 0.001:
            raise ValueError(f"object_mass {cfg.object_mass} kg is not more than the internal mass of {obj.name}")
    wsum = sum(p.mass for p in obj.parts)
    for k, p in enumerate(obj.parts):
        size = [x * s for x in p.size] + [0.0] * (3 - len(p.size))
        if p.kind == "box":                       # local z = the long axis
            size[2] = p.size[2] * sl
        elif p.kind in ("cylinder", "capsule"):   # (radius, half-length along local z)
            size[1] = p.size[1] * sl
        gtype = {"box": mujoco.mjtGeom.mjGEOM_BOX, "cylinder": mujoco.mjtGeom.mjGEOM_CYLINDER,
                 "capsule": mujoco.mjtGeom.mjGEOM_CAPSULE, "sphere": mujoco.mjtGeom.mjGEOM_SPHERE}[p.kind]
        body.add_geom(name=f"object_col_{k}", type=gtype, size=size, pos=[p.pos[0] * s, p.pos[1] * s, p.pos[2] * sl], quat=list(p.quat),
                      mass=shell_mass * p.mass / wsum, contype=OBJ_CONTYPE, conaffinity=OBJ_CONAFFINITY,
                      friction=[cfg.friction, 0.005, 0.0001], rgba=list(p.rgba))
    if obj.internal is not None:
        w = body.add_body(name="object_internal", pos=[0, 0, 0])
        w.add_joint(name="object_slosh", type=mujoco.mjtJoint.mjJNT_SLIDE, axis=[0, 0, 1],
                    range=[-obj.internal.travel * sl, obj.internal.travel * sl], limited=mujoco.mjtLimited.mjLIMITED_TRUE,
                    damping=obj.internal.damping)
        w.add_geom(name="object_internal_vis", type=mujoco.mjtGeom.mjGEOM_SPHERE, size=[obj.internal.radius * s, 0, 0],
                   mass=obj.internal.mass, contype=0, conaffinity=0, rgba=[0.1, 0.3, 0.9, 0.5])


@dataclass
class SceneIndex:
    """Addresses in a compiled scene model (resolved once; everything else indexes with these)."""

    qpos_hand: np.ndarray      # (16,) CAN order
    dof_hand: np.ndarray       # (16,)
    act_hand: np.ndarray       # (16,)
    obj_body: int              # -1 without an object
    obj_qpos: int              # start of the free joint's 7 qpos
    obj_dof: int               # start of its 6 dofs
    pad_body: int
    taxel_sites: np.ndarray    # (16,)
    tip_bodies: np.ndarray     # (4,) CAN finger order
    obj_geoms: np.ndarray      # geoms of the object (shell and parts)
    hand_geoms: np.ndarray     # every hand and pad collision geom
    pad_geom: int

    @staticmethod
    def of(model: mujoco.MjModel) -> "SceneIndex":
        jid = [model.actuator_trnid[model.actuator(n).id, 0] for n in C.JOINT_NAMES]
        has_obj = mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_BODY, "object") >= 0
        obj_body = model.body("object").id if has_obj else -1
        obj_j = model.joint("object_free").id if has_obj else -1
        obj_geoms = np.flatnonzero(model.geom_bodyid == obj_body) if has_obj else np.zeros(0, np.int64)
        pad_body = model.body(C.FRAME_PAD).id
        hand_geoms = np.flatnonzero((model.geom_contype == HAND_CONTYPE) & (model.geom_bodyid > 0))
        return SceneIndex(
            qpos_hand=np.array([model.jnt_qposadr[j] for j in jid]),
            dof_hand=np.array([model.jnt_dofadr[j] for j in jid]),
            act_hand=np.array([model.actuator(n).id for n in C.JOINT_NAMES]),
            obj_body=obj_body,
            obj_qpos=int(model.jnt_qposadr[obj_j]) if has_obj else -1,
            obj_dof=int(model.jnt_dofadr[obj_j]) if has_obj else -1,
            pad_body=pad_body,
            taxel_sites=np.array([model.site(f"taxel_{k}").id for k in range(C.NUM_TAXELS)]),
            tip_bodies=np.array([model.body(n).id for n in FINGERTIP_BODIES]),
            obj_geoms=obj_geoms,
            hand_geoms=hand_geoms,
            pad_geom=model.geom("pad_col").id,
        )


def build_spec(cfg: SceneConfig) -> mujoco.MjSpec:
    """The scene as an editable MjSpec (validated config)."""
    cfg.validate()
    spec = mujoco.MjSpec()
    spec.modelname = f"allegro_reskin_{cfg.object}"
    spec.option.timestep = cfg.timestep
    spec.option.integrator = mujoco.mjtIntegrator.mjINT_IMPLICITFAST
    spec.option.cone = mujoco.mjtCone.mjCONE_PYRAMIDAL
    spec.option.gravity = gravity_vector(cfg.tilt_deg).tolist()
    spec.option.iterations = 20
    spec.option.ls_iterations = 10
    spec.compiler.autolimits = True
    spec.compiler.degree = False  # every angle in this project is in radians
    _add_hand(spec, cfg)
    if cfg.object != "none":
        _add_object(spec, cfg)
    if cfg.floor:
        spec.worldbody.add_geom(name="floor", type=mujoco.mjtGeom.mjGEOM_PLANE, size=[0.5, 0.5, 0.01],
                                pos=[0, 0, -0.25], contype=HAND_CONTYPE, conaffinity=HAND_CONAFFINITY,
                                rgba=[0.8, 0.8, 0.8, 1])
    return spec


def build_model(cfg: SceneConfig | None = None, edit_spec=None) -> mujoco.MjModel:
    """Compile the scene (the COM offset in the spec, offset_com_in_spec) and write the PD gains
    into it. edit_spec(spec), if given, edits the MjSpec before compiling (e.g.
    sim.overlay.apply_overlay_spec)."""
    cfg = cfg or SceneConfig()
    spec = build_spec(cfg)
    if edit_spec is not None:
        edit_spec(spec)
    if cfg.object != "none" and any(cfg.com_offset):
        offset_com_in_spec(spec, cfg.com_offset)
    model = spec.compile()
    idx = SceneIndex.of(model)
    apply_to_model(model, cfg.gains, idx.act_hand)
    return model


def offset_com_in_spec(spec: mujoco.MjSpec, offset, body: str = "object") -> None:
    """Move a body's centre of mass by `offset` (m, body frame) in the spec, before compiling: its
    inertial is written explicitly (mass, principal inertia and its frame as compiled from the
    geoms, the COM moved). MuJoCo decides at compile time whether a body is "simple" (COM at its
    origin: a diagonal block of the sparse mass matrix). A COM moved in the compiled model keeps
    that structure, so translation and rotation stay uncoupled: an 8 mm offset then moved the joints
    of a grasp 5e-4 rad (RMS) away from the compiled offset within a second."""
    probe = spec.compile()
    b = probe.body(body).id
    s = spec.body(body)
    s.explicitinertial = True
    s.mass = float(probe.body_mass[b])
    s.inertia = probe.body_inertia[b].copy()
    s.iquat = probe.body_iquat[b].copy()
    s.ipos = probe.body_ipos[b] + np.asarray(offset, dtype=np.float64)


def set_body_inertial(model: mujoco.MjModel, body: int, *, mass: float | None = None, inertia=None, ipos=None,
                      data: mujoco.MjData | None = None) -> None:
    """Set a body's mass (kg), principal inertia (kg m^2) and/or centre of mass `ipos` (m, body
    frame) in a compiled model, in place, and recompute what MuJoCo derived from them at compile time
    (mj_setConst: the inverse weights that set contact softness, subtree masses); without that a
    heavier object keeps the nominal one's contacts. A new ipos clears the same-frame flag (or MuJoCo
    keeps assuming the COM at the body origin in the kinematics); it is refused for a body compiled
    as "simple", whose mass-matrix structure assumes the COM at its origin (offset_com_in_spec is the
    way there). `data`: scratch MjData to reuse."""
    if mass is not None:
        model.body_mass[body] = float(mass)
    if inertia is not None:
        model.body_inertia[body] = np.asarray(inertia, dtype=np.float64)
    if ipos is not None:
        ipos = np.asarray(ipos, dtype=np.float64)
        a, n = model.body_dofadr[body], model.body_dofnum[body]
        simple = bool(model.body_simple[body]) or bool(np.any(model.dof_simplenum[a:a + n]))
        if simple and not np.allclose(ipos, model.body_ipos[body], rtol=0.0, atol=1e-12):
            raise ValueError(
                f"body '{model.body(body).name}' was compiled as a simple body (its COM at its origin: a "
                "diagonal block of the sparse mass matrix, fixed at compile time); its COM cannot be moved "
                "after compiling. Move it in the spec (sim.scene.offset_com_in_spec) or give the body a child")
        model.body_ipos[body] = ipos
        model.body_sameframe[body] = 0
    mujoco.mj_setConst(model, data if data is not None else mujoco.MjData(model))


def reset_data(model: mujoco.MjModel, data: mujoco.MjData, hand_q: np.ndarray | None = None,
               obj_pos: np.ndarray | None = None, obj_quat: np.ndarray | None = None) -> None:
    """Reset to a hand pose (CAN order, rad; default home) with targets = pose and the object at
    obj_pos/obj_quat (wxyz; default resting on the pad). Velocities zero, forward kinematics run."""
    idx = SceneIndex.of(model)
    mujoco.mj_resetData(model, data)
    q = C.HOME_POSE if hand_q is None else np.asarray(hand_q, dtype=np.float64)
    q = np.clip(q, C.JOINT_LOWER, C.JOINT_UPPER)
    data.qpos[idx.qpos_hand] = q
    data.ctrl[idx.act_hand] = q
    if idx.obj_body >= 0:
        if obj_pos is not None:
            data.qpos[idx.obj_qpos:idx.obj_qpos + 3] = obj_pos
        if obj_quat is not None:
            data.qpos[idx.obj_qpos + 3:idx.obj_qpos + 7] = np.asarray(obj_quat) / np.linalg.norm(obj_quat)
    mujoco.mj_forward(model, data)
