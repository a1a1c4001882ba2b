"""One instruction at a time through `blockmover.load(RUN).predict`, from the main thread or
from a worker thread, at 1 or 2 intra-op threads: why the server predicts on one dedicated
thread at one intra-op thread (issue 14; `serve/app.py`).

    python benchmarks/predict_threads.py RUN

Prints one JSON object, ms per instruction over 150 test instructions; each setting in a fresh
process, since a thread that has run torch keeps its OpenMP team. Not a test.
"""

from __future__ import annotations

import json
import subprocess
import sys
import time
from concurrent.futures import ThreadPoolExecutor

import torch

import blockmover
from blockmover.api import BlockMover
from blockmover.data import load_split

SETTINGS = [("main", 2), ("main", 1), ("worker", 2), ("worker", 1)]


def ms_per_instruction(mover: BlockMover, threads: int) -> float:
    """Mean ms of one `predict` call over 150 test instructions, after 50 warm-up calls."""
    torch.set_num_threads(threads)
    examples = load_split("test")[:50]
    for ex in examples:
        mover.predict(ex.world.tolist(), ex.instruction)
    began = time.perf_counter()
    for _ in range(3):
        for ex in examples:
            mover.predict(ex.world.tolist(), ex.instruction)
    return round(1000 * (time.perf_counter() - began) / (3 * len(examples)), 2)


def main() -> None:
    if len(sys.argv) == 4:  # one setting, in this process
        run, where, threads = sys.argv[1], sys.argv[2], int(sys.argv[3])
        torch.set_num_threads(threads)
        mover = blockmover.load(run)  # loaded on the main thread, as `blockmover serve` does
        if where == "main":
            print(ms_per_instruction(mover, threads))
        else:
            with ThreadPoolExecutor(1) as pool:
                print(pool.submit(ms_per_instruction, mover, threads).result())
        return
    report = {}
    for where, threads in SETTINGS:
        done = subprocess.run(
            [sys.executable, __file__, sys.argv[1], where, str(threads)],
            check=True,
            capture_output=True,
            text=True,
        )
        report[f"{where}_thread_{threads}_threads_ms"] = float(done.stdout.strip().splitlines()[-1])
    print(json.dumps(report, indent=1))


if __name__ == "__main__":
    main()
