"""Synthetic gaits, extrinsics and recordings with known answers for the analysis tests."""
from pathlib import Path

import numpy as np
import pytest

from tactile_iht.analysis import Rollout
from tactile_iht.constants import EXTRINSICS_NAMES, JOINT_NAMES

GAIT_HZ = 1.0
AMP = 0.3          # rad
# Per-cycle amplitude deviations, repeating every 5 cycles: mean 0, sum of squares 0.1. A 10 s
# gait at 1 Hz has 10 flexion maxima (each deviation twice: sum of squares 0.2), so the sample
# standard deviation (ddof=1) of the section points is AMP * scale * sqrt(0.2 / 9) (by hand).
DEVIATIONS = np.array([0.0, 0.2, -0.2, 0.1, -0.1])
SPREAD_PER_SCALE = AMP * np.sqrt(0.2 / 9)  # 0.0447214 rad per unit of ``scale``


def gait(duration=10.0, rate=300.0, scale=0.0, phase=None):
    """A finger gait: joint j = c_j + A_k sin(theta), theta = 2 pi f t + phi_j, where cycle k
    (theta in [2 pi k, 2 pi (k+1))) has amplitude A_k = AMP (1 + scale * DEVIATIONS[k % 5]).
    The amplitude only changes where sin(theta) = 0, so q is continuous, and every flexion
    maximum (q_dot + -> -) is at exactly c_j + A_k. Returns t (T,), q (T, 16), qdot (T, 16)."""
    t = np.arange(int(round(duration * rate))) / rate
    # Phases in (pi/2, 3 pi/2): every joint starts past a maximum and ends before one, so each
    # of the 10 cycles contributes exactly one complete maximum.
    phase = np.linspace(np.pi / 2 + 0.2, 3 * np.pi / 2 - 0.2, 16) if phase is None else phase
    theta = 2 * np.pi * GAIT_HZ * t[:, None] + phase[None, :]
    k = np.floor(theta / (2 * np.pi)).astype(int)
    a = AMP * (1.0 + scale * DEVIATIONS[k % 5])
    centre = np.linspace(0.2, 0.8, 16)
    q = centre + a * np.sin(theta)
    qdot = a * 2 * np.pi * GAIT_HZ * np.cos(theta)
    return t, q, qdot


def cluster(n, centre, sigma, seed):
    return np.random.default_rng(seed).normal(centre, sigma, size=(n, 8))


def make_rollout(name="r", policy="A", scale=0.0, z_centre=0.0, z_sigma=0.1, success=True, seed=0,
                 duration=10.0, obj="cylinder", tilt=0.0):
    t, q, qdot = gait(duration, scale=scale)
    t_z = np.arange(int(duration * 20)) / 20.0
    return Rollout(name=name, policy=policy, object=obj, tilt=tilt, t=t, q=q, qdot=qdot,
                   z_hat=cluster(len(t_z), z_centre, z_sigma, seed), t_z=t_z, success=success)


def bag_writer():
    """write(path, rollout, shuffle_names=False, drop=(), custom=None, translation=0.05, names=None):
    a rosbag2 (MCAP) directory written with rosbags' Writer, with /allegro/joint_states,
    /policy/extrinsics and /object/pose (object moving +y by ``translation`` m over the rollout).
    shuffle_names: every other joint-state message in another joint order; drop: any of "joints",
    "z", "pose"; custom: metadata custom_data; names: the 16 joint names to write."""
    from rosbags.rosbag2 import StoragePlugin, Writer
    from rosbags.typesys import Stores, get_typestore

    ts = get_typestore(Stores.ROS2_JAZZY)
    T = ts.types
    JS, PS = T["sensor_msgs/msg/JointState"], T["geometry_msgs/msg/PoseStamped"]
    H, Time = T["std_msgs/msg/Header"], T["builtin_interfaces/msg/Time"]
    P, Pt, Q = T["geometry_msgs/msg/Pose"], T["geometry_msgs/msg/Point"], T["geometry_msgs/msg/Quaternion"]
    empty = np.zeros(0)

    def header(sec):
        ns = int(round((sec + 100.0) * 1e9))  # +100 s: a stamp of 0 would mean "no stamp"
        return H(stamp=Time(sec=ns // 10**9, nanosec=ns % 10**9), frame_id=""), ns

    def write(path: Path, r: Rollout, shuffle_names=False, drop=(), custom=None, translation=0.05,
              names=None):
        names = list(names or JOINT_NAMES)
        perm = np.random.default_rng(1).permutation(16)
        with Writer(path, version=9, storage_plugin=StoragePlugin.MCAP) as w:
            for k, v in (custom or {}).items():
                w.set_custom_data(k, str(v))
            if "joints" not in drop:
                c = w.add_connection("/allegro/joint_states", JS.__msgtype__, typestore=ts)
                for i in range(len(r.t)):
                    h, ns = header(r.t[i])
                    order = perm if (shuffle_names and i % 2) else np.arange(16)
                    m = JS(header=h, name=[names[j] for j in order], position=r.q[i, order],
                           velocity=r.qdot[i, order], effort=empty)
                    w.write(c, ns, ts.serialize_cdr(m, JS.__msgtype__))
            if "z" not in drop:
                c = w.add_connection("/policy/extrinsics", JS.__msgtype__, typestore=ts)
                for i in range(len(r.t_z)):
                    h, ns = header(r.t_z[i])
                    m = JS(header=h, name=list(EXTRINSICS_NAMES), position=r.z_hat[i], velocity=empty, effort=empty)
                    w.write(c, ns, ts.serialize_cdr(m, JS.__msgtype__))
            if "pose" not in drop:
                c = w.add_connection("/object/pose", PS.__msgtype__, typestore=ts)
                tp = np.arange(0.0, r.t[-1], 0.1)
                for tt in tp:
                    h, ns = header(tt)
                    y = translation * tt / tp[-1]
                    m = PS(header=h, pose=P(position=Pt(x=0.0, y=y, z=0.1), orientation=Q(x=0.0, y=0.0, z=0.0, w=1.0)))
                    w.write(c, ns, ts.serialize_cdr(m, PS.__msgtype__))
        return path

    return write


@pytest.fixture
def write_bag():
    """The :func:`bag_writer` function."""
    return bag_writer()
