"""The Ray engine (issue 15): the commands stay Ray-free until they run; a run whose node is
removed mid-run finishes through Ray's retry with the numbers of an uninterrupted run; the
shared-folder probe; time left from the finished runs; k-fold arms with settings of their own."""

from __future__ import annotations

import io
import json
import subprocess
import sys
import threading
import time
from pathlib import Path

import pytest
import torch
from rich.console import Console
from safetensors.torch import load_file
from toys import TINY

from blockmover.checkpoint import BEST, METRICS
from blockmover.config import LastHiddenContext, config_from_dict, load_config
from blockmover.experiments.cluster import _probe
from blockmover.experiments.runner import (
    RunSpec,
    _Progress,
    _Running,
    plan_fold_runs,
    plan_runs,
    train_runs,
)
from blockmover.train import train


def test_the_cli_imports_no_ray_until_a_run_needs_it() -> None:
    """`--help` of every command, `reproduce --help` and `sweep --help` included, and importing
    the CLI, leave ray and optuna unimported (they cost seconds; `--help` must stay fast)."""
    script = (
        "import sys\n"
        "from typer.testing import CliRunner\n"
        "from blockmover.cli import app\n"
        "for args in (['--help'], ['reproduce', '--help'], ['sweep', '--help'], ['train', '--help']):\n"
        "    assert CliRunner().invoke(app, args).exit_code == 0, args\n"
        "print(sorted(m for m in sys.modules if m.split('.')[0] in ('ray', 'optuna')))\n"
    )
    shown = subprocess.run(
        [sys.executable, "-c", script], capture_output=True, text=True, check=True
    ).stdout
    assert shown.strip() == "[]"


def test_the_probe_names_a_folder_it_cannot_see(tmp_path: Path, ray_cluster) -> None:
    """What a node answers when the driver's token file is not in its view of the folder."""
    import ray

    ref = ray.remote(num_cpus=0)(_probe).remote(str(tmp_path), "no-such-token")
    _, problem = ray.get(ref)
    assert problem is not None and "cannot read a file the driver wrote" in problem
    (tmp_path / ".shared-t0k3n").write_text("t0k3n")
    node, fine = ray.get(ray.remote(num_cpus=0)(_probe).remote(str(tmp_path), "t0k3n"))
    assert fine is None and (tmp_path / f".shared-t0k3n-{node}").read_text() == node


def test_time_left_is_the_mean_duration_of_finished_runs(tmp_path: Path) -> None:
    def spec(name: str, config: str) -> RunSpec:
        return RunSpec(config, 0, tmp_path / name, 4, "{}")

    progress = _Progress(total=4, done=0)
    assert "after the first run" in _text(progress.render([], {}, [spec("a", "full")], 1))
    progress.finished(spec("f", "full"), {"seconds": 40.0, "epochs": 4})  # 10 s an epoch
    progress.finished(spec("g", "dual"), {"seconds": 80.0, "epochs": 4})  # 20 s an epoch
    # queued: 4 epochs of full (its own mean, 40 s) + 4 of sampling (every run's mean, 60 s)
    queued = [spec("q", "full"), spec("r", "sampling")]
    assert "left ≈ 1:40" in _text(progress.render([], {}, queued, 1))
    assert "left ≈ 0:50" in _text(progress.render([], {}, queued, 2))  # two at once
    running = [_Running(spec("s", "dual"), time.time())]  # started, nothing logged: 80 s
    shown = _text(progress.render(running, {"s": ("10.0.0.7 (abcd)", time.time())}, queued, 1))
    assert "left ≈ 3:00" in shown and "queued 2 · running 1 · done 2/4" in shown
    assert "10.0.0.7" in shown
    waiting = _text(progress.render(running, {}, queued, 1))  # submitted, not yet started
    assert "queued 3 · running 0" in waiting


def _text(renderable) -> str:
    buffer = io.StringIO()
    Console(file=buffer, width=200).print(renderable)
    return buffer.getvalue()


