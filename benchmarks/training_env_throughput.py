"""Control steps/s of the training environment (random small actions, resets included).

    ROS_AUTOMATIC_DISCOVERY_RANGE=LOCALHOST python benchmarks/training_env_throughput.py --envs 64 --steps 50
"""
import argparse
import os
import time

import numpy as np

os.environ.setdefault("ROS_AUTOMATIC_DISCOVERY_RANGE", "LOCALHOST")

from tactile_iht.envs.config import EnvConfig  # noqa: E402
from tactile_iht.envs.iht_env import IHTEnv  # noqa: E402


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--envs", type=int, nargs="+", default=[64])
    ap.add_argument("--steps", type=int, default=50)
    ap.add_argument("--nthread", type=int, default=2)
    a = ap.parse_args()
    rng = np.random.default_rng(0)
    print(f"load average before: {os.getloadavg()}")
    for n in a.envs:
        for tactile in (False, True):
            for capsules in (True, False):
                env = IHTEnv(EnvConfig(num_envs=n, tactile=tactile, capsules=capsules, nthread=a.nthread))
                env.reset(seed=0)
                t = time.perf_counter()
                for _ in range(a.steps):
                    env.step(rng.uniform(-0.3, 0.3, (n, 16)))
                dt = time.perf_counter() - t
                print(f"N={n:4d} tactile={tactile!s:5} capsules={capsules!s:5}: {n * a.steps / dt:7.0f} control steps/s "
                      f"({15 * n * a.steps / dt:7.0f} physics steps/s)", flush=True)
                env.close()
    print(f"load average after: {os.getloadavg()}")


if __name__ == "__main__":
    main()
