"""Training: `train(cfg, out_dir)` -> a run folder (section "Training Details").

Adam (lr 1e-3; torch's update through `optim.Adam`, which skips torch.optim's start-up cost)
with weight decay on every parameter; gradient clipping on the LSTM parameters;
training-set noise; joint loss L_src + L_tgt. After every epoch the model is scored on dev in one
pass (the paper's metrics and `loss`, the training objective there), and the epoch with the best
dev selection score is kept as `best.safetensors` (the test split is never read here). Each epoch
ends by saving weights, optimizer and random state, so a run killed at any point resumes from
its last finished epoch with the same numbers.

Noise (README "Deviations and choices"): the local noise, N(0, 0.1 block) in x and z, moves
every block independently. The global noise, N(0, 1.0 block) in x and z, is one shift per
instruction added, as the paper says, "only to the continuous target position variable"
(`train.global_noise_on: target`); `world` instead shifts the blocks and the target together.
"""

from __future__ import annotations

import errno
import json
import math
import platform
import subprocess
import time
from collections.abc import Callable
from contextlib import AbstractContextManager, nullcontext
from dataclasses import dataclass
from pathlib import Path
from typing import Any, cast

import torch
from rich.markup import escape
from rich.progress import BarColumn, Progress, TextColumn, TimeRemainingColumn
from torch import nn

import blockmover
from blockmover.checkpoint import (
    BEST,
    LAST,
    LOCK,
    STATE,
    damaged_state,
    load_state,
    load_weights,
    lock_run_folder,
    read_metrics,
    save_state,
    save_weights,
    write_metrics,
    write_text,
)
from blockmover.config import (
    AdamKernel,
    ClipScope,
    Config,
    GlobalNoise,
    PartSelection,
    Precision,
    Selection,
    TrainConfig,
    config_from_dict,
    config_to_dict,
    config_yaml,
)
from blockmover.constants import BLOCK_LENGTH
from blockmover.data import (
    SPLIT_FILES,
    Batch,
    Vocab,
    length_sorted_chunks,
    make_batch,
    mirror_table,
    selection_splits,
)
from blockmover.download import DATA_FILES
from blockmover.errors import BlockmoverError, Interrupted, RunError, TrainingError, WriteError
from blockmover.features import gold_references
from blockmover.files import plain_cause
from blockmover.losses import Criterion, Stage, annealing_schedule
from blockmover.metrics import compute_metrics
from blockmover.model import ModelFamily, build_model
from blockmover.model.output import outputs_of, readout_of
from blockmover.optim import Adam
from blockmover.probes import synthetic_examples

__all__ = [
    "CLIP_SCOPES",
    "PART_SCORES",
    "PART_SELECTION",
    "PRECISIONS",
    "SELECTION",
    "PartChoice",
    "TrainingError",
    "WeightAverage",
    "add_noise",
    "clip_gradients",
    "score_split",
    "selection_score",
    "train",
]


class WeightAverage(torch.optim.swa_utils.AveragedModel):
    """The running mean of the model's end-of-epoch weights from epoch `train.average_from` on
    (stochastic weight averaging, Izmailov et al. 2018, with Adam's constant rate; beyond the
    paper). `module` is the averaged model, scored, selected and saved in the model's place.
    The models hold no batch statistics (layer norm only), so nothing needs recomputing."""

    def __init__(self, model: ModelFamily, average_from: int) -> None:
        super().__init__(cast(torch.nn.Module, model))
        self.average_from = average_from

    def add(self, model: ModelFamily) -> None:
        """Fold the model's current weights into the mean."""
        self.update_parameters(cast(torch.nn.Module, model))

    @property
    def averaged(self) -> ModelFamily:
        """The model holding the mean weights."""
        return cast(ModelFamily, self.module)

    def holds(self, epoch: int) -> bool:
        """Whether the weights scored after (0-based) `epoch` are the average."""
        return epoch + 1 >= self.average_from


