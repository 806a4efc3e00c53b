"""The vectorized environment: shapes and finiteness, named reward terms against hand values,
termination vs truncation, bad configuration, and that the deployment runtime builds exactly the
training env's observation for a recorded sequence."""
import numpy as np
import pytest

from tactile_iht import constants as C
from tactile_iht.envs.config import EnvConfig, RewardConfig
from tactile_iht.envs.grasps import GraspCache
from tactile_iht.envs.iht_env import PRIV_DIM, IHTEnv
from tactile_iht.envs.rewards import curriculum_scale, parse_reward_override, reward_terms, total_reward
from tactile_iht.policy import PolicyRuntime, make_test_checkpoint


@pytest.mark.parametrize("obj", ["cylinder_train", "cylinder", "hammer", "screwdriver", "bottle"])
def test_reset_and_step_are_finite(obj):
    env = IHTEnv(EnvConfig(num_envs=2, object=obj, tactile=True, n_points=200))
    obs, _ = env.reset(seed=1)
    for _ in range(3):
        obs, r, term, trunc, info = env.step(np.random.default_rng(0).uniform(-1, 1, (2, 16)))
    assert obs["obs"].shape == (2, 99) and obs["priv"].shape == (2, PRIV_DIM)
    assert obs["proprio_hist"].shape == (2, 30, 32) and obs["tactile_hist"].shape == (2, 30, 48)
    assert all(np.all(np.isfinite(v)) for v in obs.values()) and np.all(np.isfinite(r))
    assert set(info["terms"]) == {"r_iht", "r_rotp", "r_goal", "r_drop", "r_pose", "r_work", "r_torque", "r_force",
                                  "r_drop_terminal", "r_overshoot", "r_speed"}
    assert env.action_space.shape == (2, 16)
    assert set(np.unique(obs["tactile_hist"])) <= {-1.0, 0.0, 1.0}
    env.close()


def test_reward_terms_hand_computed():
    cfg = RewardConfig()
    pos = np.array([[0.01, 0.0, 0.03]])
    goal = np.array([[0.05, 0.0, 0.03]])
    axis = np.array([[np.cos(0.1), np.sin(0.1), 0.0]])
    q = np.zeros((1, 16)); q[0, 0] = 0.2
    tau = np.zeros((1, 16)); tau[0, :4] = 0.7; tau[0, 4] = 0.7   # index |sum| = 2.8 -> 1; middle 0.7 -> 0.25
    qd = np.zeros((1, 16)); qd[0, 0] = 2.0
    kin = dict(disp=np.array([0.01]), goal_disp=np.array([0.05]), linvel=np.array([[0.0, 0.0, 0.01]]))
    t = reward_terms(pos, axis, np.array([0.27]), goal, q, np.zeros((1, 16)), qd, tau, np.array([False]), cfg, **kin)
    assert t["r_iht"][0] == pytest.approx(-0.04 ** 2)
    assert t["r_goal"][0] == 0.0
    assert t["r_rotp"][0] == pytest.approx(-(0.27 * np.sin(0.1)) ** 2)
    assert t["r_drop"][0] == 0.0
    assert t["r_pose"][0] == pytest.approx(0.04)
    assert t["r_work"][0] == pytest.approx((0.7 * 2.0) ** 2)
    assert t["r_torque"][0] == pytest.approx(5 * 0.49)
    assert t["r_force"][0] == pytest.approx(-np.var([1.0, 0.25, 0.0, 0.0], ddof=1))
    assert t["r_overshoot"][0] == 0.0 and t["r_speed"][0] == 0.0        # short of the goal, 1 cm/s
    tot = (700 * -0.0016 + 500 * t["r_rotp"][0] - 0.3 * 0.04 - 2.0 * 1.96 - 0.1 * 2.45 + 50 * t["r_force"][0])
    assert total_reward(t, cfg)[0] == pytest.approx(tot)
    near = reward_terms(goal + 0.005, axis, np.array([0.27]), goal, q, q, qd, tau, np.array([True]), cfg, **kin)
    assert near["r_goal"][0] == 1.0 and near["r_drop_terminal"][0] == 1.0
    low = reward_terms(np.array([[0.0, 0.0, -0.03]]), axis, np.array([0.27]), goal, q, q, qd, tau, np.array([False]), cfg,
                       **kin)
    assert low["r_drop"][0] == pytest.approx(-0.02)
    # 1.5 cm past a 5 cm goal, moving at 5 cm/s (3-4-0 triangle): over by 0.015 m, 0.05 - 0.02 m/s too fast
    fast = reward_terms(pos, axis, np.array([0.27]), goal, q, q, qd, tau, np.array([False]), cfg, disp=np.array([0.065]),
                        goal_disp=np.array([0.05]), linvel=np.array([[0.03, 0.04, 0.0]]))
    assert fast["r_overshoot"][0] == pytest.approx(0.015) and fast["r_speed"][0] == pytest.approx(0.03)
    assert cfg.overshoot < 0 and cfg.speed < 0


