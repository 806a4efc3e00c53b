"""Where the wire level's translation gap comes from: the packaged policy closed around one World in
one process, as fast as possible and deterministic (no ROS, no wall clock), with the joint PD
either inside MuJoCo (position mode: what sim_node runs) or as the Allegro driver's control path
(torque mode): the position the driver last received (quantised to the CAN tick, `delay` physics
steps old), its EMA velocity of finite differences (`velocity_alpha`), the target rate limit
(`max_target_rate`), pd.pd_torque, then torque_to_pwm's two clamps and the emulator's
pwm_to_torque. Each ingredient can be switched off to see what it costs. Tactile: World raw mode
through the core Binarizer (binarizer_node's defaults), the policy's ramp as policy_node's.

This is a model of the driver's control path for diagnosis (hw/allegro_hand.py runs it in its
thread); the wire level itself is `sim_graph --wire` (benchmarks/wire_vs_topic.py).

    python benchmarks/wire_gap_probe.py --seeds 0 1 2 [--episode-s 20] [--variants mujoco driver ...]
"""
from __future__ import annotations

import argparse
import json

import numpy as np

VARIANTS = {
    "mujoco": {},
    "driver": dict(delay=1, quantize=True, ema=True, rate_limit=True, clamps=True),
    "driver_no_clamp": dict(delay=1, quantize=True, ema=True, rate_limit=True, clamps=False),
    "driver_unit_clamp_only": dict(delay=1, quantize=True, ema=True, rate_limit=True, clamps="unit"),
    "driver_pwm_table_only": dict(delay=1, quantize=True, ema=True, rate_limit=True, clamps="pwm"),
    "driver_true_velocity": dict(delay=1, quantize=True, ema=False, rate_limit=True, clamps=True),
    "driver_no_delay": dict(delay=0, quantize=True, ema=True, rate_limit=True, clamps=True),
    "driver_delay2": dict(delay=2, quantize=True, ema=True, rate_limit=True, clamps=True),
}


def run(seed: int, episode_s: float, variant: str) -> dict:
    from tactile_iht import constants as C
    from tactile_iht.eval.metrics import translation_metrics
    from tactile_iht.pd import PDGains, pd_torque, pwm_to_torque, torque_to_pwm
    from tactile_iht.policy import PolicyRuntime
    from tactile_iht.sim.world import World, WorldConfig
    from tactile_iht.tactile.binarizer import Binarizer
    from translation_policy.ramp import Ramp, default_checkpoint_path

    v = VARIANTS[variant]
    torque = bool(v)
    world = World(WorldConfig(tactile_mode="raw", seed=seed, actuation="torque" if torque else "position"))
    rt = PolicyRuntime.from_checkpoint(default_checkpoint_path())
    binz = Binarizer()
    gains = PDGains()
    per = C.SUBSTEPS                      # physics steps per control tick (300 / 20)
    q_hist = [world.data.qpos[world.idx.qpos_hand].copy()]
    qd_est = np.zeros(16)
    q_prev = None
    target_applied = q_hist[0].copy()
    cmd = target_applied.copy()
    signs = None
    ramp = None
    t_first = None
    poses = []
    n_steps = int(round((episode_s + 6.0) / world.dt))
    for n in range(n_steps):
        t = n * world.dt
        q_true = world.data.qpos[world.idx.qpos_hand].copy()
        if n % per == 0:                  # the policy's tick on the joint state of this step
            if signs is not None:
                if ramp is None:
                    ramp = Ramp(q_true, rt.initial_pose, t, 2.0, 0.5)
                if not ramp.done(t):
                    cmd = ramp.at(t)
                else:
                    if rt.target is None:
                        rt.reset(q_true, signs)
                        rt.target = cmd.copy()
                        t_first = t
                    cmd = rt.step(q_true, signs).target
            if t_first is not None and t - t_first >= episode_s:
                break
        if torque:
            q_hist.append(q_true)
            q_hist = q_hist[-3:]
            q_meas = q_hist[-1 - v["delay"]]
            if v["quantize"]:
                q_meas = np.rint(q_meas / C.RAD_PER_TICK) * C.RAD_PER_TICK
            if v["ema"]:
                fd = (q_meas - (q_meas if q_prev is None else q_prev)) / world.dt
                qd_est = 0.7 * fd + 0.3 * qd_est
                q_prev = q_meas
                qd = qd_est
            else:
                qd = world.data.qvel[world.idx.dof_hand].copy()
            if v["rate_limit"]:
                step = 3.0 * world.dt
                target_applied = target_applied + np.clip(cmd - target_applied, -step, step)
            else:
                target_applied = cmd
            tau = pd_torque(target_applied, q_meas, qd, gains)
            if v["clamps"] is True:      # both: the normalised limit 0.5, then the per-joint PWM table
                tau = pwm_to_torque(torque_to_pwm(tau, 0.5))
            elif v["clamps"] == "unit":
                tau = pwm_to_torque(torque_to_pwm(tau, 0.5, pwm_limit=np.full(16, 1e9)))
            elif v["clamps"] == "pwm":
                tau = pwm_to_torque(torque_to_pwm(tau, 1e9))
            world.set_torque(tau)
        else:
            world.set_target(cmd)
        tick = world.step()
        if tick.tactile is not None:
            out = binz.update(tick.tactile.field)
            if out is not None:
                signs = np.asarray(out, np.float32)
        if tick.pose is not None and t_first is not None:
            poses.append((tick.pose.t, *tick.pose.pos))
    p = np.asarray(poses)
    m = translation_metrics(p[:, 0], p[:, 1:4]).as_dict()
    return {"seed": seed, "variant": variant, "max_distance_cm": round(100 * m["max_distance_m"], 2),
            "final_distance_cm": round(100 * m["final_distance_m"], 2), "dropped": m["dropped"],
            "time_to_max_s": round(m["time_to_max_s"], 2)}


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--seeds", type=int, nargs="+", default=[0, 1, 2])
    ap.add_argument("--episode-s", type=float, default=20.0)
    ap.add_argument("--variants", nargs="+", default=["mujoco", "driver"], choices=sorted(VARIANTS))
    a = ap.parse_args()
    rows = []
    for variant in a.variants:
        for seed in a.seeds:
            rows.append(run(seed, a.episode_s, variant))
            print(json.dumps(rows[-1]), flush=True)
    for variant in a.variants:
        d = [r["max_distance_cm"] for r in rows if r["variant"] == variant]
        print(f"{variant}: max distance mean {np.mean(d):.2f} cm ({', '.join(f'{x:.2f}' for x in d)})")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