def add_noise(
    world: torch.Tensor, target: torch.Tensor, cfg: TrainConfig, generator: torch.Generator
) -> tuple[torch.Tensor, torch.Tensor]:
    """(B, N, 3), (B, 3) metres -> noised copies. Only x and z (the table plane) move."""
    plane = world.new_tensor([1.0, 0.0, 1.0])
    local = torch.randn(world.shape, generator=generator) * cfg.local_noise * BLOCK_LENGTH
    world = world + local * plane
    shift = torch.randn(target.shape, generator=generator) * cfg.global_noise * BLOCK_LENGTH * plane
    if cfg.global_noise_on == GlobalNoise.TARGET:
        target = target + shift
    elif cfg.global_noise_on == GlobalNoise.WORLD:
        world, target = world + shift[:, None, :], target + shift
    return world, target  # GlobalNoise.NONE: the shift is drawn all the same (one random stream)


SELECTION: dict[Selection, Callable[[dict[str, float]], float]] = {
    Selection.COMBINED: lambda m: m["target_mean"] + 5.0 * (1.0 - m["source_acc"]),
    Selection.SOURCE_ACC: lambda m: -m["source_acc"],
    Selection.TARGET_MEAN: lambda m: m["target_mean"],
    Selection.DEV_LOSS: lambda m: m["loss"],
}
"""`train.selection` -> the dev score of an epoch, lower is better. `combined` trades 1 point of
source accuracy for 0.05 block of target mean (the paper's run-to-run spread of each); `dev_loss`
is the training objective on dev (the Bisk et al. 2016 baselines' selection)."""


def selection_score(metrics: dict[str, float], selection: Selection | str) -> float:
    """The `selection` score of one epoch's dev metrics (lower is better)."""
    return SELECTION[Selection(selection)](metrics)


PRECISIONS: dict[Precision, Callable[[torch.device], AbstractContextManager[Any]]] = {
    Precision.FP32: lambda device: nullcontext(),
    Precision.BF16: lambda device: torch.autocast(device.type, dtype=torch.bfloat16),
}
"""`train.precision` -> the context the training step's forward pass runs in (issue 14; the
weights, Adam's state, the loss and every dev score stay float32)."""


CLIP_SCOPES: dict[ClipScope, Callable[[list[list[nn.Parameter]]], list[list[nn.Parameter]]]] = {
    ClipScope.JOINT: lambda groups: [[p for group in groups for p in group]],
    ClipScope.PER_MODEL: lambda groups: groups,
}
"""`train.clip_scope` -> the parameter groups that each get one norm clip, from the model's
`clip_groups` (one per separately trained model)."""


def clip_gradients(model: ModelFamily, cfg: TrainConfig) -> None:
    """Clip the gradient norm of each group `cfg.clip_scope` makes to `cfg.clip_norm`."""
    for group in CLIP_SCOPES[ClipScope(cfg.clip_scope)](model.clip_groups()):
        if group:  # the FFN baseline clips nothing
            torch.nn.utils.clip_grad_norm_(group, cfg.clip_norm)


PART_SELECTION: dict[PartSelection, Callable[[ModelFamily], dict[str, nn.Module]]] = {
    PartSelection.JOINT: lambda model: {},
    PartSelection.SEPARATE: lambda model: model.parts(),
}
"""`train.part_selection` -> the parts of a model whose epochs are chosen each on its own (none:
one epoch for the whole model)."""

PART_SCORES: dict[str, Callable[[dict[str, float], Selection], float]] = {
    "source": lambda m, sel: m["loss_source"] if sel == Selection.DEV_LOSS else -m["source_acc"],
    "target": lambda m, sel: m["loss_target"] if sel == Selection.DEV_LOSS else m["target_mean"],
}
"""A part -> its own dev score (lower is better) under `train.selection`: a part's own term of
the dev loss for `dev_loss` (the Bisk baselines, whose towers the original selected as separate
runs), else its own metric (the source model by source accuracy, the target model by target
mean: the two rows "Non-Joint Training for Source / for Target" of Table 1)."""


