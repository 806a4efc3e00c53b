"""Rerun logging of the system: joint positions and targets (one entity each, 16 named series
per entity), the 16 palm taxels as a heatmap at their 3D positions (with shear arrows), the hand
and object in 3D from the MuJoCo scene's geometry (tactile_iht.sim.scene.build_model) posed by
forward kinematics, and the policy's actions and extrinsics.

Entities::

    joints/position, joints/velocity, joints/target      Scalars x16 (rad, rad/s)
    policy/action, policy/extrinsics                     Scalars x16 / x8
    world/<body>/<geom>                                  static shapes; world/<body> posed per frame
    world/object                                         object pose (/object/pose, world frame)
    world/taxels                                         Points3D coloured by the signal
    world/taxels/shear                                   Arrows3D (sx, sy in the pad plane)
    tactile/heatmap                                      Tensor (16, 3)

Time: the ``stamp`` timeline (header stamps, seconds since the epoch).
"""
from __future__ import annotations

from pathlib import Path
from typing import Sequence

import numpy as np

from .. import constants as C
from ..transforms import wxyz_to_xyzw

TIMELINE = "stamp"


def heat_colors(v: np.ndarray, vmax: float) -> np.ndarray:
    """Blue (negative) - white (0) - red (positive) colours, (N,) -> (N, 3) uint8."""
    x = np.clip(np.asarray(v, dtype=np.float64) / max(vmax, 1e-12), -1.0, 1.0)
    r = np.where(x > 0, 1.0, 1.0 + x)
    b = np.where(x < 0, 1.0, 1.0 - x)
    g = 1.0 - np.abs(x)
    return (255 * np.column_stack([r, g, b])).astype(np.uint8)