def test_reward_curriculum_is_the_release_schedule():
    sched = (0.0, -0.3, 1000, 3000)             # init, final, start, end (agent steps)
    assert curriculum_scale(-0.3, 12345) == -0.3
    assert curriculum_scale(sched, 0) == 0.0
    assert curriculum_scale(sched, 1000) == 0.0
    assert curriculum_scale(sched, 2000) == pytest.approx(-0.15)
    assert curriculum_scale(sched, 2099) == pytest.approx(-0.15)        # 5 % steps: 54.95 % -> 50 %
    assert curriculum_scale(sched, 2100) == pytest.approx(-0.165)       # 55 %
    assert curriculum_scale(sched, 10 ** 7) == pytest.approx(-0.3)
    assert parse_reward_override("pose=0") == ("pose", 0.0)
    assert parse_reward_override("pose=0,-0.3,0,2e6") == ("pose", (0.0, -0.3, 0.0, 2e6))
    for bad, msg in [("banana=1", "NAME one of"), ("speed_max=1", "NAME one of"), ("pose=a", "numbers"), ("pose=1,2", "one value or four"),
                     ("pose=0,1,5,5", "end must be")]:
        with pytest.raises(ValueError, match=msg):
            parse_reward_override(bad)


def test_drop_terminates_and_timeout_truncates():
    env = IHTEnv(EnvConfig(num_envs=2, tactile=False, episode_steps=3))
    env.reset(seed=0)
    d = env.sim.datas[0]
    d.qpos[env.sim.idx.obj_qpos + 2] -= 0.2        # env 0's object far below the pad
    _, r, term, trunc, info = env.step(np.zeros((2, 16)))
    assert term.tolist() == [True, False] and not trunc.any()
    assert info["episode"]["dropped"].tolist() == [True]
    assert r[0] < r[1] - 400                        # the one-time drop penalty
    for _ in range(2):
        _, _, term, trunc, info = env.step(np.zeros((2, 16)))
    assert trunc[1] and not term[1] and "final_obs" in info
    env.close()


def test_staggered_start_spreads_the_first_timeouts():
    T = 6
    env = IHTEnv(EnvConfig(num_envs=8, tactile=False, episode_steps=T, stagger_start=True, seed=1))
    env.reset(seed=1)
    t0 = env.t.copy()
    assert len(set(t0.tolist())) > 1 and t0.min() >= 0 and t0.max() < T
    first = np.full(8, -1)
    for k in range(1, T + 1):
        _, _, term, trunc, _ = env.step(np.zeros((8, 16)))
        first[(trunc | term) & (first < 0)] = k
    assert not (first < 0).any()
    # each env times out after the steps it had left; after that, full-length episodes
    assert first.tolist() == (T - t0).tolist()
    assert (env.t == T - first).all()
    env.close()


@pytest.mark.parametrize("kw,msg", [({"object": "banana"}, "unknown object"), ({"modality": "rgb"}, "modality"),
                                    ({"tilt_deg": 60.0}, "tilt_deg"), ({"num_envs": 0}, "num_envs")])
def test_bad_config(kw, msg):
    with pytest.raises(ValueError, match=msg):
        IHTEnv(EnvConfig(**kw))


def test_bad_action_shape():
    env = IHTEnv(EnvConfig(num_envs=2, tactile=False))
    env.reset()
    with pytest.raises(ValueError, match="action must have shape"):
        env.step(np.zeros((3, 16)))
    env.close()


