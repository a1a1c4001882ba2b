"""What keeps a command's start-up short: the modules it leaves unimported, the garbage
collector paused only around the heavy imports, configs read back without OmegaConf."""

from __future__ import annotations

import gc
import json
import subprocess
import sys

import pytest
import torch

from blockmover.cli import app, heavy_imports
from blockmover.config import (
    Config,
    ConfigError,
    _merge,
    _to_object,
    config_from_dict,
    config_to_dict,
    load_config,
    shipped_configs,
)


def _fresh(code: str) -> subprocess.CompletedProcess:
    """`code` in a new interpreter (this one has imported everything already)."""
    return subprocess.run([sys.executable, "-c", code], capture_output=True, text=True)


def test_config_and_cli_modules_leave_omegaconf_and_rich_unimported():
    result = _fresh(
        "import sys, blockmover.config, blockmover.cli\n"
        "late = {'omegaconf', 'yaml', 'rich', 'torch'} & set(sys.modules)\n"
        "assert not late, late"
    )
    assert result.returncode == 0, result.stderr


def test_loading_the_shipped_weights_needs_no_omegaconf():
    result = _fresh(
        "import sys, blockmover\n"
        "model = blockmover.load()\n"
        "model.predict([[0.0, 0.0762, 0.0], [0.3, 0.0762, 0.0]], 'move the left block')\n"
        "assert 'omegaconf' not in sys.modules, 'omegaconf imported'"
    )
    assert result.returncode == 0, result.stderr


def _through_omegaconf(values: dict) -> Config:
    """What config_from_dict returned before it built exact values itself."""
    from omegaconf import OmegaConf

    return _to_object(_merge(OmegaConf.structured(Config), values, "x"), "x")


@pytest.mark.parametrize("name", sorted(shipped_configs()))
def test_a_saved_config_reads_back_as_omegaconf_read_it(name):
    cfg = load_config(name, ["seed=3"])
    values = json.loads(json.dumps(config_to_dict(cfg)))  # as a run folder holds it
    back = config_from_dict(values)
    assert back == cfg == _through_omegaconf(values)
    assert type(back.model.attention) is type(cfg.model.attention)  # a member, not a str


def test_values_that_need_converting_still_go_through_omegaconf():
    values = config_to_dict(load_config("full"))
    values["train"]["lr"] = 1  # an int for a float
    values["seed"] = "7"  # a string of digits for an int
    del values["loss"]  # a missing section takes its defaults
    cfg = config_from_dict(values)
    assert cfg == _through_omegaconf(values)
    assert cfg.train.lr == 1.0 and type(cfg.train.lr) is float and cfg.seed == 7
    assert cfg.loss == Config().loss


@pytest.mark.parametrize(
    ("change", "message"),
    [
        (lambda v: v["train"].update(epochs="many"), "train.epochs"),
        (lambda v: v["train"].update(unknown=1), "unknown"),
        (lambda v: v["model"].update(attention="cnnn"), "use one of cnn, last-hidden, dual"),
        (lambda v: v["model"].update(cnn_kernel_sizes=[]), "model.cnn_kernel_sizes is empty"),
        (lambda v: v["train"].update(epochs=0), "train.epochs cannot be 0"),
        (lambda v: v.update(model=3), "model"),
    ],
)
def test_bad_saved_values_are_refused_as_before(change, message):
    values = config_to_dict(load_config("full"))
    change(values)
    with pytest.raises(ConfigError, match=message):
        config_from_dict(values, where="the file")


def test_heavy_imports_pause_the_collector_then_freeze_and_restore_it():
    assert gc.isenabled()
    gc.unfreeze()
    try:
        with heavy_imports():
            assert not gc.isenabled()
            made = [[]]  # an object alive when the block ends
        assert gc.isenabled()
        assert gc.get_freeze_count() > 0
        # frozen: in the permanent generation, which no collection (nor get_objects) visits
        assert not any(o is made for o in gc.get_objects())
    finally:
        gc.unfreeze()


def test_heavy_imports_leave_a_collector_the_caller_turned_off_off():
    gc.disable()
    try:
        with heavy_imports():
            assert not gc.isenabled()
        assert not gc.isenabled()
    finally:
        gc.enable()
        gc.unfreeze()


def test_heavy_imports_turn_the_collector_back_on_after_a_failed_import():
    with pytest.raises(ImportError), heavy_imports():
        import blockmover_no_such_module  # type: ignore[import-not-found]  # noqa: F401
    assert gc.isenabled()


def test_the_collector_is_on_during_and_after_a_command(tmp_path, monkeypatch):
    """predict imports torch under heavy_imports; the prediction itself runs collected."""
    from typer.testing import CliRunner

    import blockmover.api

    seen = []
    original = blockmover.api.BlockMover.predict_many

    def predict_many(self, *args, **kwargs):
        seen.append(gc.isenabled())
        return original(self, *args, **kwargs)

    monkeypatch.setattr(blockmover.api.BlockMover, "predict_many", predict_many)
    world = tmp_path / "world.json"
    world.write_text(json.dumps([[-0.3, 0.0762, 0.4], [0.25, 0.0762, 0.4]]))
    try:
        result = CliRunner().invoke(
            app, ["predict", "--world", str(world), "--instruction", "move the left block"]
        )
        assert result.exit_code == 0, result.output
        assert json.loads(result.stdout)["source"] in (0, 1)
        assert seen == [True] and gc.isenabled()
    finally:
        gc.unfreeze()


def test_loading_a_run_draws_no_random_numbers_and_loads_every_tensor_exactly():
    """The model is the shape skeleton given real memory and filled by load_state_dict: no
    second build, so no initialisation drawn from torch's global generator."""
    from safetensors.torch import load_file

    from blockmover.checkpoint import BEST
    from blockmover.predict import load_run, shipped_runs

    before = torch.get_rng_state()
    member = load_run(shipped_runs()[0])
    assert torch.equal(torch.get_rng_state(), before)
    stored = load_file(str(shipped_runs()[0] / BEST))
    state = member.model.state_dict()
    assert set(state) == set(stored)
    assert all(torch.equal(state[k], stored[k]) for k in stored)
    assert all(p.device.type == "cpu" and p.requires_grad for p in member.model.parameters())
    assert not member.model.training


def test_a_tensor_the_weights_do_not_hold_gets_a_freshly_built_model(monkeypatch):
    """A non-persistent buffer is not in the state dict: loading would leave it unset, so such
    a model is built (and initialised) as before."""
    import blockmover.predict

    real_build = blockmover.predict.build_model

    def build_with_a_constant(*args, **kwargs):
        model = real_build(*args, **kwargs)
        model.register_buffer("constant", torch.arange(3.0), persistent=False)
        return model

    monkeypatch.setattr(blockmover.predict, "build_model", build_with_a_constant)
    member = blockmover.predict.load_run(blockmover.predict.shipped_runs()[0])
    assert torch.equal(member.model.constant, torch.arange(3.0))
