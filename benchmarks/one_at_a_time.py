"""One instruction at a time through the API, for head-to-head timings of two checkouts.

    PYTHONPATH=SRC python benchmarks/one_at_a_time.py [RUN_DIR] [--passes 3] [--instructions 100]
        [--mirror-average none|every|sides]

`blockmover.load(RUN_DIR).predict(world, instruction)` (no RUN_DIR: the shipped `best`
weights) over the first test instructions, after ten to warm up; prints the best pass's
milliseconds per instruction. One number a process, so that alternating processes of two
codes compare them on the same drifting machine (docs/speed.md). Not a test.
"""

from __future__ import annotations

import argparse

from bench import seconds_one_at_a_time  # the loop bench.py times, one pass

import blockmover
from blockmover.data import load_split


def main(argv: list[str] | None = None) -> float:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("run", nargs="?", default=None, help="a run folder (default: shipped)")
    parser.add_argument("--passes", type=int, default=3)
    parser.add_argument("--instructions", type=int, default=100)
    parser.add_argument(
        "--mirror-average", default=None, help="read each world this way (default: the run's own)"
    )
    args = parser.parse_args(argv)
    mover = blockmover.load(args.run, mirror_average=args.mirror_average)
    examples = load_split("test")[: args.instructions]
    seconds_one_at_a_time(mover, examples[:10], passes=1)  # warm up
    best = min(seconds_one_at_a_time(mover, examples, passes=1) for _ in range(args.passes))
    print(round(1000 * best, 2))
    return best


if __name__ == "__main__":
    main()
