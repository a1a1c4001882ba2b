"""The source-target model: overfitting, checkpoints, attention roles (the shape, padding and
gradient tests of every variant are in test_registry.py)."""

from __future__ import annotations

import pytest
import torch
from toys import forward as _forward
from toys import tiny_config, toy_batch

from blockmover.checkpoint import load_weights, save_weights
from blockmover.config import shipped_configs
from blockmover.constants import BLOCK_LENGTH
from blockmover.losses import expectation_loss, source_loss
from blockmover.model import build_model


def test_overfits_a_small_batch():
    cfg = tiny_config(
        "full", ["model.dropout=0.0", "model.hidden_dim=32", "model.embedding_dim=32"]
    )
    vocab, batch = toy_batch(size=8, blocks=5)
    model = build_model(cfg.model, len(vocab))
    optimizer = torch.optim.Adam(model.parameters(), lr=1e-2)
    for _ in range(300):
        out = _forward(model, batch)
        loss = source_loss(out, batch.source) + expectation_loss(out, batch.target / BLOCK_LENGTH)
        optimizer.zero_grad()
        loss.backward()
        optimizer.step()
    out = _forward(model.eval(), batch)
    assert (out.source_probs.argmax(-1) == batch.source).all()
    assert expectation_loss(out, batch.target / BLOCK_LENGTH).item() < 0.05


@pytest.mark.parametrize("name", sorted(shipped_configs()))
def test_checkpoint_round_trip(tmp_path, name):
    cfg = tiny_config(name)
    vocab, batch = toy_batch()
    model = build_model(cfg.model, len(vocab)).eval()
    save_weights(tmp_path / "w.safetensors", model, {"note": [1, 2]})
    state, meta = load_weights(tmp_path / "w.safetensors")
    again = build_model(cfg.model, len(vocab)).eval()
    again.load_state_dict(state)
    assert meta == {"note": [1, 2]}
    a, b = _forward(model, batch), _forward(again, batch)
    assert torch.equal(a.source_logits, b.source_logits)
    assert torch.equal(a.expected_target, b.expected_target)


@pytest.mark.parametrize("name", ["full", "last-hidden", "dual"])
@pytest.mark.parametrize("roles", [("source",), ("reference", "offset"), ("offset", "source")])
def test_a_subset_of_roles_gives_the_same_outputs_and_gradients(name, roles):
    """Non-joint's halves ask for some roles only: those outputs, and every parameter's gradient
    through them, are what the whole model gives; the other roles' outputs are None."""
    cfg = tiny_config(name)
    vocab, batch = toy_batch(size=4, blocks=5)
    model = build_model(cfg.model, len(vocab)).eval()
    fields = {"source": ["source_logits"], "reference": ["reference_logits"]}
    fields["offset"] = ["offset_mean", "offset_sentence"]
    args = (batch.words, batch.lengths, batch.world, batch.block_mask)

    def outputs_and_grads(asked):
        model.zero_grad()
        out = model(*args, roles=asked)
        kept = [getattr(out, f) for role in roles for f in fields[role]]
        sum(t.square().sum() for t in kept).backward()
        grads = {n: p.grad for n, p in model.named_parameters() if p.grad is not None}
        return out, kept, grads

    whole, whole_kept, whole_grads = outputs_and_grads(("source", "reference", "offset"))
    part, part_kept, part_grads = outputs_and_grads(roles)
    for a, b in zip(whole_kept, part_kept, strict=True):
        torch.testing.assert_close(a, b)
    for role in {"source", "reference", "offset"} - set(roles):
        assert all(getattr(part, f) is None for f in fields[role]), role
    for pname, grad in whole_grads.items():
        torch.testing.assert_close(part_grads.get(pname, torch.zeros_like(grad)), grad)
    with pytest.raises(ValueError, match="roles"):
        model(*args, roles=("target",))


def test_cnn_pooling_is_the_max_of_the_relu_bit_for_bit():
    """h_CNN is ReLU(max over real words) with padding at -inf: the same values and gradients,
    bit for bit, as the max over real words of ReLU with padding at 0, ties included (issue 14)."""
    from blockmover.model.attention import CnnAttention

    torch.manual_seed(0)
    attention = CnnAttention(hidden_dim=8, block_dim=4, kernel_sizes=[3, 4, 5], filters=6)
    hidden = torch.randn(5, 7, 8)
    hidden[2] = 0.0  # every map of this row is its bias: ties across all its words
    lengths = torch.tensor([7, 3, 5, 1, 6])
    word_mask = torch.arange(7) < lengths[:, None]  # (B, L)
    hidden = (hidden * word_mask[..., None]).requires_grad_()

    def reference() -> torch.Tensor:
        pooled = []
        for conv in attention.convs:
            maps = torch.relu(conv(hidden.transpose(1, 2)))[..., :7]
            maps = maps.masked_fill(~word_mask[:, None, :], 0.0)
            pooled.append(maps.amax(-1).view(5, 3, 6))
        return torch.cat(pooled, -1)

    def grads(out: torch.Tensor) -> list[torch.Tensor]:
        attention.zero_grad()
        hidden.grad = None
        (out * torch.linspace(-1, 2, out.numel()).view_as(out)).sum().backward()
        return [hidden.grad.clone(), *(p.grad.clone() for p in attention.convs.parameters())]

    ours, theirs = attention.contexts(hidden, word_mask), reference()
    assert torch.equal(ours, theirs)
    assert (ours == 0).any() and (ours > 0).any()  # both sides of the ReLU are exercised
    for a, b in zip(grads(attention.contexts(hidden, word_mask)), grads(reference()), strict=True):
        assert torch.equal(a, b)
