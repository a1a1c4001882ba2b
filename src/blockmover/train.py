"""Training: `train(cfg, out_dir)` -> a run folder (section "Training Details").

Adam (lr 1e-3; torch's update through `optim.Adam`, which skips torch.optim's start-up cost)
with weight decay on every parameter; gradient clipping on the LSTM parameters;
training-set noise (`augment`); joint loss L_src + L_tgt. After every epoch the model is scored
on dev in one pass (the paper's metrics and `loss`, the training objective there), and the epoch
with the best dev selection score is kept as `best.safetensors` (`selection`; the test split is
never read here). Each epoch ends by saving weights, optimizer and random state, so a run killed
at any point resumes from its last finished epoch with the same numbers (`resume`).
"""

from __future__ import annotations

import dataclasses
import time
from collections.abc import Callable
from contextlib import AbstractContextManager, nullcontext
from pathlib import Path
from typing import Any

import torch
from rich.markup import escape
from rich.progress import BarColumn, Progress, TextColumn, TimeRemainingColumn
from torch import nn

from blockmover.augment import (
    VerticalMirror,
    add_noise,
    drop_words,
    mirror_batch,
    synthetic_examples,
)
from blockmover.checkpoint import (
    BEST,
    LAST,
    LOCK,
    STATE,
    lock_run_folder,
    read_metrics,
    save_state,
    save_weights,
    write_metrics,
)
from blockmover.config import (
    AdamKernel,
    ClipScope,
    Config,
    LrSchedule,
    PartSelection,
    Precision,
    SyntheticGrammar,
    TrainConfig,
    config_to_dict,
)
from blockmover.constants import BLOCK_LENGTH
from blockmover.data import (
    SYNTHETIC,
    Batch,
    Vocab,
    epoch_rows,
    length_bucketed_batches,
    make_batch,
    mirror_table,
    selection_splits,
    vocabulary_texts,
)
from blockmover.errors import RunError, TrainingError
from blockmover.files import plain_cause
from blockmover.losses import Criterion, Stage, annealing_schedule
from blockmover.model import ModelFamily, build_model
from blockmover.model.output import forward
from blockmover.optim import Adam, epoch_lr
from blockmover.resume import (
    check_same_start,
    provenance,
    restore,
    resume_point,
    stopped,
    write_run_files,
)
from blockmover.selection import (
    PART_SCORES,
    PART_SELECTION,
    SELECTION,
    PartChoice,
    WeightAverage,
    reference_gold,
    score_split,
    selection_score,
)
from blockmover.warmstart import load_start, read_start, start_vocab

__all__ = [  # selection's and augment's names stay importable from here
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
    "length_bucketed_batches",
    "mirror_batch",
    "provenance",
    "score_split",
    "selection_score",
    "train",
]


PRECISIONS: dict[Precision, Callable[[torch.device], AbstractContextManager[Any]]] = {
    Precision.FP32: lambda device: nullcontext(),
    Precision.BF16: lambda device: torch.autocast(device.type, dtype=torch.bfloat16),
}
"""`train.precision` -> the context the training step's forward pass runs in (the
weights, Adam's state, the loss and every dev score stay float32)."""


def precision_supported(precision: Precision, device: torch.device) -> bool:
    """Whether this machine runs the model's LSTM in `precision`: bfloat16 on a CPU needs
    oneDNN's bfloat16 kernels (AVX512-BF16 or AMX); elsewhere oneDNN refuses the LSTM."""
    if precision == Precision.FP32 or device.type != "cpu":
        return True
    try:
        with PRECISIONS[precision](device):
            nn.LSTM(2, 2, batch_first=True)(torch.zeros(1, 1, 2))
    except RuntimeError:
        return False
    return True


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


def _progress() -> Progress:
    return Progress(
        TextColumn("[bold]{task.description}"),
        BarColumn(),
        TextColumn("{task.completed}/{task.total} epochs"),
        TextColumn("{task.fields[status]}"),
        TimeRemainingColumn(),
        transient=False,
    )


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
            said = stopped(stop, out_dir, cfg, empty)  # a refused file or a signal: how to go on
            if said is not None:
                raise said from None
            raise


