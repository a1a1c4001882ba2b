"""The import layering (issue 10): each module imports only from its own layer or earlier ones,
and no imports form a cycle. Imports inside functions count: a lazy import is still a
dependency.

To place a new module, add it to LAYERS; a module missing from LAYERS fails the test. Names in
LAYERS whose module does not exist (yet) are ignored.
"""

from __future__ import annotations

import ast
from pathlib import Path

import pytest
import torch

import blockmover

PACKAGE = Path(blockmover.__file__).resolve().parent

ORDER = [
    ["errors", "files", "config", "constants", "download"],  # files: the one file writer
    ["data", "worlds", "grammar", "placement", "spelling"],  # placement: world geometry, numpy only
    ["probes", "augment"],  # the probe files; training-set noise, mirroring, templated sentences
    ["features"],
    ["model"],  # the package and every module in it
    ["losses", "metrics", "optim"],
    ["checkpoint", "warmstart"],  # warmstart: a run that starts from another run's weights
    ["selection", "resume"],  # epoch selection and weight averaging; a run folder's resume point
    ["train"],
    ["predict", "evaluate", "floors", "experiments.floors"],
    ["tables", "paper", "experiments.tables", "experiments.paper"],
    ["viz"],
    # Ray: joining or starting it, the shared-folder check, the lock wait
    ["cluster", "experiments.cluster"],
    # serve: serve.app and serve.schemas too. The harness's commands sit with the API they use.
    ["cli", "api", "serve", "runner", "sweep", "experiments"],
    ["__main__"],  # `python -m blockmover`: runs cli
]
# blockmover.runner, .sweep, .cluster, .tables, .floors and .paper are the old names of the
# experiments modules (each makes itself that module), kept at their modules' layers.
LAYERS = {f"blockmover.{name}": layer for layer, names in enumerate(ORDER) for name in names}


def _module_name(path: Path) -> str:
    parts = path.relative_to(PACKAGE.parent).with_suffix("").parts
    return ".".join(parts[:-1] if parts[-1] == "__init__" else parts)


MODULES = {_module_name(p): p for p in sorted(PACKAGE.rglob("*.py"))}


def layer_of(module: str) -> int | None:
    """The layer of a module: its own entry or its package's (blockmover.model.x -> model)."""
    parts = module.split(".")
    for end in range(len(parts), 1, -1):
        name = ".".join(parts[:end])
        if name in LAYERS:
            return LAYERS[name]
    return None


def imports_of(module: str, top_level_only: bool = False) -> set[str]:
    """The blockmover modules `module` imports (`from blockmover import viz` is blockmover.viz)."""
    path = MODULES[module]
    package = module if path.name == "__init__.py" else module.rpartition(".")[0]
    return imports_in(path.read_text(), package, top_level_only)


def imports_in(source: str, package: str, top_level_only: bool = False) -> set[str]:
    """The blockmover modules imported by `source`, a module of `package`."""
    tree = ast.parse(source)
    nodes = tree.body if top_level_only else ast.walk(tree)
    found = set()
    for node in nodes:
        if isinstance(node, ast.Import):
            found |= {alias.name for alias in node.names}
        elif isinstance(node, ast.ImportFrom):
            base = node.module or ""
            if node.level:  # relative: resolve against the module's package
                parts = package.split(".")
                anchor = parts[: len(parts) - node.level + 1]
                base = ".".join([*anchor, *([base] if base else [])])
            found.add(base)
            found |= {f"{base}.{a.name}" for a in node.names if f"{base}.{a.name}" in MODULES}
    return {name for name in found if name == "blockmover" or name.startswith("blockmover.")}


def test_every_module_has_a_layer():
    missing = [m for m in MODULES if m != "blockmover" and layer_of(m) is None]
    assert not missing, f"add these modules to LAYERS in {__file__}: {missing}"


@pytest.mark.parametrize("module", sorted(m for m in MODULES if m != "blockmover"))
def test_no_module_imports_a_later_layer(module):
    own = layer_of(module)
    upward = {
        name: layer_of(name)
        for name in imports_of(module)
        if name != "blockmover" and (layer_of(name) or 0) > (own or 0)
    }
    assert not upward, f"{module} (layer {own}) imports later layers: {upward}"


def test_the_package_init_imports_nothing_at_import_time():
    """Every module imports `blockmover` first, so its __init__ must stay a leaf (its `load`
    imports the API when called)."""
    assert imports_of("blockmover", top_level_only=True) == set()


def test_no_import_cycle():
    graph = {m: imports_of(m) & set(MODULES) - {"blockmover"} for m in MODULES if m != "blockmover"}
    state: dict[str, str] = {}

    def visit(module: str, path: list[str]) -> None:
        state[module] = "open"
        for name in sorted(graph[module]):
            if state.get(name) == "open":
                cycle = path[path.index(name) :] if name in path else path
                pytest.fail(f"import cycle: {' -> '.join([*cycle, name])}")
            if name not in state:
                visit(name, [*path, name])
        state[module] = "done"

    for module in sorted(graph):
        if module not in state:
            visit(module, [module])


def test_the_checker_sees_lazy_and_relative_imports():
    """What the cycle this issue removed looked like: a lazy import inside a function."""
    lazy = "def build():\n    from blockmover.baselines import build_baseline\n"
    assert imports_in(lazy, "blockmover.model") == {"blockmover.baselines"}
    relative = "from .output import ModelOutput\nfrom .. import train\n"
    assert imports_in(relative, "blockmover.model") == {
        "blockmover.model.output",
        "blockmover",
        "blockmover.train",
    }
    assert layer_of("blockmover.train") > layer_of("blockmover.model.registry")


@pytest.mark.parametrize("kernel_sizes", [[3, 4, 5], [2], [1, 3], [5, 2, 4]])
def test_fused_convolutions_are_the_convolutions(kernel_sizes) -> None:
    """CnnAttention.fuse (prediction's one product) gives every role's h_CNN to float rounding,
    at padding too; training drops it and uses the convolutions again."""
    from blockmover.model.attention import CnnAttention, fuse_for_prediction

    torch.manual_seed(0)
    attention = CnnAttention(hidden_dim=16, block_dim=8, kernel_sizes=kernel_sizes, filters=6)
    attention.eval()
    hidden = torch.randn(3, 7, 16)
    word_mask = torch.arange(7) < torch.tensor([[7], [4], [1]])  # (3, 7)
    hidden = hidden * word_mask[..., None]  # zero at padding, as the encoder gives it
    with torch.no_grad():
        expected = attention.contexts(hidden, word_mask)
        fuse_for_prediction(attention)
        assert attention.fused is not None
        found = attention.contexts(hidden, word_mask)
    torch.testing.assert_close(found, expected, rtol=0, atol=1e-5)
    attention.train()
    assert attention.fused is None