class PartChoice:
    """The best epoch of each part of a two-model family, and the weights made of each part's
    best epoch (`train.part_selection: separate`; ours, issue 13). A part's tensors are the
    state-dict entries under its attribute name (`source_model.`, `target_tower.`, ...); the
    parts hold every tensor of the model."""

    def __init__(self, model: ModelFamily, parts: dict[str, nn.Module]) -> None:
        names = {id(module): name for name, module in cast(nn.Module, model).named_children()}
        self.prefixes = {part: f"{names[id(module)]}." for part, module in parts.items()}
        keys = list(model.state_dict())
        loose = [k for k in keys if not any(k.startswith(p) for p in self.prefixes.values())]
        if loose:
            raise ValueError(f"tensors outside every part: {', '.join(loose[:5])}")
        self.scores: dict[str, float] = {part: math.inf for part in parts}
        self.epochs: dict[str, int] = {part: -1 for part in parts}
        self.weights: dict[str, torch.Tensor] = {}

    def update(
        self, model: ModelFamily, epoch: int, dev: dict[str, float], selection: Selection
    ) -> list[str]:
        """Take the parts whose score improved at `epoch` from `model`; returns their names."""
        improved = []
        for part in self.prefixes:
            score = PART_SCORES[part](dev, selection)
            if score < self.scores[part]:
                self.scores[part], self.epochs[part] = score, epoch
                improved.append(part)
        if improved:
            current = model.state_dict()
            prefixes = tuple(self.prefixes[part] for part in improved)
            for key, value in current.items():
                if key.startswith(prefixes):
                    self.weights[key] = value.detach().clone()
        return improved

    def state_dict(self) -> dict[str, torch.Tensor]:
        """The composed weights, each part's from its best epoch (what `save_weights` writes)."""
        return self.weights

    def resume_state(self) -> dict[str, Any]:
        return {"scores": dict(self.scores), "epochs": dict(self.epochs)}

    def restore(self, state: dict[str, Any], best_file: Path) -> None:
        """Resume: the scores and epochs from the resume state, the weights from `best.safetensors`."""
        self.scores = {part: float(state["scores"][part]) for part in self.prefixes}
        self.epochs = {part: int(state["epochs"][part]) for part in self.prefixes}
        if best_file.exists():
            self.weights = load_weights(best_file)[0]


@torch.inference_mode()
def score_split(
    model: ModelFamily,
    criterion: Criterion,
    batch: Batch,
    cfg: Config,
    stage: Stage,
    part_losses: bool = False,
) -> dict[str, float]:
    """The paper's five metrics of one model on a whole split, and `loss`, the criterion's
    `total` there (eval mode, no noise: the training objective), from one pass of the model;
    with `part_losses` also `loss_source` and `loss_target`, its source and target terms.

    The pass runs in the length-sorted chunks `predict` uses, so the metrics are exactly what
    `predict` and `evaluate` give for the model; `loss` is the chunks' totals weighted by their
    sizes. A sampling stage estimates L_N with its own generator (seeded by the run's seed), so
    scoring dev neither draws from the training random stream nor differs between epochs by
    chance.
    """
    model.eval()
    criterion.eval()
    generator = torch.Generator(device=batch.words.device).manual_seed(cfg.seed)
    chunks = length_sorted_chunks(batch.lengths)
    sources, targets, loss = [], [], 0.0
    parts = {"loss_source": 0.0, "loss_target": 0.0}
    for rows in chunks:
        sub = batch.index(rows)
        out = model(sub.words, sub.lengths, sub.world, sub.block_mask)
        gold = _gold(sub, cfg)
        losses = criterion(out, sub.source, sub.target / BLOCK_LENGTH, stage, generator, gold)
        loss += losses["total"].item() * len(rows)
        if part_losses:
            parts["loss_source"] += losses["source"].item() * len(rows)
            parts["loss_target"] += losses["target"].item() * len(rows)
        predicted = outputs_of(out, readout_of(cfg.loss))
        sources.append(predicted["source_probs"].argmax(-1))  # (C,)
        targets.append(predicted["target"])  # (C, 3) block lengths
    unsort = torch.argsort(torch.cat(chunks))
    metrics = compute_metrics(
        batch.world.cpu().numpy(),
        batch.source.cpu().numpy(),
        torch.cat(sources)[unsort].cpu().numpy(),
        batch.target.cpu().numpy(),
        torch.cat(targets)[unsort].cpu().numpy() * BLOCK_LENGTH,
    )
    extra = {k: v / len(batch) for k, v in parts.items()} if part_losses else {}
    return {**metrics, "loss": loss / len(batch), **extra}


