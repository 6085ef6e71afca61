"""Learner speed: one update per network layout, acting, vmapped seeds, the whole loop."""

import argparse
from typing import get_args

from modqn.apps.bench.train_bench import run_train_bench
from modqn.config import Padding

if __name__ == "__main__":
    parser = argparse.ArgumentParser(description=__doc__)
    parser.add_argument("--padding", choices=get_args(Padding), default="VALID")
    parser.add_argument("--border", type=int, default=0, help="zero pixels around the view")
    parser.add_argument("--seeds", type=int, nargs="+", default=[1, 2, 4])
    parser.add_argument("--repeats", type=int, default=20, help="timed updates; the median counts")
    parser.add_argument("--json", action="store_true", help="print one JSON object")
    args = parser.parse_args()
    result = run_train_bench(
        args.padding, args.border, tuple(args.seeds), args.repeats, json=args.json
    )
    if not args.json:
        for name, value in result.items():
            print(f"{name:>32}: {value}")
