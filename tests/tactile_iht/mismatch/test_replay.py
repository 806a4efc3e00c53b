"""The tool's edited models against models compiled with the same physics: an edit after compile
must also update what MuJoCo derives at compile time (inverse weights, subtree masses), or the
candidate is simulated with the nominal object's contact softness."""
import numpy as np

from tactile_iht.sim.overlay import apply_overlay
from tactile_iht.mismatch.replay import EngineParams, Replayer, tool_model
from tactile_iht.mismatch.synthetic import generate
from tactile_iht.sim.scene import SceneConfig, SceneIndex, build_model

DERIVED = ("body_invweight0", "dof_invweight0", "body_subtreemass")


def _compare(edited, compiled, idx):
    ob = idx.obj_body
    dofs = slice(idx.obj_dof, idx.obj_dof + 6)
    # (rtol 1e-4: the dormant internal mass is split off differently; the stale values were 2x off)
    assert np.isclose(edited.body_mass[ob], compiled.body_mass[ob], rtol=1e-4)
    assert np.allclose(edited.body_invweight0[ob], compiled.body_invweight0[ob], rtol=1e-4)
    assert np.allclose(edited.dof_invweight0[dofs], compiled.dof_invweight0[dofs], rtol=1e-4)
    assert np.isclose(edited.body_subtreemass[0], compiled.body_subtreemass[0], rtol=1e-4)


def test_replay_mass_candidate_equals_a_model_compiled_with_that_mass():
    rec, _ = generate("contact", {}, 3, 1.0)
    cfg = SceneConfig(object=rec.meta["object"])
    rep = Replayer(cfg, rec)
    idx = SceneIndex.of(rep.base)
    nominal = float(rep.base.body_subtreemass[idx.obj_body])   # object + the tool's dormant internal mass
    compiled = tool_model(SceneConfig(object=cfg.object, object_mass=2.0 * float(rep.base.body_mass[idx.obj_body])
                                      + (nominal - float(rep.base.body_mass[idx.obj_body]))))
    edited = rep.model_for(EngineParams(mass_scale=2.0))
    _compare(edited, compiled, idx)
    # and the nominal edit changes nothing derived
    same = rep.model_for(EngineParams())
    for name in DERIVED:
        assert np.allclose(getattr(same, name), getattr(rep.base, name))


def test_overlay_mass_scale_equals_a_model_compiled_with_that_mass():
    base = build_model(SceneConfig(object="cylinder_train"))
    idx = SceneIndex.of(base)
    m = float(base.body_mass[idx.obj_body])
    apply_overlay(base, {"object": {"mass_scale": 2.0}})
    _compare(base, build_model(SceneConfig(object="cylinder_train", object_mass=2.0 * m)), idx)


def test_initial_object_orientation_is_the_average_of_the_first_50_ms():
    """One mocap sample has 0.1 deg of noise, so the replay starts from the average orientation of
    the first 50 ms: rotations about a known one by +-a average to it, sign flips included."""
    from scipy.spatial.transform import Rotation
    rec, _ = generate("contact", {}, 3, 1.0)
    base = Rotation.from_euler("xyz", [0.3, -0.2, 1.1])
    first = np.flatnonzero(rec.t_pose <= rec.t_pose[0] + 0.05)
    assert len(first) >= 8
    rec.obj_quat = rec.obj_quat.copy()
    for i, k in enumerate(first[:8]):
        v = np.zeros(3)
        v[(i // 2) % 3] = (0.01 if i < 6 else 0.02) * (1 if i % 2 == 0 else -1)
        q = (base * Rotation.from_rotvec(v)).as_quat()[[3, 0, 1, 2]]
        rec.obj_quat[k] = -q if i == 1 else q                # the same orientation, other sign
    rec.obj_quat[first[8:]] = base.as_quat()[[3, 0, 1, 2]]
    rep = Replayer(SceneConfig(object=rec.meta["object"]), rec)
    a = 1 + SceneIndex.of(rep.base).obj_qpos
    got = rep.state0[a + 3:a + 7]
    want = base.as_quat()[[3, 0, 1, 2]]
    assert min(np.abs(got - want).max(), np.abs(got + want).max()) < 1e-6


def test_tool_model_takes_the_configs_com_offset_as_the_scene_does():
    """The config's COM goes into the spec (as build_model), and the object is not "simple", so the
    COM candidates can still be edited after compiling."""
    cfg = SceneConfig(object="cylinder_train", com_offset=(0.004, 0.0, 0.002))
    m, scene = tool_model(cfg), build_model(cfg)
    b = SceneIndex.of(m).obj_body
    np.testing.assert_allclose(m.body_ipos[b], scene.body_ipos[b], atol=1e-12)
    assert m.body_simple[b] == 0 and not m.dof_simplenum[m.body_dofadr[b]:m.body_dofadr[b] + 6].any()


def test_the_replay_runs_on_the_joint_states_grid_not_on_their_first_stamp():
    """The generator samples joint states at k/300 s with 0.4 ms jitter; its first stamp (seed 3)
    is 0.59 ms after the physics grid. A replay anchored on that stamp put a third of the commands
    one step early or late: 1.5 mrad RMS on a clean free recording (26x noise, `unexplained`)."""
    from tactile_iht.mismatch.model import Channel, State
    from tactile_iht.mismatch.replay import grid_origin
    dt = 1.0 / 300.0
    rng = np.random.default_rng(1)
    err = []
    for _ in range(100):
        t = np.arange(0.0, 6.0, dt) + rng.normal(0, 4e-4, 1800)
        t = np.sort(t[rng.random(len(t)) > 0.01]) + 7.0        # dropped samples, any clock offset
        g = grid_origin(t, dt)
        assert abs(g - t[0]) <= 0.5 * dt + 1e-12                  # the grid point nearest the first stamp
        err.append((g - 7.0 + 0.5 * dt) % dt - 0.5 * dt)
    # the median of 1800 phases: 1.2533 * 0.4 ms / sqrt(1800) = 11.8 us
    assert np.sqrt(np.mean(np.square(err))) < 15e-6
    assert grid_origin(np.arange(0, 5, dt) + 12.345, dt) == 12.345   # exact stamps: the first one
    rec, _ = generate("free", {}, 3, 6.0, "excite")
    assert rec.t_js[0] > 5e-4
    rep = Replayer(SceneConfig(object="none"), rec)
    ch = Channel(rep)
    r = ch.residual(ch.predict(rep.run([EngineParams()])[0], State()))["q"]
    assert np.sqrt(np.mean(r ** 2)) < 1e-4, np.sqrt(np.mean(r ** 2))   # 4.7e-5 (noise 3e-5 + ticks); was 1.5e-3