def provenance(cfg: Config, device: torch.device) -> dict[str, Any]:
    """What produced a run: code, versions, data, machine."""
    root = Path(blockmover.__file__).resolve().parent
    try:
        commit = (
            subprocess.run(
                ["git", "-C", str(root), "rev-parse", "HEAD"],
                capture_output=True,
                text=True,
                timeout=5,
            ).stdout.strip()
            or "unknown"
        )
        dirty = bool(
            subprocess.run(
                ["git", "-C", str(root), "status", "--porcelain", "--untracked-files=no"],
                capture_output=True,
                text=True,
                timeout=5,
            ).stdout.strip()
        )
    except (OSError, subprocess.SubprocessError):
        commit, dirty = "unknown", False
    return {
        "commit": commit,
        "dirty": dirty,
        "blockmover": blockmover.__version__,
        "torch": torch.__version__,
        "python": platform.python_version(),
        "platform": platform.platform(),
        "device": str(device),
        "threads": torch.get_num_threads(),
        "data_sha256": {f: DATA_FILES[f] for f in SPLIT_FILES.values()},
        "config": cfg.name,
        "seed": cfg.seed,
    }


def _progress() -> Progress:
    return Progress(
        TextColumn("[bold]{task.description}"),
        BarColumn(),
        TextColumn("{task.completed}/{task.total} epochs"),
        TextColumn("{task.fields[status]}"),
        TimeRemainingColumn(),
        transient=False,
    )


@dataclass
class Resume:
    start_epoch: int = 0
    best_score: float = math.inf
    best_epoch: int = -1


def train(
    cfg: Config,
    out_dir: str | Path,
    data_dir: str | Path | None = None,
    device: str | torch.device = "cpu",
    progress: bool = True,
    on_epoch: Callable[[dict[str, Any]], None] | None = None,
) -> Path:
    """Train `cfg` into `out_dir` (resuming it if it holds an unfinished run of the same config).

    The folder has one writer at a time: this call holds its lock (`lock_run_folder`) from
    before it reads the folder until it returns, whichever engine runs it, and a second writer
    gets a RunError naming the holder's pid. `on_epoch(row)` is called with each epoch's metrics
    line once the epoch is saved (a sweep reports it to its scheduler, which may stop the run).
    """
    out_dir = Path(out_dir)
    if out_dir.exists() and not out_dir.is_dir():
        raise RunError(f"{out_dir} is a file, not a run folder; give --out a folder")
    created = not out_dir.exists()
    try:
        out_dir.mkdir(parents=True, exist_ok=True)
    except OSError as err:
        raise RunError(f"cannot create the run folder {out_dir}: {plain_cause(err)}") from None
    with lock_run_folder(out_dir):
        try:
            return _train(cfg, out_dir, data_dir, torch.device(device), progress, on_epoch)
        except BaseException as stop:
            empty = created and {p.name for p in out_dir.iterdir()} == {LOCK}
            if empty:  # nothing was written (e.g. the data is missing): leave no empty folder
                (out_dir / LOCK).unlink()
                out_dir.rmdir()
            if isinstance(stop, WriteError):  # the disk refused a file: say how to go on
                room = stop.code in (errno.ENOSPC, errno.EDQUOT)
                fix = (
                    "once there is room (or give --out a copy of the folder on a disk with room)"
                    if room
                    else "once the folder can be written"
                )
                advice = (
                    f"nothing was kept: run the same command again {fix}"
                    if empty
                    else _where_it_stopped(out_dir, cfg, f"run the same command again {fix} and")
                )
                raise WriteError(stop.path, stop.cause, stop.code, advice) from None
            if isinstance(stop, KeyboardInterrupt):  # Ctrl-C, or SIGTERM through the CLI
                signum = stop.signum if isinstance(stop, Interrupted) else None
                note = (
                    "nothing was kept: run the same command again to start"
                    if empty
                    else _where_it_stopped(out_dir, cfg, "run the same command again and")
                )
                raise Interrupted(signum, note) from None
            raise


def _where_it_stopped(out_dir: Path, cfg: Config, again: str) -> str:
    """What a stopped run has saved and where `again` (how to go on) resumes it. Its files are
    each whole (renamed into place), so the saved state's epoch count is what a resume skips."""
    try:
        done = int(load_state(out_dir / STATE)["epoch"]) if (out_dir / STATE).exists() else 0
    except (BlockmoverError, KeyError, TypeError, ValueError):
        done = 0
    if done >= cfg.train.epochs:
        return f"{out_dir} holds all {done} epochs, finished"
    saved = f"{done} of {cfg.train.epochs} epochs finished" if done else "no epoch finished yet"
    return f"{out_dir} is whole, {saved}: {again} it resumes from epoch {done}"


