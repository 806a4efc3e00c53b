"""python -m tactile_iht.viz BAG [--rrd out.rrd] [--connect URL] [--serve]

Replays a bag into rerun: to an .rrd file (default BAG.rrd next to the bag), to a running viewer
(--connect rerun+http://127.0.0.1:9876/proxy) or to a new local server (--serve: 127.0.0.1,
web viewer at http://127.0.0.1:9090, kept running until Ctrl-C)."""
from __future__ import annotations

import argparse
import sys
from pathlib import Path

from ..io import BagError
from .logger import RerunLogger
from .replay import log_bag
from .server import start_server, stop_server


def main(argv=None) -> int:
    from ..signals import stop_on_sigint
    stop_on_sigint()
    ap = argparse.ArgumentParser(prog="python -m tactile_iht.viz", description=__doc__,
                                 formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("bag")
    ap.add_argument("--rrd", help="write this .rrd (default: <bag>.rrd unless --connect/--serve)")
    ap.add_argument("--connect", help="stream to this rerun gRPC URL")
    ap.add_argument("--serve", action="store_true", help="start a local server (127.0.0.1) and stream to it")
    ap.add_argument("--memory-limit", default="1GB", help="server memory limit (with --serve)")
    ap.add_argument("--hand-hz", type=float, default=30.0, help="3D hand updates per second of bag time")
    args = ap.parse_args(argv)
    rrd = args.rrd or (None if (args.connect or args.serve) else str(Path(args.bag).with_suffix(".rrd")))
    server = None
    url = args.connect
    if args.serve:
        server, url = start_server(memory_limit=args.memory_limit)
        print(f"[viz] serving on {url}; web viewer http://127.0.0.1:9090", flush=True)
    try:
        logger = RerunLogger(rrd_path=rrd, connect_url=url)
        counts = log_bag(args.bag, logger, hand_hz=args.hand_hz, progress=True)
        logger.close()
        print(f"[viz] logged {counts}" + (f" to {rrd}" if rrd else "") +
              (f" ({logger.compaction[1]} chunks, compacted from {logger.compaction[0]})" if logger.compaction else ""),
              flush=True)
        if server is not None:
            print("[viz] Ctrl-C to stop the server", flush=True)
            server.wait()
    except BagError as e:
        print(f"[viz] {e}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        pass
    finally:
        if server is not None:
            stop_server(server)
    return 0


if __name__ == "__main__":
    sys.exit(main())
