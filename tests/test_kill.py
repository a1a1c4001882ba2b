"""kill -9 (issue 11): of `train` mid-epoch and right after an epoch's metrics line, then a resume
that ends exactly where an uninterrupted run ends; of `reproduce` on Ray, whose trainer (a Ray
worker) must not outlive it, and whose rerun finishes without retraining the finished runs. Tiny
models on the real data, one thread, so each run takes seconds."""

from __future__ import annotations

import io
import json
import signal
import subprocess
import sys
import textwrap
import time
from pathlib import Path

import pytest
import torch
from rich.console import Console
from safetensors.torch import load_file
from toys import TINY, alive, lock_holder
from typer.testing import CliRunner

from blockmover import files
from blockmover.checkpoint import BEST, LAST, METRICS, STATE, lock_run_folder
from blockmover.cli import app
from blockmover.experiments.runner import reproduce

pytestmark = pytest.mark.slow
runner = CliRunner()
EPOCHS = 3
SETTINGS = [*TINY, f"train.epochs={EPOCHS}", "train.batch_size=128", "train.threads=1"]


def _train_args(run: Path, data_dir: Path) -> list[str]:
    sets = [arg for kv in SETTINGS for arg in ("--set", kv)]
    return ["train", "--out", str(run), "--quiet", "--data-dir", str(data_dir), *sets]


@pytest.fixture(scope="module")
def straight(tmp_path_factory, data_dir) -> Path:
    """The uninterrupted run."""
    run = tmp_path_factory.mktemp("straight") / "run"
    result = runner.invoke(app, _train_args(run, data_dir))
    assert result.exit_code == 0, result.output
    return run


def _lines(run: Path) -> list[str]:
    path = run / METRICS
    return path.read_text().splitlines() if path.exists() else []


def _comparable(run: Path) -> list[dict]:
    """The metrics log without the wall-clock seconds; every line whole JSON."""
    return [{k: v for k, v in json.loads(line).items() if k != "seconds"} for line in _lines(run)]


def _start_train(run: Path, data_dir: Path) -> subprocess.Popen:
    return subprocess.Popen(
        [sys.executable, "-m", "blockmover.cli", *_train_args(run, data_dir)],
        stdout=subprocess.DEVNULL,
        stderr=subprocess.DEVNULL,
    )


def _wait_for(condition, timeout: float = 120.0, poll: float = 0.01) -> None:
    deadline = time.monotonic() + timeout
    while not condition():
        assert time.monotonic() < deadline, "timed out"
        time.sleep(poll)


def _resume_and_compare(run: Path, straight: Path, data_dir: Path) -> None:
    result = runner.invoke(app, _train_args(run, data_dir))
    assert result.exit_code == 0, result.output
    assert [r["epoch"] for r in _comparable(run)] == list(range(EPOCHS))  # no duplicate lines
    assert _comparable(run) == _comparable(straight)
    for name in (BEST, LAST):
        ours, theirs = load_file(str(run / name)), load_file(str(straight / name))
        assert ours.keys() == theirs.keys()
        assert all(torch.equal(ours[k], theirs[k]) for k in ours), name


def test_kill_mid_epoch_then_resume(tmp_path, data_dir, straight) -> None:
    run = tmp_path / "run"
    process = _start_train(run, data_dir)
    try:
        _wait_for(lambda: len(_lines(run)) >= 1 and (run / STATE).exists())
        # Into the second epoch: half the first one's time, so that a fast machine (epochs of
        # 0.13 s) is not past the last epoch when the kill lands, nor a slow one still saving.
        time.sleep(0.5 * json.loads(_lines(run)[0])["seconds"])
    finally:
        process.send_signal(signal.SIGKILL)
        process.wait()
    assert 1 <= len(_lines(run)) < EPOCHS
    _comparable(run)  # whole lines only
    _resume_and_compare(run, straight, data_dir)