def _train(
    cfg: Config,
    out_dir: Path,
    data_dir: str | Path | None,
    device: torch.device,
    progress: bool,
    on_epoch: Callable[[dict[str, Any]], None] | None = None,
) -> Path:
    # The folder is checked before the data loads: a run folder that cannot resume fails at once.
    resume = _resume_point(cfg, out_dir)
    if cfg.train.threads > 0:
        torch.set_num_threads(cfg.train.threads)
    train_examples, dev_examples = selection_splits(cfg, data_dir)
    if cfg.train.synthetic > 0:  # beyond the paper: templated sentences in train worlds
        train_examples = train_examples + synthetic_examples(
            train_examples, cfg.train.synthetic, grammar=cfg.train.synthetic_grammar
        )
    vocab = Vocab.build([ex.instruction for ex in train_examples], cfg.train.vocab_min_count)
    train_batch = make_batch(train_examples, vocab)
    mirror_ids = torch.tensor(mirror_table(vocab.words))  # (V,)
    dev_batch = make_batch(dev_examples, vocab).to(device)

    torch.manual_seed(cfg.seed)
    generator = torch.Generator().manual_seed(cfg.seed)
    model = build_model(cfg.model, len(vocab))
    model.to(device)
    criterion = Criterion(cfg.loss, model.sentence_dim).to(device)
    params = list(model.parameters()) + list(criterion.parameters())
    optimizer = Adam(
        params, cfg.train.lr, cfg.train.weight_decay, kernel=AdamKernel(cfg.train.adam_kernel)
    )
    average = WeightAverage(model, cfg.train.average_from) if cfg.train.average_from else None
    parts = PART_SELECTION[PartSelection(cfg.train.part_selection)](model)
    choice = PartChoice(model, parts) if parts else None
    if resume.start_epoch > 0:
        _restore(out_dir, model, criterion, optimizer, generator, average, choice)
    metrics_log = read_metrics(out_dir)[: resume.start_epoch]
    # Written only once the folder is known to be usable: a resume that fails leaves it as it was.
    _write_run_files(cfg, out_dir, vocab, device, fresh=resume.start_epoch == 0)
    schedule = annealing_schedule(cfg.loss, cfg.train.epochs)
    meta = {"config": config_to_dict(cfg), "vocab": vocab.to_list()}

    bar = _progress() if progress else None
    if bar:
        bar.start()
        task = bar.add_task(
            f"train {escape(cfg.name)} seed {cfg.seed}",  # the name comes from a file name
            total=cfg.train.epochs,
            completed=resume.start_epoch,
            status="",
        )
    try:
        for epoch in range(resume.start_epoch, cfg.train.epochs):
            began = time.perf_counter()
            stage = schedule[epoch]
            losses = _train_epoch(
                model, criterion, optimizer, train_batch, cfg, stage, generator, device, mirror_ids
            )
            scored = model
            if average is not None and average.holds(epoch):
                average.add(model)
                scored = average.averaged
            dev = score_split(scored, criterion, dev_batch, cfg, stage, choice is not None)
            # A sampling model is chosen among sampling epochs, an averaged one among averages.
            eligible = stage == schedule[-1] and (average is None or scored is not model)
            score = selection_score(dev, cfg.train.selection)
            if choice is None:
                is_best = eligible and score < resume.best_score
                if is_best:
                    resume.best_score, resume.best_epoch = score, epoch
            else:  # each part's own best epoch; `best` holds the parts of those epochs
                is_best = eligible and bool(choice.update(scored, epoch, dev, cfg.train.selection))
                if is_best:
                    resume.best_epoch = epoch
            row = {
                "epoch": epoch,
                "stage": stage.name,
                **losses,
                **{f"dev_{k}": v for k, v in dev.items()},
                "selection": score,
                "best": is_best,
                **({"best_parts": dict(choice.epochs)} if choice is not None else {}),
                "seconds": round(time.perf_counter() - began, 3),
            }
            metrics_log.append(row)
            write_metrics(out_dir, metrics_log)
            save_weights(out_dir / LAST, scored, {**meta, "epoch": epoch})
            if is_best:
                parts_meta = {"part_epochs": dict(choice.epochs)} if choice is not None else {}
                best = scored if choice is None else choice  # choice: the parts' best epochs
                save_weights(out_dir / BEST, best, {**meta, "epoch": epoch, **parts_meta})
            save_state(
                out_dir / STATE,
                {
                    "epoch": epoch + 1,
                    "best_score": resume.best_score,
                    "best_epoch": resume.best_epoch,
                    "model": model.state_dict(),
                    "criterion": criterion.state_dict(),
                    "optimizer": optimizer.state_dict(),
                    "torch_rng": torch.get_rng_state(),
                    "generator": generator.get_state(),
                    **({"average": average.state_dict()} if average is not None else {}),
                    **({"parts": choice.resume_state()} if choice is not None else {}),
                },
            )
            if on_epoch:
                on_epoch(row)
            if bar:
                bar.update(
                    task,
                    advance=1,
                    status=(
                        f"loss {losses['train_loss']:.3f}  dev acc {dev['source_acc']:.3f}  "
                        f"dev tgt {dev['target_mean']:.2f}  (best epoch {resume.best_epoch})"
                    ),
                )
    finally:
        if bar:
            bar.stop()
    return out_dir


