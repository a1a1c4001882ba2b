"""Every registered variant, from the registries themselves (timm's habit).

Adding `configs/x.yaml` adds `x` to the shape, padding and gradient tests; adding a member to a
choice enum without its registry entry fails `test_every_choice_has_its_registry_entry`.
"""

from __future__ import annotations

import pytest
import torch
from toys import forward, tiny_config, toy_batch

from blockmover.config import (
    CHOICES,
    AdamKernel,
    Attention,
    ClipScope,
    ConfigError,
    Features,
    LabelSpelling,
    LastHiddenContext,
    LrSchedule,
    ModelKind,
    PartSelection,
    Precision,
    Selection,
    SourceLoss,
    SyntheticGrammar,
    TargetDistance,
    TargetLoss,
    TargetReadout,
    config_from_dict,
    config_to_dict,
    load_config,
    shipped_configs,
)
from blockmover.constants import BLOCK_LENGTH
from blockmover.data import collate
from blockmover.features import FEATURE_SETS, gold_references
from blockmover.losses import SOURCE_LOSSES, TARGET_DISTANCES, Criterion, Stage
from blockmover.model import MODELS, build_model
from blockmover.model.attention import ATTENTION, LAST_HIDDEN_CONTEXTS
from blockmover.model.output import LOSS_READOUTS, TARGET_READOUTS
from blockmover.optim import ADAM_KERNELS, LR_SCHEDULES
from blockmover.probes import GRAMMARS
from blockmover.spelling import SPELLINGS
from blockmover.train import CLIP_SCOPES, PART_SELECTION, PRECISIONS, SELECTION

CONFIGS = sorted(shipped_configs())


def test_every_choice_has_its_registry_entry():
    registries = {
        ModelKind: MODELS,
        Attention: ATTENTION,
        Features: FEATURE_SETS,
        TargetLoss: LOSS_READOUTS,
        SourceLoss: SOURCE_LOSSES,
        Selection: SELECTION,
        LastHiddenContext: LAST_HIDDEN_CONTEXTS,
        ClipScope: CLIP_SCOPES,
        PartSelection: PART_SELECTION,
        Precision: PRECISIONS,
        AdamKernel: ADAM_KERNELS,
        LrSchedule: LR_SCHEDULES,
        SyntheticGrammar: GRAMMARS,
        LabelSpelling: SPELLINGS,
        TargetDistance: TARGET_DISTANCES,
    }
    for kind, registry in registries.items():
        assert set(registry) == set(kind), kind.__name__
    # `auto` is no read-out of its own: it names each loss's (LOSS_READOUTS).
    assert set(TARGET_READOUTS) | {TargetReadout.AUTO} == set(TargetReadout)


@pytest.mark.parametrize("key", sorted(CHOICES))
def test_a_typo_in_any_choice_is_refused_when_the_config_loads(key):
    with pytest.raises(ConfigError) as caught:
        load_config("full", [f"{key}=bogus"])
    message = str(caught.value)
    assert key in message and "bogus" in message
    assert all(name in message for name in CHOICES[key].names())  # the valid names


def test_choices_load_from_their_strings_and_save_as_strings():
    cfg = load_config("last-hidden", ["loss.target=sampling", "train.global_noise_on=none"])
    assert cfg.model.attention is Attention.LAST_HIDDEN and cfg.loss.target is TargetLoss.SAMPLING
    saved = config_to_dict(cfg)
    assert saved["model"]["attention"] == "last-hidden" and type(saved["model"]["attention"]) is str
    assert config_from_dict(saved) == cfg  # a run folder's config.json loads back
    with pytest.raises(ConfigError, match="model.kind"):
        config_from_dict({**saved, "model": {**saved["model"], "kind": "bisk-cnn"}})


@pytest.mark.parametrize("name", CONFIGS)
def test_shapes(name):
    cfg = tiny_config(name)
    vocab, batch = toy_batch(size=3, blocks=6)
    model = build_model(cfg.model, len(vocab))
    out = forward(model, batch)
    assert out.source_logits.shape == out.reference_logits.shape == (3, 6)
    assert out.offset_mean.shape == out.expected_target.shape == out.block_positions[:, 0].shape
    assert out.offset_sentence.shape == (3, model.sentence_dim)
    torch.testing.assert_close(out.reference_probs.sum(-1), torch.ones(3))
    torch.testing.assert_close(out.source_probs.sum(-1), torch.ones(3))


@pytest.mark.parametrize("name", CONFIGS)
def test_padding_invariance(name):
    """Extra padded words and padded blocks change nothing."""
    cfg = tiny_config(name)
    vocab, batch = toy_batch(size=3, blocks=5)
    model = build_model(cfg.model, len(vocab)).eval()
    out = forward(model, batch)
    worlds = [w[:5].numpy() for w in batch.world]
    ids = [row[:n].tolist() for row, n in zip(batch.words, batch.lengths, strict=True)]
    longer = list(range(2, 2 + batch.words.shape[1] + 7))  # a longer 4th row pads the rest
    padded = collate([*worlds, torch.rand(9, 3).numpy()], [*ids, longer])  # and more blocks
    out_padded = forward(model, padded)
    close = {"atol": 1e-5, "rtol": 1e-5}
    torch.testing.assert_close(out_padded.source_probs[:3, :5], out.source_probs, **close)
    torch.testing.assert_close(out_padded.reference_probs[:3, :5], out.reference_probs, **close)
    torch.testing.assert_close(out_padded.expected_target[:3], out.expected_target, **close)
    if out.source_position is not None:
        torch.testing.assert_close(out_padded.source_position[:3], out.source_position, **close)
    assert (out_padded.source_probs[:3, 5:] == 0).all()
    assert (out_padded.reference_probs[:3, 5:] == 0).all()


@pytest.mark.parametrize("name", CONFIGS)
def test_gradient_reaches_every_parameter(name):
    """Through the criterion's total, as training computes it (a sampling stage for sampling
    configs, so the REINFORCE baseline learns too)."""
    cfg = tiny_config(name)
    vocab, batch = toy_batch(size=4, blocks=5, labeled=cfg.model.block_labels)
    model = build_model(cfg.model, len(vocab))
    if getattr(model, "axis_references", None) is not None:
        # Its last layer starts at zero and so passes the layer before it no gradient at the
        # first step (test_axis_references); a step later it is not zero, as here.
        torch.nn.init.normal_(model.axis_references.out.weight, std=0.1)
    criterion = Criterion(cfg.loss, model.sentence_dim)
    stage = Stage(3 if cfg.loss.target == TargetLoss.SAMPLING else 0)
    gold = gold_references(batch.world, batch.target, batch.source, batch.block_mask)
    target = batch.target / BLOCK_LENGTH
    losses = criterion(forward(model, batch), batch.source, target, stage, torch.Generator(), gold)
    losses["total"].backward()
    params = list(model.named_parameters()) + list(criterion.named_parameters())
    for pname, p in params:
        if pname.startswith("baseline") and stage.samples == 0:
            continue  # the REINFORCE baseline only learns under the sampling loss
        if pname.startswith("source_model.offset"):
            continue  # non-joint: the source model's offset head is never read
        assert p.grad is not None and p.grad.abs().sum() > 0, pname