def _train(
    cfg: Config,
    out_dir: Path,
    data_dir: str | Path | None,
    device: torch.device,
    progress: bool,
    on_epoch: Callable[[dict[str, Any]], None] | None = None,
) -> Path:
    # The folder is checked before the data loads: a run folder that cannot resume fails at once.
    resume = resume_point(cfg, out_dir)
    if not precision_supported(Precision(cfg.train.precision), device):
        raise TrainingError(
            f"train.precision={cfg.train.precision} needs a CPU with bfloat16 kernels "
            "(AVX512-BF16 or AMX) and this one has none: train with train.precision=fp32"
        )
    if cfg.train.threads > 0:
        torch.set_num_threads(cfg.train.threads)
    # Read before the data loads: weights that cannot be used name themselves at once.
    start = read_start(cfg.train.init_from, cfg.seed) if cfg.train.init_from else None
    if start is not None and resume.start_epoch > 0:
        check_same_start(out_dir, start)
    train_examples, dev_examples = selection_splits(cfg, data_dir)
    blank = [ex for ex in train_examples if ex.labels is None]
    if cfg.train.synthetic > 0:  # beyond the paper: templated sentences in blank train worlds
        train_examples = train_examples + synthetic_examples(
            blank,
            cfg.train.synthetic,
            grammar=cfg.train.synthetic_grammar,
            core=cfg.train.synthetic_core,
        )
    if cfg.train.synthetic_counted > 0:  # beyond the paper: counted offsets, beside those
        train_examples = train_examples + synthetic_examples(
            blank,
            cfg.train.synthetic_counted,
            seed=1,
            grammar=SyntheticGrammar.COUNTED,
            first_note=100 + len(train_examples),
        )
    texts = vocabulary_texts(train_examples)
    if start is None:
        vocab = Vocab.build(texts, cfg.train.vocab_min_count, cfg.model.label_spelling)
    else:  # beyond the paper: the start's words keep their ids (`warmstart`)
        vocab = start_vocab(start, texts, cfg.train.vocab_min_count, cfg.model.label_spelling)
    train_batch = make_batch(train_examples, vocab)
    templated = torch.tensor([ex.scene.startswith(SYNTHETIC) for ex in train_examples])  # (B,)
    mirror_ids = torch.tensor(mirror_table(vocab.words))  # (V,)
    vertical = VerticalMirror.of(vocab.words) if cfg.train.mirror_vertical > 0 else None
    dev_batch = make_batch(dev_examples, vocab).to(device)

    torch.manual_seed(cfg.seed)
    generator = torch.Generator().manual_seed(cfg.seed)
    model = build_model(cfg.model, len(vocab))
    if start is not None and resume.start_epoch == 0:  # a resumed run restores its own weights
        load_start(model, start)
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
        restore(out_dir, model, criterion, optimizer, generator, average, choice)
    metrics_log = read_metrics(out_dir)[: resume.start_epoch]
    # Written only once the folder is known to be usable: a resume that fails leaves it as it was.
    write_run_files(
        cfg,
        out_dir,
        vocab,
        device,
        fresh=resume.start_epoch == 0,
        start=None if start is None else start.record,
    )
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
            optimizer.set_lr(
                epoch_lr(cfg.train.lr, LrSchedule(cfg.train.lr_schedule), epoch, cfg.train.epochs)
            )
            losses = _train_epoch(
                model,
                criterion,
                optimizer,
                train_batch,
                cfg,
                stage,
                generator,
                device,
                mirror_ids,
                vertical,
                templated,
            )
            scored = model
            if average is not None and average.holds(epoch):
                average.add(model)
                scored = average.averaged
            dev = score_split(
                scored, criterion, dev_batch, cfg, stage, choice is not None, mirror_ids
            )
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
    vertical: VerticalMirror | None = None,
    templated: torch.Tensor | None = None,
) -> dict[str, float]:
    """One pass over the shuffled training set (its rows: `data.epoch_rows`); returns mean
    losses. `templated` (B,) bool marks the templated rows, for `train.synthetic_share` and
    `train.synthetic_target_weight`."""
    model.train()
    criterion.train()
    totals = torch.zeros(3)
    chosen, keys = epoch_rows(
        data, cfg.train.labeled_per_epoch, generator, templated, cfg.train.synthetic_share
    )
    for rows in length_bucketed_batches(keys, cfg.train.batch_size, generator):
        rows = rows if chosen is None else chosen[rows]
        batch = data.index(rows)
        if cfg.train.mirror > 0 and mirror_ids is not None:
            batch = mirror_batch(batch, mirror_ids, cfg.train.mirror, generator)
        if vertical is not None:
            batch = vertical(batch, cfg.train.mirror_vertical, generator)
        if cfg.train.word_dropout > 0:  # no draw at 0: the paper's configs keep their stream
            batch = drop_words(batch, cfg.train.word_dropout, generator)
        gold = reference_gold(batch, cfg)  # from the world before the noise
        world, target = add_noise(batch.world, batch.target, cfg.train, generator)
        batch = dataclasses.replace(batch, world=world, target=target).to(device)
        with PRECISIONS[Precision(cfg.train.precision)](device):
            out = forward(model, batch)
        out = out.float()  # the loss in float32 (float32 tensors are returned as they are)
        gold = None if gold is None else gold.to(device)
        weight = None  # the templated sentences' target terms, weighted (beyond the paper)
        if cfg.train.synthetic_target_weight != 1.0 and templated is not None:
            weight = 1.0 + templated[rows].float() * (cfg.train.synthetic_target_weight - 1.0)
            weight = weight.to(device)  # (B,)
        target = batch.target / BLOCK_LENGTH  # (B, 3)
        losses = criterion(out, batch.source, target, stage, generator, gold, weight)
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
    totals /= len(data) if chosen is None else len(chosen)
    return {
        "train_loss": totals[0].item(),
        "train_source_loss": totals[1].item(),
        "train_target_distance": totals[2].item(),
    }