def length_bucketed_batches(
    lengths: torch.Tensor, batch_size: int, generator: torch.Generator, pool: int = 16
) -> list[torch.Tensor]:
    """Shuffled batches of similar instruction length (ours, for speed: a batch is cut to its
    longest instruction, so mixing lengths wastes LSTM and CNN work on padding).

    Examples are shuffled, taken `pool` batches at a time, sorted by length inside the pool, cut
    into batches, and the batches shuffled again.
    """
    order = torch.randperm(len(lengths), generator=generator)
    batches = []
    for chunk in order.split(batch_size * pool):
        chunk = chunk[torch.argsort(lengths[chunk], stable=True)]
        batches += list(chunk.split(batch_size))
    return [batches[i] for i in torch.randperm(len(batches), generator=generator)]


def mirror_batch(
    batch: Batch, mirror_ids: torch.Tensor, p: float, generator: torch.Generator
) -> Batch:
    """Beyond the paper: each example, with probability p, mirrored in x (x -> -x, world and
    target) with its left/right and east/west words swapped (`data.mirror_table`). The data's
    "left" is the image's -x, so this preserves the labels; a z mirror would not ("top", "in
    front of" name the image's +z and the stack's top alike)."""
    flip = torch.rand(len(batch), generator=generator) < p  # (B,)
    sign = torch.where(flip, -1.0, 1.0)  # (B,)
    scale = 1.0 - (1.0 - sign)[:, None] * torch.tensor([1.0, 0.0, 0.0])  # (B, 3): -1 on x
    words = torch.where(flip[:, None], mirror_ids[batch.words], batch.words)  # (B, L)
    return Batch(
        words,
        batch.lengths,
        batch.world * scale[:, None, :],  # (B, N, 3)
        batch.block_mask,
        batch.source,
        batch.target * scale,  # (B, 3)
    )


def _gold(batch: Batch, cfg: Config) -> torch.Tensor | None:
    """The gold reference blocks (B, N) when the reference loss is on, else None."""
    if cfg.loss.reference_weight <= 0:
        return None
    return gold_references(batch.world, batch.target, batch.source, batch.block_mask)


def _train_epoch(
    model: ModelFamily,
    criterion: Criterion,
    optimizer: Adam,
    data: Batch,
    cfg: Config,
    stage: Stage,
    generator: torch.Generator,
    device: torch.device,
    mirror_ids: torch.Tensor | None = None,
) -> dict[str, float]:
    """One pass over the shuffled training set; returns mean losses."""
    model.train()
    criterion.train()
    totals = torch.zeros(3)
    for rows in length_bucketed_batches(data.lengths, cfg.train.batch_size, generator):
        batch = data.index(rows)
        if cfg.train.mirror > 0 and mirror_ids is not None:
            batch = mirror_batch(batch, mirror_ids, cfg.train.mirror, generator)
        gold = _gold(batch, cfg)  # from the world before the noise
        world, target = add_noise(batch.world, batch.target, cfg.train, generator)
        batch = Batch(batch.words, batch.lengths, world, batch.block_mask, batch.source, target).to(
            device
        )
        with PRECISIONS[Precision(cfg.train.precision)](device):
            out = model(batch.words, batch.lengths, batch.world, batch.block_mask)
        out = out.float()  # the loss in float32 (float32 tensors are returned as they are)
        gold = None if gold is None else gold.to(device)
        losses = criterion(out, batch.source, batch.target / BLOCK_LENGTH, stage, generator, gold)
        loss = losses["total"]
        if not torch.isfinite(loss):
            raise TrainingError(
                f"non-finite loss ({loss.item()}) in stage {stage.name}: lower train.lr or train.clip_norm"
            )
        optimizer.zero_grad(set_to_none=True)
        loss.backward()
        clip_gradients(model, cfg.train)
        optimizer.step()
        reported = [loss.detach(), losses["source"].detach(), losses["target_distance"]]
        totals += torch.stack(reported).cpu() * len(rows)
    totals /= len(data)
    return {
        "train_loss": totals[0].item(),
        "train_source_loss": totals[1].item(),
        "train_target_distance": totals[2].item(),
    }