def test_kill_right_after_a_metrics_line_then_resume(tmp_path, data_dir, straight) -> None:
    """Killed as soon as the second epoch's line is there: usually before that epoch's weights
    and state are saved, so the resume must redo the epoch and replace its line."""
    run = tmp_path / "run"
    process = _start_train(run, data_dir)
    try:
        _wait_for(lambda: len(_lines(run)) >= 2, poll=0.0005)
    finally:
        process.send_signal(signal.SIGKILL)
        process.wait()
    _comparable(run)
    _resume_and_compare(run, straight, data_dir)


@pytest.mark.skipif(not Path("/proc").is_dir(), reason="reads /proc to see the trainer")
def test_kill_reproduce_leaves_no_trainer_and_the_rerun_reuses(
    tmp_path, data_dir, ray_cluster
) -> None:
    """The killed driver joined the tests' Ray with --address (so the shared-folder check runs
    too): Ray ends the tasks of a driver that died, and with the worker goes the lock."""
    runs, out = tmp_path / "runs", tmp_path / "results"
    overrides = [*TINY, "train.epochs=2", "train.batch_size=128"]
    call = dict(
        seeds=2,
        out=out,
        runs=runs,
        jobs=1,
        data_dir=data_dir,
        configs=["full"],
        overrides=overrides,
    )
    script = textwrap.dedent(f"""
        import io
        from pathlib import Path
        from rich.console import Console
        from blockmover.experiments.runner import reproduce
        call = {call!r}
        call.update(out=Path(call["out"]), runs=Path(call["runs"]), data_dir=Path(call["data_dir"]))
        reproduce(**call, console=Console(file=io.StringIO()), address={ray_cluster.address!r})
    """).replace("PosixPath", "Path")
    parent = subprocess.Popen([sys.executable, "-c", script], stderr=subprocess.DEVNULL)
    second = runs / "full-1"
    try:
        # full-0 done, and full-1's trainer running (it holds the lock and wrote its pid)
        _wait_for(lambda: (lock_holder(second) or 0) not in (0, parent.pid), poll=0.05)
        trainer = lock_holder(second)
        assert trainer is not None and alive(trainer)
    finally:
        parent.send_signal(signal.SIGKILL)
        parent.wait()
    _wait_for(lambda: not alive(trainer), timeout=60.0, poll=0.05)  # no orphan trainer
    with lock_run_folder(second):  # and its lock went with it, at once
        pass
    report = reproduce(**call, console=Console(file=io.StringIO()))
    assert report.training.reused == ["full-0"] and report.training.trained == ["full-1"]
    assert not report.training.failed
    assert [json.loads(line)["epoch"] for line in _lines(second)] == [0, 1]
    assert (out / "table2.md").exists()


def test_a_write_killed_before_its_rename_is_tidied_by_the_next_lock_holder(tmp_path) -> None:
    # The writer dies by -9 between syncing its temporary file and renaming it into place.
    run = tmp_path / "run"
    run.mkdir()
    (run / LAST).write_bytes(b"old weights")
    (run / ".notes.tmp").write_text("a user's own file")  # not a name write_file gives
    # A score cache's temporary: `compare` may be writing it now, without the lock.
    cache = files._temporary(run / "eval-heldout.json")
    cache.write_text("a live write")
    script = textwrap.dedent(
        f"""
        import os, signal
        from blockmover import files
        os.replace = lambda src, dst: os.kill(os.getpid(), signal.SIGKILL)
        files.write_file({str(run / LAST)!r}, b"new weights")
        """
    )
    killed = subprocess.run([sys.executable, "-c", script], timeout=120)
    assert killed.returncode == -signal.SIGKILL
    left = sorted(p.name for p in run.iterdir())
    assert len(left) == 4 and (run / LAST).read_bytes() == b"old weights", left
    with lock_run_folder(run):
        assert sorted(p.name for p in run.iterdir()) == [cache.name, ".lock", ".notes.tmp", LAST]
