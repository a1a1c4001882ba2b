"""blockmover: source-target inference for spatial block-moving instructions.

Implements Tan & Bansal, "Source-Target Inference Models for Spatial Instruction
Understanding" (AAAI 2018) on the blank-labeled blocks data of Bisk, Yuret & Marcu (NAACL 2016).
"""

__version__ = "0.1.0"


def load(run_dirs=None, device="cpu", readout=None, mirror_average=None):  # noqa: ANN001, ANN201 - typed in api.load
    """A trained run folder (or a list of them: their ensemble) -> `blockmover.api.BlockMover`;
    with none, the weights shipped inside the package (`best`: three runs as one). `readout`:
    `expectation`, `most-probable` or `grid` reads the target that way; None, the run's own.
    `mirror_average`: `none` (each world read once, the faster), `every` or `sides`; None, the
    run's own."""
    from blockmover.api import load as _load

    return _load(run_dirs, device, readout, mirror_average)