def _resume_point(cfg: Config, out_dir: Path) -> Resume:
    """Where to start: epoch 0 in a new folder, else after the last finished epoch of the run
    there, which must be this config. Reads only; every file it reads names itself if unusable."""
    if not (out_dir / STATE).exists():
        return Resume()
    path = out_dir / "config.json"
    try:
        text = path.read_text(encoding="utf-8")
        saved = config_from_dict(json.loads(text), where=str(path))
    except FileNotFoundError:
        raise RunError(
            f"{out_dir} has a {STATE} but no config.json; delete the folder to start over"
        ) from None
    except (OSError, UnicodeDecodeError, json.JSONDecodeError, RecursionError) as err:
        raise RunError(
            f"{path} is not a readable run config ({err}); delete the run folder to start over"
        ) from None
    if _resumable(config_to_dict(saved)) != _resumable(config_to_dict(cfg)):
        raise TrainingError(
            f"{out_dir} holds a run of a different config; give another --out or delete it"
        )
    read_metrics(out_dir)  # a damaged log names itself now, not after the data loads
    state = load_state(out_dir / STATE)
    try:
        start, best_score, best_epoch = state["epoch"], state["best_score"], state["best_epoch"]
        if isinstance(start, bool) or not isinstance(start, int) or start < 1:
            raise ValueError(f"epoch {start!r}")
        return Resume(start, float(best_score), int(best_epoch))
    except (KeyError, TypeError, ValueError) as err:
        raise damaged_state(out_dir / STATE, f"no usable {err}") from None


def _restore(
    out_dir: Path,
    model: ModelFamily,
    criterion: Criterion,
    optimizer: Adam,
    generator: torch.Generator,
    average: WeightAverage | None = None,
    choice: PartChoice | None = None,
) -> None:
    """Load the resume state into the objects of a run, or CheckpointError naming the file."""
    path = out_dir / STATE
    state = load_state(path)
    try:
        if average is not None:
            average.load_state_dict(state["average"])
        if choice is not None:
            choice.restore(state["parts"], out_dir / BEST)
        model.load_state_dict(state["model"])
        criterion.load_state_dict(state["criterion"])
        optimizer.load_state_dict(state["optimizer"])
        torch.set_rng_state(state["torch_rng"])
        generator.set_state(state["generator"])
    except (KeyError, TypeError, ValueError, RuntimeError) as err:
        reason = str(err).strip().splitlines()[0][:160] if str(err).strip() else repr(err)
        raise damaged_state(path, f"it does not fit this run: {reason}") from None


def _write_run_files(
    cfg: Config, out_dir: Path, vocab: Vocab, device: torch.device, fresh: bool
) -> None:
    """config.yaml and config.json (a resumed run may have more epochs); in a new folder also
    vocab.json and provenance.json. Each through a temporary file and a rename."""
    write_text(out_dir / "config.yaml", config_yaml(cfg))
    write_text(out_dir / "config.json", json.dumps(config_to_dict(cfg), indent=2))
    if fresh:
        write_text(out_dir / "vocab.json", json.dumps(vocab.to_list()))
        write_text(out_dir / "provenance.json", json.dumps(provenance(cfg, device), indent=2))


def _resumable(values: dict[str, Any]) -> dict[str, Any]:
    """A resumed run may be given more epochs or another thread count (from then on its numbers
    are those of that count, which changes the kernels' sums: README "Speed"); every other
    setting must match."""
    free = ("epochs", "threads")
    return {**values, "train": {k: v for k, v in values["train"].items() if k not in free}}
