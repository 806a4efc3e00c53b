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

Time: the ``time`` timeline, a duration in seconds from the start: the header stamps themselves
when they are sim time (stamps before 2001, :data:`SIM_TIME_MAX_S`: ``sim_node`` starts its clock
at 0, so the timeline reads the same seconds as the bag and the supervisor's lines), else the
stamp minus the first one logged; wall-clock stamps also go on the ``stamp`` timeline as dates.
At the first time logged the 3D view and the heatmap get the scene's initial state (home pose,
the object where the scene puts it, taxels at 0), so that a recording shows the hand, the object
and the taxels from its first frame, before the first message of each topic.

The recording carries its blueprint (:meth:`RerunLogger.blueprint`, sent as the active and the
default one): the 3D view of hand, object and taxels, the taxel heatmap, joint positions,
targets and the policy's action, the time panel on ``time``. :meth:`RerunLogger.close` compacts
the .rrd (``rerun rrd optimize``, :func:`tactile_iht.viz.rrd.compact`): the SDK writes a chunk per
entity about every 200 ms, a few thousand for an episode, which the viewer then loads for
seconds; compacted it is about one chunk per entity.
"""
from __future__ import annotations

from pathlib import Path
from typing import Sequence

import numpy as np

from .. import constants as C
from ..transforms import wxyz_to_xyzw

TIMELINE = "time"
"""Duration timeline, s from the start (see the module docstring)."""
WALL_TIMELINE = "stamp"
"""Timestamp timeline of wall-clock stamps (not used for sim time)."""
SIM_TIME_MAX_S = 1e9
"""Stamps below this (2001-09-09 as a date) are sim time, seconds since the simulation's start."""
TAXEL_MARKER_RADIUS_M = 0.004
OBJECT_ALPHA = 110
"""Opacity (0-255) of the object, so that the taxels under it stay visible."""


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
    compact: compact the .rrd at :meth:`close` (``rerun rrd optimize``).
    """

    def __init__(self, app_id: str = "tactile_iht", rrd_path: str | Path | None = None,
                 connect_url: str | None = None, scene=None, compact: bool = True) -> None:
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
        rr.set_sinks(*sinks, recording=self.rec)
        # Active as well as default: a viewer that has a blueprint of its own for this
        # application id (edited or cached) still opens on this layout.
        rr.send_blueprint(self.blueprint(), make_active=True, make_default=True, recording=self.rec)
        self.rrd_path = rrd_path
        self.compact = compact
        self.compaction = None
        """(chunks before, chunks after) of the .rrd compaction at close; None until then or without one."""
        self._origin: float | None = None
        self._wall = False
        self._log_static_series()
        self.model = self.data = None
        self._taxel_world = None
        self._pad_rot = None
        self._object_start = None
        if scene is not False:
            self._setup_scene(scene)

    # -- static -----------------------------------------------------------------------------------
    @staticmethod
    def blueprint():
        """The layout the recording opens on: the 3D view of hand, object and taxels (a camera
        on the pad) beside the taxel heatmap, joint positions, targets and the policy's action."""
        import rerun.blueprint as rrb
        eye = rrb.EyeControls3D(position=[0.10, -0.19, 0.17], look_target=[-0.01, -0.01, 0.02], eye_up=[0, 0, 1])
        return rrb.Blueprint(
            rrb.Horizontal(
                rrb.Spatial3DView(name="hand, object, taxels", origin="/world", eye_controls=eye),
                rrb.Vertical(
                    rrb.TensorView(name="taxels (sx, sy, sz or bx, by, bz)", origin="/tactile/heatmap",
                                   scalar_mapping=rrb.TensorScalarMapping(mag_filter="nearest", colormap="turbo"),
                                   view_fit="fill"),
                    rrb.TimeSeriesView(name="joint positions (rad)", origin="/joints/position"),
                    rrb.TimeSeriesView(name="joint targets (rad)", origin="/joints/target"),
                    rrb.TimeSeriesView(name="policy action", origin="/policy/action")),
                column_shares=[3, 2]),
            rrb.BlueprintPanel(state="collapsed"), rrb.SelectionPanel(state="collapsed"),
            rrb.TimePanel(state="expanded", timeline=TIMELINE))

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
        # Markers on the pad's surface (pad frame z = 0) above the taxel sites, which lie 14 mm
        # below it, inside the palm, where no view would show them.
        on_pad = C.TAXEL_POS_PAD.copy()
        on_pad[:, 2] = TAXEL_MARKER_RADIUS_M
        self._taxel_world = self.data.xpos[pad] + on_pad @ self._pad_rot.T
        if self.index.obj_body >= 0:
            b = self.index.obj_body
            self._object_start = (self.data.xpos[b].copy(), self.data.xquat[b].copy())
        self._home = np.asarray(C.HOME_POSE, dtype=np.float64)

    def _log_geom(self, ent: str, g: int) -> None:
        import mujoco
        rr, m = self.rr, self.model
        kind, size = m.geom_type[g], m.geom_size[g]
        rgba = (np.clip(m.geom_rgba[g], 0, 1) * 255).astype(np.uint8)
        if m.geom_bodyid[g] == self.index.obj_body:
            rgba[3] = min(rgba[3], OBJECT_ALPHA)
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
        if t is None:
            return
        t = float(t)
        first = self._origin is None
        if first:
            self._wall = t >= SIM_TIME_MAX_S
            self._origin = t if self._wall else 0.0
        self.rr.set_time(TIMELINE, duration=t - self._origin, recording=self.rec)
        if self._wall:
            self.rr.set_time(WALL_TIMELINE, timestamp=t, recording=self.rec)
        if first:
            self._log_initial_state()

    def _log_initial_state(self) -> None:
        """The 3D view's and the heatmap's entities at the first time logged (see the module
        docstring); each topic's first message then replaces its part."""
        if self.model is not None:
            self._pose_bodies(self._home)
            if self._object_start is not None:
                self._log_object(*self._object_start)
        self._log_taxels(np.zeros((C.NUM_TAXELS, 3)), raw=False)

    def _time_columns(self, t: np.ndarray) -> list:
        self._time(float(t[0]))
        cols = [self.rr.TimeColumn(TIMELINE, duration=t - self._origin)]
        if self._wall:
            cols.append(self.rr.TimeColumn(WALL_TIMELINE, timestamp=t))
        return cols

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
        self.rec.send_columns(entity, indexes=self._time_columns(t), columns=self.rr.Scalars.columns(scalars=v))

    def log_tactile(self, t: float, values: np.ndarray, raw: bool = False) -> None:
        """values: (16, 3). Tactile: sx, sy in {-1,0,1}, sz in {0,1}; raw: bx, by, bz in tesla.
        Points at the taxels coloured by sz (or |b|), arrows for the shear (sx, sy) in the pad
        plane, and the heatmap tensor (3, 16): axis x taxel."""
        self._time(t)
        self._log_taxels(np.asarray(values, dtype=np.float64).reshape(C.NUM_TAXELS, 3), raw)

    def _log_taxels(self, v: np.ndarray, raw: bool) -> None:
        rr = self.rr
        if raw:
            mag = np.linalg.norm(v, axis=1)
            heat, vmax, shear = mag, max(float(mag.max()), 1e-9), v[:, :2] / max(float(np.abs(v).max()), 1e-12)
        else:
            heat, vmax, shear = v[:, 2], 1.0, v[:, :2]
        pos = self._taxel_world if self._taxel_world is not None else C.TAXEL_POS_PAD
        rot = self._pad_rot if self._pad_rot is not None else np.eye(3)
        self.rec.log("world/taxels", rr.Points3D(pos, colors=heat_colors(heat, vmax), radii=TAXEL_MARKER_RADIUS_M,
                                                 labels=[str(k) for k in range(C.NUM_TAXELS)], show_labels=False))
        vec = np.column_stack([shear, np.zeros(C.NUM_TAXELS)]) @ rot.T * 0.01
        self.rec.log("world/taxels/shear", rr.Arrows3D(origins=pos, vectors=vec, colors=[255, 160, 0], radii=0.001))
        # Tactile signs on a fixed [-1, 1] scale (a colour means the same in every frame); raw
        # fields on the frame's own range.
        self.rec.log("tactile/heatmap", rr.Tensor(v.T.astype(np.float32), dim_names=["axis", "taxel"],
                                                  value_range=None if raw else (-1.0, 1.0)))

    def log_object_pose(self, t: float, position: Sequence[float], quat_wxyz: Sequence[float]) -> None:
        """Object pose in world: position (3,) m, quaternion (4,) wxyz."""
        self._time(t)
        self._log_object(np.asarray(position, dtype=np.float64), np.asarray(quat_wxyz, dtype=np.float64))

    def _log_object(self, position: np.ndarray, quat_wxyz: np.ndarray) -> None:
        self.rec.log("world/object", self.rr.Transform3D(translation=position, quaternion=wxyz_to_xyzw(quat_wxyz)))

    def log_hand(self, t: float | None, q: np.ndarray) -> None:
        """Pose the hand's bodies from joint positions q (16,) rad (forward kinematics)."""
        if self.model is None:
            return
        self._time(t)
        self._pose_bodies(q)

    def _pose_bodies(self, q: np.ndarray) -> None:
        import mujoco
        self.data.qpos[self.index.qpos_hand] = np.asarray(q, dtype=np.float64)
        mujoco.mj_kinematics(self.model, self.data)
        for b, name in self._bodies:
            if b == self.index.obj_body:
                continue  # the object follows /object/pose
            self.rec.log(f"world/{name}", self.rr.Transform3D(translation=self.data.xpos[b],
                                                              quaternion=wxyz_to_xyzw(self.data.xquat[b])))

    def flush(self) -> None:
        self.rec.flush()

    def close(self) -> None:
        """Flush, end the recording, then compact the .rrd (if rrd_path and compact): its
        chunk counts before and after are in :attr:`compaction`. A compaction that fails leaves
        the file as written (and says so on stderr)."""
        self.rec.flush()
        self.rec.disconnect()
        if self.rrd_path and self.compact:
            from .rrd import compact
            try:
                self.compaction = compact(self.rrd_path)
            except (OSError, RuntimeError, ValueError) as e:
                import sys
                print(f"[viz] {self.rrd_path} left uncompacted: {e}", file=sys.stderr, flush=True)