@pytest.mark.slow
def test_a_run_whose_node_is_removed_finishes_through_a_retry(
    ray_cluster, tmp_path: Path, data_dir: Path
) -> None:
    """The issue's three-node cluster: the head (no CPUs), the session's node and a spare. The
    node running the run is removed after its first epoch; Ray retries the task on the other
    node, it resumes from the folder, and the run ends as an uninterrupted run ends: the same
    metrics lines (bar timings) and the same best weights, bit for bit."""
    # Enough epochs that the node goes while the run is still on it: a killed node's worker can
    # outlive it for a moment, and a 4-epoch tiny run could end there before it dies.
    settings = [*TINY, "train.epochs=16", "train.batch_size=128"]
    straight = tmp_path / "straight"
    train(load_config("full", [*settings, "seed=0", "train.threads=1"]), straight, data_dir)
    specs = plan_runs(["full"], 1, tmp_path / "runs", settings)
    run = specs[0].folder
    ray_cluster.add_node(num_cpus=2, object_store_memory=100 * 2**20)  # where the retry goes
    ray_cluster.wait_for_nodes()
    result: dict = {}

    def drive() -> None:
        console = Console(file=io.StringIO(), width=200)
        result["report"] = train_runs(specs, 1, data_dir, "cpu", settings, console)

    driver = threading.Thread(target=drive, daemon=True)
    driver.start()
    deadline = time.monotonic() + 180
    while not (run / METRICS).exists() or not (run / METRICS).read_text().strip():
        assert time.monotonic() < deadline and driver.is_alive(), "the run did not start"
        time.sleep(0.05)
    attempt = [line for line in (run / "train.log").read_text().splitlines() if "attempt" in line]
    node_prefix = attempt[0].split("(")[1].split(")")[0]  # "attempt on IP (node id[:8]), pid"
    victim = next(n for n in ray_cluster.list_all_nodes() if n.node_id.startswith(node_prefix))
    assert victim is not ray_cluster.head_node
    epochs_then = len((run / METRICS).read_text().splitlines())
    ray_cluster.remove_node(victim, allow_graceful=False)
    driver.join(timeout=300)
    assert not driver.is_alive(), "train_runs did not return"
    report = result["report"]
    assert report.trained == ["full-0"] and not report.failed
    assert epochs_then < 16  # removed mid-run
    attempts = [line for line in (run / "train.log").read_text().splitlines() if "attempt" in line]
    assert len(attempts) == 2 and node_prefix not in attempts[1]  # retried on the other node
    assert _comparable(run) == _comparable(straight)
    ours, theirs = load_file(str(run / BEST)), load_file(str(straight / BEST))
    assert ours.keys() == theirs.keys() and all(torch.equal(ours[k], theirs[k]) for k in ours)


def _comparable(run: Path) -> list[dict]:
    return [
        {k: v for k, v in json.loads(line).items() if k != "seconds"}
        for line in (run / METRICS).read_text().splitlines()
    ]


def test_a_retry_waits_for_the_lock_of_its_dying_predecessor(tmp_path: Path) -> None:
    """wait_for_lock returns once the holder lets go, not before (here a thread of this
    process holds it for half a second through another file description)."""
    from blockmover.checkpoint import lock_run_folder
    from blockmover.experiments.cluster import wait_for_lock

    held, release = threading.Event(), threading.Event()

    def hold() -> None:
        with lock_run_folder(tmp_path):
            held.set()
            release.wait()

    holder = threading.Thread(target=hold)
    holder.start()
    held.wait()
    threading.Timer(0.5, release.set).start()
    wait_for_lock(tmp_path, timeout=30, poll=0.05)
    assert release.is_set()  # it did wait
    holder.join()
    with lock_run_folder(tmp_path):  # and the lock is free
        pass


def test_fold_runs_train_each_arm_with_its_own_settings_and_fold(
    ray_cluster, tmp_path: Path, data_dir: Path
) -> None:
    """`plan_fold_runs` (`blockmover kfold`): each arm's settings and each fold reach its run's
    config; a second call finds every run done."""
    settings = [*TINY, "train.epochs=1", "train.batch_size=512"]
    arms = {
        "plain": ("last-hidden", ["model.last_hidden_context=tanh"]),
        "paper": ("last-hidden", ["model.last_hidden_context=paper"]),
    }
    specs = plan_fold_runs(arms, 2, [0], tmp_path, settings)
    names = [spec.name for spec in specs]
    assert names == ["plain-fold0-0", "plain-fold1-0", "paper-fold0-0", "paper-fold1-0"]
    console = Console(file=io.StringIO(), width=200)
    report = train_runs(specs, 2, data_dir, "cpu", settings, console)
    assert sorted(report.trained) == sorted(names) and not report.failed
    for spec in specs:
        cfg = config_from_dict(json.loads((spec.folder / "config.json").read_text()))
        assert (cfg.train.folds, cfg.train.fold) == (2, int(spec.name[-3]))
        paper = cfg.model.last_hidden_context == LastHiddenContext.PAPER
        assert paper == spec.name.startswith("paper")
    again = train_runs(specs, 2, data_dir, "cpu", settings, console)
    assert sorted(again.reused) == sorted(names) and not again.trained
