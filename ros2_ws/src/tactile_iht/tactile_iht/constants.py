"""Names, orders, limits and geometry shared by every part of the system.

This is the one place joint names, joint orders, joint limits, taxel positions, pad geometry,
rates and topic names are written down (facts: allegro_model.md, hardware_protocols.md).
Everything else imports from here.

Frames (SI units, REP-103):
- ``palm``: the Allegro ``base_link`` frame (+x palm normal, +z toward the fingers).
- ``world`` (scene): the palm faces up; palm +x -> world +z, palm +z -> world +x (fingers),
  palm +y -> world -y. The translation direction of the paper (toward the ring finger) is world +y.
- ``reskin_pad``: origin at the centre of the pad's top surface; +x along the translation
  direction (palm -y), +y toward the wrist (palm -z), +z the outward surface normal (palm +x).
  It equals the authors' Isaac world frame up to a translation, so the release's taxel
  coordinates carry over unchanged in x and y. Shear signals S_x, S_y are in this frame.
"""
from __future__ import annotations

import numpy as np

# --------------------------------------------------------------------------------------------
# Joints. The contract is the name; CAN order (index 0-3, middle 4-7, ring 8-11, thumb 12-15)
# is the order of every array in this project unless a docstring says otherwise.
FINGERS: tuple[str, ...] = ("index", "middle", "ring", "thumb")
JOINT_NAMES: tuple[str, ...] = tuple(f"joint_{i}.0" for i in range(16))
NUM_JOINTS = 16
FINGER_OF_JOINT: tuple[str, ...] = tuple(FINGERS[i // 4] for i in range(16))

# The policy's internal order (index, thumb, middle, ring) as in the paper's Isaac pipeline.
# POLICY_FROM_CAN[k] is the CAN index of policy slot k. This permutation exists only here.
POLICY_FROM_CAN = np.array([0, 1, 2, 3, 12, 13, 14, 15, 4, 5, 6, 7, 8, 9, 10, 11], dtype=np.int64)
CAN_FROM_POLICY = np.argsort(POLICY_FROM_CAN)


def can_to_policy(x: np.ndarray) -> np.ndarray:
    """Reorder the last axis from CAN order to policy order. Shape: (..., 16)."""
    return np.asarray(x)[..., POLICY_FROM_CAN]


def policy_to_can(x: np.ndarray) -> np.ndarray:
    """Reorder the last axis from policy order to CAN order. Shape: (..., 16)."""
    return np.asarray(x)[..., CAN_FROM_POLICY]


# Joint limits (rad), CAN order: the Menagerie/simlab V4 ranges (= URDF limits after the 0.1 rad
# safety margin). Used for the simulated joints, target clipping in training and deployment, and
# the driver's command clamp.
_FINGER_LOWER = [-0.47, -0.196, -0.174, -0.227]
_FINGER_UPPER = [0.47, 1.61, 1.709, 1.618]
_THUMB_LOWER = [0.263, -0.105, -0.189, -0.162]
_THUMB_UPPER = [1.396, 1.163, 1.644, 1.719]
JOINT_LOWER = np.array(_FINGER_LOWER * 3 + _THUMB_LOWER, dtype=np.float64)
JOINT_UPPER = np.array(_FINGER_UPPER * 3 + _THUMB_UPPER, dtype=np.float64)

# Home pose (rad, CAN order): the Allegro drivers' default (deg: index 0,-10,45,45; middle same;
# ring 5,-5,50,45; thumb 60,25,15,45).
HOME_POSE = np.deg2rad(np.array([0, -10, 45, 45, 0, -10, 45, 45, 5, -5, 50, 45, 60, 25, 15, 45],
                                dtype=np.float64))

# --------------------------------------------------------------------------------------------
# Allegro V4 actuation (hardware_protocols.md 2.3). Normalised torque 1.0 <-> 1200 PWM (12 V V4).
PWM_PER_UNIT_TORQUE_V4 = 1200.0
# Per-joint PWM clamps, CAN order (index/middle/ring j0..j3 = 375, 675, 450, 285; thumb 525, 405, 270, 270).
PWM_LIMIT = np.array([375, 675, 450, 285] * 3 + [525, 405, 270, 270], dtype=np.float64)
# The vendor's maximum joint torque; taken as the N*m value of normalised torque 1.0 so that the
# driver can run the same N*m PD law as the simulation. An assumption (V4 has no torque sensing).
NM_PER_UNIT_TORQUE = 0.7
RAD_PER_TICK = np.deg2rad(333.3 / 65536.0)  # 8.8765e-5 rad per encoder tick

# --------------------------------------------------------------------------------------------
# Rates (as deployed).
POLICY_HZ = 20.0
PD_HZ = 300.0
RESKIN_HZ = 78.0
MOCAP_HZ = 240.0
SIM_DT = 1.0 / PD_HZ                      # one physics step = one PD update
SUBSTEPS = int(round(PD_HZ / POLICY_HZ))  # 15 physics steps per policy step
CONTROL_DT = SUBSTEPS * SIM_DT            # 0.05 s

# --------------------------------------------------------------------------------------------
# ReSkin palm pad and taxels.
NUM_TAXELS = 16
PAD_SIZE = (0.096455, 0.037168, 0.0015)  # m: along translation axis, along the fingers, thickness
# Pad frame in the palm frame: origin = centre of the pad's top surface.
PAD_ORIGIN_IN_PALM = np.array([0.014, 0.00049, -0.02230])
# Columns = pad x, y, z axes expressed in palm coordinates.
PAD_AXES_IN_PALM = np.array([[0.0, 0.0, 1.0],
                             [-1.0, 0.0, 0.0],
                             [0.0, -1.0, 0.0]])
# Taxel origins in the pad frame (m). From the release's world coordinates (facts 3.1) shifted by
# the pad origin; z = -0.014: the magnetometers sit 14 mm below the pad's top surface.
_TAXEL_RELEASE_XY = np.array([
    [-0.03889, 0.01485], [-0.03819, 0.03049], [-0.02667, 0.00885], [-0.02439, 0.01985],
    [-0.02389, 0.03335], [-0.01189, 0.02785], [-0.01261, 0.01139], [0.00000, 0.01908],
    [-0.00011, 0.03342], [0.01211, 0.02785], [0.01261, 0.01135], [0.02696, 0.00891],
    [0.02461, 0.01985], [0.02381, 0.03350], [0.03814, 0.03054], [0.03917, 0.01492]])
# Release world -> pad frame: the pad top-surface centre is at release world (-0.00049, 0.0223, 0.514).
TAXEL_POS_PAD = np.column_stack([
    _TAXEL_RELEASE_XY[:, 0] + 0.00049,
    _TAXEL_RELEASE_XY[:, 1] - 0.0223,
    np.full(16, -0.014)])
# Sensing threshold from the taxel origin (m): 0.0175 + 0.01 range, per the release.
TAXEL_SENSE_RADIUS = 0.0275
TAXEL_THRESHOLD_NOISE = 0.15      # +-15 % per point and taxel, redrawn per episode
TACTILE_EPS = 1e-2                # deadband of the thresholded signals
TACTILE_FLIP_FRACTION = 0.03      # fraction of elements replaced by random values
POINT_DENSITY_NORMALISER = 1e5    # the release divides points/m^2 by this "to bring it to ones"

# --------------------------------------------------------------------------------------------
# Topics (DESIGN.md contracts).
TOPIC_RESKIN_RAW = "/reskin/raw"
TOPIC_RESKIN_TACTILE = "/reskin/tactile"
TOPIC_JOINT_STATES = "/allegro/joint_states"
TOPIC_JOINT_CMD = "/allegro/joint_cmd"
TOPIC_OBJECT_POSE = "/object/pose"
TOPIC_DIAGNOSTICS = "/diagnostics"
TOPIC_CLOCK = "/clock"
TOPIC_POLICY_EXTRINSICS = "/policy/extrinsics"
TOPIC_POLICY_ACTION = "/policy/action"
# sim_node: the joint targets its PD holds, stamped with the sim time from which they act (a
# command takes effect at the first physics step after it arrives; the t = 0 grasp target too)
TOPIC_JOINT_TARGET = "/sim/joint_target"
FRAME_PAD = "reskin_pad"
FRAME_WORLD = "world"
FRAME_PALM = "palm"

# The policy's extra outputs (issue: analysis). Both are sensor_msgs/JointState, stamped, with
# these names: /policy/extrinsics carries the estimated extrinsics z_hat in `position`;
# /policy/action carries the raw action a in [-1, 1] (CAN order, names JOINT_NAMES) in `position`.
EXTRINSICS_DIM = 8
EXTRINSICS_NAMES: tuple[str, ...] = tuple(f"z_{i}" for i in range(EXTRINSICS_DIM))
