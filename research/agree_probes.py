"""Write the probes of a probe file whose answer the careful reading keeps.

The shipped probe files describe only the clear blocks on the table ("the leftmost block" is
never the top of a stack); the careful grammar describes every clear block, as the issue's
held sets do. Where a stack stands further out than any table block, the two readings name
different blocks. This keeps the probes where both name the same source and reference.

    python research/agree_probes.py src/blockmover/probes.jsonl OUT.jsonl
"""

import sys
from pathlib import Path

import numpy as np

from blockmover.config import SyntheticGrammar
from blockmover.constants import BLOCK_LENGTH
from blockmover.grammar import GRAMMARS, _clear
from blockmover.probes import read_probes, write_probes

DESCRIPTORS = GRAMMARS[SyntheticGrammar.EXTENDED].descriptors


def readings_agree(world: np.ndarray, kind: str) -> bool:
    clear = _clear(world)
    on_table = clear & (world[:, 1] < BLOCK_LENGTH)
    source, _, reference = kind.split("|")
    return all(
        DESCRIPTORS[name][1](world, clear) == DESCRIPTORS[name][1](world, on_table)
        for name in (source, reference)
    )


if __name__ == "__main__":
    probes = read_probes(Path(sys.argv[1]))
    kept = [p for p in probes if readings_agree(np.asarray(p.world), p.kind)]
    write_probes(kept, Path(sys.argv[2]))
    print(f"kept {len(kept)} of {len(probes)} probes in {sys.argv[2]}")
