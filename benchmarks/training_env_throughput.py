"""Control steps/s of the training environment (random small actions, resets included).

    ROS_AUTOMATIC_DISCOVERY_RANGE=LOCALHOST python benchmarks/training_env_throughput.py --envs 64 --steps 50
    # the MuJoCo Warp backend (a GPU machine; on the CPU it runs, slowly):
    python benchmarks/training_env_throughput.py --backend warp --warp-device cuda:0 --envs 1024 4096 --capsules-only

Each configuration is warmed up (Warp compiles its kernels on first use) before it is timed, and
the physics' share of the time is reported beside the end-to-end rate.
"""
import argparse
import os
import time

import numpy as np

os.environ.setdefault("ROS_AUTOMATIC_DISCOVERY_RANGE", "LOCALHOST")

from tactile_iht.envs.config import EnvConfig, add_backend_args  # noqa: E402
from tactile_iht.envs.iht_env import IHTEnv  # noqa: E402


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--envs", type=int, nargs="+", default=[64])
    ap.add_argument("--steps", type=int, default=50)
    ap.add_argument("--warmup", type=int, default=3, help="untimed control steps first")
    ap.add_argument("--nthread", type=int, default=2)
    ap.add_argument("--capsules-only", action="store_true", help="skip the true-cylinder contacts")
    add_backend_args(ap)
    a = ap.parse_args()
    rng = np.random.default_rng(0)
    print(f"backend {a.backend}; load average before: {os.getloadavg()}")
    for n in a.envs:
        for tactile in (False, True):
            for capsules in (True,) if a.capsules_only else (True, False):
                env = IHTEnv(EnvConfig(num_envs=n, tactile=tactile, capsules=capsules, nthread=a.nthread,
                                       backend=a.backend, warp_device=a.warp_device))
                env.reset(seed=0)
                for _ in range(a.warmup):
                    env.step(rng.uniform(-0.3, 0.3, (n, 16)))
                physics, step = [0.0], env.sim.step

                def timed(*args, **kw):
                    t0 = time.perf_counter()
                    step(*args, **kw)
                    physics[0] += time.perf_counter() - t0
                env.sim.step = timed
                t = time.perf_counter()
                for _ in range(a.steps):
                    env.step(rng.uniform(-0.3, 0.3, (n, 16)))
                dt = time.perf_counter() - t
                print(f"N={n:5d} tactile={tactile!s:5} capsules={capsules!s:5}: {n * a.steps / dt:8.0f} control steps/s "
                      f"({15 * n * a.steps / dt:9.0f} physics steps/s; physics and skin {100 * physics[0] / dt:3.0f} %)",
                      flush=True)
                env.close()
    print(f"load average after: {os.getloadavg()}")


if __name__ == "__main__":
    main()