class RerunLogger:
    """One rerun recording with the system's entities.

    rrd_path: write an .rrd file. connect_url: also stream to a viewer/server
    (e.g. ``rerun+http://127.0.0.1:9876/proxy``, see :func:`tactile_iht.viz.server.start_server`).
    scene: a SceneConfig for the 3D hand and object (None = the default scene; False = no 3D).
    """

    def __init__(self, app_id: str = "tactile_iht", rrd_path: str | Path | None = None,
                 connect_url: str | None = None, scene=None) -> None:
        import rerun as rr
        self.rr = rr
        self.rec = rr.RecordingStream(app_id)
        sinks = []
        if rrd_path:
            Path(rrd_path).parent.mkdir(parents=True, exist_ok=True)
            sinks.append(rr.FileSink(str(rrd_path)))
        if connect_url:
            sinks.append(rr.GrpcSink(connect_url))
        if not sinks:
            raise ValueError("RerunLogger needs rrd_path and/or connect_url (where the data goes)")
        rr.set_sinks(*sinks, default_blueprint=self._blueprint(), recording=self.rec)
        self.rrd_path = rrd_path
        self._log_static_series()
        self.model = self.data = None
        self._taxel_world = None
        self._pad_rot = None
        if scene is not False:
            self._setup_scene(scene)

    # -- static -----------------------------------------------------------------------------------
    @staticmethod
    def _blueprint():
        import rerun.blueprint as rrb
        return rrb.Blueprint(rrb.Horizontal(
            rrb.Spatial3DView(name="hand, object, taxels", origin="/world"),
            rrb.Vertical(rrb.TimeSeriesView(name="joint positions (rad)", origin="/joints/position"),
                         rrb.TimeSeriesView(name="joint targets (rad)", origin="/joints/target"),
                         rrb.TimeSeriesView(name="policy action", origin="/policy/action"),
                         rrb.TensorView(name="taxels x axes", origin="/tactile/heatmap")),
            column_shares=[3, 2]))

    def _log_static_series(self) -> None:
        rr = self.rr
        for ent in ("joints/position", "joints/velocity", "joints/target", "policy/action"):
            self.rec.log(ent, rr.SeriesLines(names=list(C.JOINT_NAMES)), static=True)
        self.rec.log("policy/extrinsics", rr.SeriesLines(names=list(C.EXTRINSICS_NAMES)), static=True)
        self.rec.log("world", rr.ViewCoordinates.RIGHT_HAND_Z_UP, static=True)

    def _setup_scene(self, scene) -> None:
        import mujoco
        from ..sim.scene import SceneConfig, SceneIndex, build_model
        cfg = scene if scene is not None else SceneConfig()
        self.model = build_model(cfg)
        self.data = mujoco.MjData(self.model)
        self.index = SceneIndex.of(self.model)
        m = self.model
        mujoco.mj_kinematics(m, self.data)
        self._bodies = []
        for b in range(1, m.nbody):
            geoms = np.flatnonzero(m.geom_bodyid == b)
            if len(geoms) == 0:
                continue
            name = m.body(b).name or f"body_{b}"
            self._bodies.append((b, name))
            for g in geoms:
                self._log_geom(f"world/{name}/{m.geom(g).name or f'geom_{g}'}", g)
        pad = self.index.pad_body
        self._pad_rot = self.data.xmat[pad].reshape(3, 3).copy()
        self._taxel_world = self.data.site_xpos[self.index.taxel_sites].copy()
        self.log_hand(None, C.HOME_POSE)

    def _log_geom(self, ent: str, g: int) -> None:
        import mujoco
        rr, m = self.rr, self.model
        kind, size = m.geom_type[g], m.geom_size[g]
        rgba = (np.clip(m.geom_rgba[g], 0, 1) * 255).astype(np.uint8)
        self.rec.log(ent, rr.Transform3D(translation=m.geom_pos[g], quaternion=wxyz_to_xyzw(m.geom_quat[g])),
                     static=True)
        T = mujoco.mjtGeom
        if kind == T.mjGEOM_BOX:
            shape = rr.Boxes3D(half_sizes=[size], colors=[rgba], fill_mode="solid")
        elif kind == T.mjGEOM_CAPSULE:
            shape = rr.Capsules3D(lengths=[2 * size[1]], radii=[size[0]], translations=[[0, 0, -size[1]]], colors=[rgba])
        elif kind == T.mjGEOM_CYLINDER:
            shape = rr.Cylinders3D(lengths=[2 * size[1]], radii=[size[0]], colors=[rgba], fill_mode="solid")
        elif kind == T.mjGEOM_SPHERE:
            shape = rr.Ellipsoids3D(half_sizes=[[size[0]] * 3], colors=[rgba], fill_mode="solid")
        elif kind == T.mjGEOM_ELLIPSOID:
            shape = rr.Ellipsoids3D(half_sizes=[size], colors=[rgba], fill_mode="solid")
        else:  # planes, meshes: not drawn (the floor would hide the hand from below)
            return
        self.rec.log(ent, shape, static=True)

    # -- per message ------------------------------------------------------------------------------
    def _time(self, t: float | None) -> None:
        if t is not None:
            self.rr.set_time(TIMELINE, timestamp=float(t), recording=self.rec)

    def log_joint_state(self, t: float, position: np.ndarray, velocity: np.ndarray | None = None) -> None:
        """position, velocity: (16,) rad, rad/s, CAN order."""
        self._time(t)
        self.rec.log("joints/position", self.rr.Scalars(np.asarray(position, dtype=np.float64)))
        if velocity is not None and np.all(np.isfinite(velocity)):
            self.rec.log("joints/velocity", self.rr.Scalars(np.asarray(velocity, dtype=np.float64)))

    def log_joint_target(self, t: float, target: np.ndarray) -> None:
        """target: (16,) rad, CAN order (/allegro/joint_cmd)."""
        self._time(t)
        self.rec.log("joints/target", self.rr.Scalars(np.asarray(target, dtype=np.float64)))

    def log_action(self, t: float, action: np.ndarray) -> None:
        """action: (16,) in [-1, 1], CAN order (/policy/action)."""
        self._time(t)
        self.rec.log("policy/action", self.rr.Scalars(np.asarray(action, dtype=np.float64)))

    def log_extrinsics(self, t: float, z: np.ndarray) -> None:
        """z: (8,) the policy's extrinsics estimate (/policy/extrinsics)."""
        self._time(t)
        self.rec.log("policy/extrinsics", self.rr.Scalars(np.asarray(z, dtype=np.float64)))

    def log_series(self, entity: str, t: np.ndarray, values: np.ndarray) -> None:
        """A whole (N, K) scalar series at times t (N,) s in one call (bag replay)."""
        t = np.asarray(t, dtype=np.float64)
        v = np.asarray(values, dtype=np.float64)
        if len(t) == 0:
            return
        self.rec.send_columns(entity, indexes=[self.rr.TimeColumn(TIMELINE, timestamp=t)],
                              columns=self.rr.Scalars.columns(scalars=v))

    def log_tactile(self, t: float, values: np.ndarray, raw: bool = False) -> None:
        """values: (16, 3). Tactile: sx, sy in {-1,0,1}, sz in {0,1}; raw: bx, by, bz in tesla.
        Points at the taxels coloured by sz (or |b|), arrows for the shear (sx, sy) in the pad plane."""
        rr = self.rr
        v = np.asarray(values, dtype=np.float64).reshape(C.NUM_TAXELS, 3)
        self._time(t)
        if raw:
            mag = np.linalg.norm(v, axis=1)
            heat, vmax, shear = mag, max(float(mag.max()), 1e-9), v[:, :2] / max(float(np.abs(v).max()), 1e-12)
        else:
            heat, vmax, shear = v[:, 2], 1.0, v[:, :2]
        pos = self._taxel_world if self._taxel_world is not None else C.TAXEL_POS_PAD
        rot = self._pad_rot if self._pad_rot is not None else np.eye(3)
        self.rec.log("world/taxels", rr.Points3D(pos, colors=heat_colors(heat, vmax), radii=0.004,
                                                 labels=[str(k) for k in range(C.NUM_TAXELS)], show_labels=False))
        vec = np.column_stack([shear, np.zeros(C.NUM_TAXELS)]) @ rot.T * 0.01
        self.rec.log("world/taxels/shear", rr.Arrows3D(origins=pos, vectors=vec, colors=[255, 160, 0], radii=0.001))
        self.rec.log("tactile/heatmap", rr.Tensor(v.astype(np.float32), dim_names=["taxel", "axis"]))

    def log_object_pose(self, t: float, position: Sequence[float], quat_wxyz: Sequence[float]) -> None:
        """Object pose in world: position (3,) m, quaternion (4,) wxyz."""
        self._time(t)
        self.rec.log("world/object", self.rr.Transform3D(translation=np.asarray(position, dtype=np.float64),
                                                         quaternion=wxyz_to_xyzw(np.asarray(quat_wxyz, dtype=np.float64))))

    def log_hand(self, t: float | None, q: np.ndarray) -> None:
        """Pose the hand's bodies from joint positions q (16,) rad (forward kinematics)."""
        if self.model is None:
            return
        import mujoco
        self.data.qpos[self.index.qpos_hand] = np.asarray(q, dtype=np.float64)
        mujoco.mj_kinematics(self.model, self.data)
        self._time(t)
        for b, name in self._bodies:
            if b == self.index.obj_body:
                continue  # the object follows /object/pose
            self.rec.log(f"world/{name}", self.rr.Transform3D(translation=self.data.xpos[b],
                                                              quaternion=wxyz_to_xyzw(self.data.xquat[b])))
        if self.index.obj_body >= 0 and t is None:
            b = self.index.obj_body
            self.rec.log("world/object", self.rr.Transform3D(translation=self.data.xpos[b],
                                                             quaternion=wxyz_to_xyzw(self.data.xquat[b])))

    def flush(self) -> None:
        self.rec.flush()

    def close(self) -> None:
        self.rec.flush()
        self.rec.disconnect()
