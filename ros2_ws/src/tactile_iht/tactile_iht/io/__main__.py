"""python -m tactile_iht.io reindex BAG | verify BAG

reindex: make a bag its recorder did not finish (SIGKILL, power loss) readable by every tool:
rebuild each .mcap without a valid summary and footer from its complete records and write
metadata.yaml (tactile_iht.io.reindex). Prints one line. Exit 0: done (or nothing to do);
1: done, but part of a file could not be read (named; the original is kept as <file>.orig);
2: bad input (nothing written).

verify: tactile_iht.io.verify_bag; one line per disagreement. Exit 0: consistent; 1: not; 2: bad input.
"""
from __future__ import annotations

import argparse
import sys

from .reader import BagError, verify_bag
from .reindex import reindex_bag


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(prog="python -m tactile_iht.io", description=__doc__,
                                 formatter_class=argparse.RawDescriptionHelpFormatter)
    sub = ap.add_subparsers(dest="command", required=True)
    sub.add_parser("reindex", help="rebuild summary, indexes and metadata.yaml of an unfinished bag").add_argument("bag")
    sub.add_parser("verify", help="check that a bag's metadata, summary, indexes and records agree").add_argument("bag")
    args = ap.parse_args(argv)
    try:
        if args.command == "reindex":
            result = reindex_bag(args.bag)
            print(f"[reindex] {result.line()}", flush=True)
            return 1 if result.damaged else 0
        problems = verify_bag(args.bag)
        for p in problems:
            print(f"[verify] {args.bag}: {p}", flush=True)
        if not problems:
            print(f"[verify] {args.bag}: consistent", flush=True)
        return 1 if problems else 0
    except (BagError, OSError) as e:
        print(f"[{args.command}] error: {e}", file=sys.stderr, flush=True)
        return 2


if __name__ == "__main__":
    sys.exit(main())