def test_shipped_grasp_caches_load():
    for obj in ("cylinder_train", "cylinder", "hammer", "screwdriver", "bottle"):
        c = GraspCache.load(obj)
        assert c.hand_q.shape[-1] == 16 and c.hand_q.shape[1] >= 8 and np.all(np.isfinite(c.hand_q))
        assert np.all(c.hand_q >= C.JOINT_LOWER - 0.05) and np.all(c.hand_q <= C.JOINT_UPPER + 0.05)
    shapes = GraspCache.load("cylinder_train").shapes
    assert shapes.shape == (30, 2) and GraspCache.load("cylinder_train").hand_q.shape[1] >= 96
    # the paper's in-domain test cylinder (6.5 x 22.2 cm) is a training shape: radius 3.25 / 2.944 cm,
    # length 22.2 / 27 cm, within the +-0.025 jitter of a grid point
    test = np.array([0.0325 / 0.02944, 0.222 / 0.27])
    assert np.abs(shapes - test).max(axis=1).min() <= 0.025


def test_goals_are_displacements_on_the_pad():
    """Goals: U(3, 10) cm from the start along pad x, capped so the COM ends within goal_max_x;
    the actor sees (d, 0, 0); the privileged COM displacement starts at 0."""
    cfg = EnvConfig(num_envs=48, tactile=False, seed=5)
    env = IHTEnv(cfg)
    obs, _ = env.reset(seed=5)
    d = env.goal_disp
    assert np.all(d >= cfg.goal_range[0] - 1e-12) and np.all(d <= cfg.goal_range[1] + 1e-12)
    room = cfg.goal_max_x - env.start_com[:, 0]
    assert np.all(d <= np.maximum(room, cfg.goal_range[0]) + 1e-12)
    assert np.allclose(obs["obs"][:, -3], d, atol=1e-6) and np.allclose(obs["obs"][:, -2:], 0.0)
    pos = env._pad_frame()[0]
    assert np.allclose(env.goal - pos, np.stack([d, 0 * d, 0 * d], 1), atol=1e-9)
    assert np.allclose(obs["priv"][:, -3:], 0.0, atol=1e-6)
    env.close()


def test_privileged_com_is_the_true_com_of_a_test_object():
    """The hammer's COM is 9.5 cm from its origin toward the head (handle 84 g at -3.5 cm, head 200 g at
    +15 cm along its axis): the privileged COM and position carry it."""
    env = IHTEnv(EnvConfig(num_envs=2, object="hammer", tactile=False, seed=0))
    obs, _ = env.reset(seed=0)
    z = (0.084 * -0.035 + 0.200 * 0.15) / 0.284
    assert env.com[0, 2] == pytest.approx(z, abs=1e-6) and env.mass[0] == pytest.approx(0.284)
    pos, rot, _, _ = env._pad_frame()
    com = pos + np.einsum("nij,nj->ni", rot, env.com)
    assert np.allclose(obs["priv"][:, :3], com, atol=1e-6)
    assert np.linalg.norm(com[0] - pos[0]) == pytest.approx(np.linalg.norm(env.com[0]), abs=1e-6)
    env.close()


def test_runtime_observation_equals_training_env(tmp_path):
    """Drive the env with the deployment runtime on the env's own (noisy) readings: at every step
    the runtime's observation, histories, targets and actions equal the env's."""
    rt = PolicyRuntime.from_checkpoint(make_test_checkpoint(tmp_path / "s.pt", modality="u3_axis"))
    env = IHTEnv(EnvConfig(num_envs=1, tactile=True, modality="u3_axis", n_points=300, seed=3))
    obs, _ = env.reset(seed=3)
    rt.set_goal(env.goal_obs([0])[0])
    rt.reset(env.q_obs[0], env.tactile[0], target=env.target[0])
    for t in range(12):
        if t:
            rt.observe(env.q_obs[0], env.tactile[0])
        assert np.allclose(rt.builder.actor_obs(), obs["obs"], atol=1e-6)
        assert np.allclose(rt.builder.proprio_history(), obs["proprio_hist"], atol=1e-6)
        assert np.array_equal(rt.builder.tactile_history(), obs["tactile_hist"])
        res = rt.act()
        obs, _, term, trunc, _ = env.step(C.can_to_policy(res.action)[None])
        assert not (term.any() or trunc.any())
        assert np.allclose(env.target[0], res.target)
    env.close()
