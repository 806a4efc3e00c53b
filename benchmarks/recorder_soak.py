"""Recorder soak: recorder_node records benchmarks/recorder_publisher.py (every contract topic at
its deployed rate: 300 + 78 + 78 + 240 + 3 x 20 + 100 (/clock) + 1 Hz) for --seconds (default
10 minutes); then counts dropped messages per topic (published minus distinct stamps in the bag),
and reports the recorder's CPU (% of one core) and resident memory sampled every second.

    python benchmarks/recorder_soak.py --seconds 120 --json out.json
"""
from __future__ import annotations

import argparse
import json
import os
import signal
import subprocess
import sys
import tempfile
import time
from pathlib import Path

os.environ.setdefault("ROS_AUTOMATIC_DISCOVERY_RANGE", "LOCALHOST")
# A private DDS domain: another graph on this machine must not feed (or drain) the soak.
os.environ.setdefault("ROS_DOMAIN_ID", str(100 + os.getpid() % 100))

import numpy as np  # noqa: E402
import psutil  # noqa: E402

HERE = Path(__file__).resolve().parent


def recorder_executable() -> str:
    from ament_index_python.packages import get_package_prefix
    return os.path.join(get_package_prefix("iht_bringup"), "lib", "iht_bringup", "recorder_node")


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--seconds", type=float, default=600.0, help="publishing time, s (default 600)")
    ap.add_argument("--dir", default="", help="work directory (default: a new temporary one)")
    ap.add_argument("--json", default="", help="also write the results here")
    ap.add_argument("--keep", action="store_true", help="keep the bag")
    args = ap.parse_args(argv)
    work = Path(args.dir or tempfile.mkdtemp(prefix="recorder_soak_"))
    work.mkdir(parents=True, exist_ok=True)
    bag = work / "soak_bag"
    env = dict(os.environ, ROS_AUTOMATIC_DISCOVERY_RANGE="LOCALHOST")
    rec = subprocess.Popen([recorder_executable(), "--ros-args", "-p", f"output:={bag}"], env=env, cwd=work,
                           stdout=open(work / "recorder.log", "w"), stderr=subprocess.STDOUT)
    pub = subprocess.Popen([sys.executable, str(HERE / "recorder_publisher.py"), "--seconds", str(args.seconds),
                            "--counts", str(work / "counts.json")], env=env, cwd=work,
                           stdout=open(work / "publisher.log", "w"), stderr=subprocess.STDOUT)
    proc = psutil.Process(rec.pid)
    cpu, rss = [], []
    proc.cpu_percent(None)
    pub_proc = psutil.Process(pub.pid)
    pub_proc.cpu_percent(None)
    pub_cpu = []
    t_start = time.monotonic()
    try:
        while pub.poll() is None:
            time.sleep(1.0)
            try:
                cpu.append(proc.cpu_percent(None))
                rss.append(proc.memory_info().rss)
                pub_cpu.append(pub_proc.cpu_percent(None))
            except psutil.NoSuchProcess:
                break
            if rec.poll() is not None:
                print("recorder exited early; see", work / "recorder.log")
                pub.kill()
                return 1
        time.sleep(1.5)
        t_close = time.monotonic()
        rec.send_signal(signal.SIGINT)
        rec.wait(timeout=60)
        close_s = time.monotonic() - t_close
    finally:
        for p in (pub, rec):
            if p.poll() is None:
                p.kill()
    wall = time.monotonic() - t_start
    published = json.loads((work / "counts.json").read_text())
    from tactile_iht.io import read_bag
    t_read = time.monotonic()
    b = read_bag(bag)
    read_s = time.monotonic() - t_read
    drops = {t: int(n - len(np.unique(b[t].stamp_ns))) if t in b else int(n) for t, n in published["counts"].items()}
    extra = {t: int(len(b[t]) - n) for t, n in published["counts"].items() if t in b and len(b[t]) > n}
    size = sum(f.stat().st_size for f in bag.iterdir())
    cpu_a = np.asarray(cpu[2:] or cpu)  # the first samples include start-up
    res = {
        "seconds": args.seconds, "wall_s": round(wall, 1), "published": published["counts"],
        "total_published": sum(published["counts"].values()), "dropped": drops, "total_dropped": sum(drops.values()),
        "extra_recorded": extra, "ros_domain_id": os.environ["ROS_DOMAIN_ID"],
        "publisher_max_late_s": round(published["max_late_s"], 4),
        "recorder_cpu_percent_mean": round(float(cpu_a.mean()), 1),
        "recorder_cpu_percent_p95": round(float(np.percentile(cpu_a, 95)), 1),
        "recorder_rss_mb_start": round(rss[0] / 2**20, 1), "recorder_rss_mb_max": round(max(rss) / 2**20, 1),
        "recorder_rss_mb_end": round(rss[-1] / 2**20, 1),
        "publisher_cpu_percent_mean": round(float(np.mean(pub_cpu[2:] or pub_cpu)), 1),
        "close_s": round(close_s, 2), "bag_mb": round(size / 2**20, 1), "read_back_s": round(read_s, 1),
        "partial": b.partial, "load_avg": os.getloadavg(), "cpus": os.cpu_count(),
    }
    print(json.dumps(res, indent=2))
    if args.json:
        Path(args.json).write_text(json.dumps(res, indent=2))
    if not args.keep:
        import shutil
        shutil.rmtree(bag, ignore_errors=True)
    return 0 if res["total_dropped"] == 0 else 1


if __name__ == "__main__":
    sys.exit(main())
