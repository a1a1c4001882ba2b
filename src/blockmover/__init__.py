"""blockmover: source-target inference for spatial block-moving instructions.

Implements Tan & Bansal, "Source-Target Inference Models for Spatial Instruction
Understanding" (AAAI 2018) on the blank-labeled blocks data of Bisk, Yuret & Marcu (NAACL 2016).
"""

__version__ = "0.1.0"
