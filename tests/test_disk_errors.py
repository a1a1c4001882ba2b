"""Every write survives the disk: a full, read-only or refused disk is one `error:` line naming
the file and the cause, exit 2, and no half-written file under a final name; `-` is standard
output; SIGTERM and SIGINT stop `train` with a line saying where it resumes.

`failing_disk` injects the faults without root: under one folder, `os.open` for writing refuses
(EROFS, EACCES) or `os.write` stops after N bytes (ENOSPC), as a disk does partway through a
file; `open()` for writing refuses too, so a command that bypassed `files.write_file` would
fail here with its traceback. Where the suite runs as root, real small tmpfs mounts (full, and
read-only) check the same on a real file system.
"""

from __future__ import annotations

import builtins
import errno
import io
import json
import os
import re
import shutil
import signal
import subprocess
import sys
import time
from collections.abc import Callable, Iterator
from dataclasses import dataclass, field
from pathlib import Path

import pytest
from toys import TINY, alive, lock_holder
from typer.testing import CliRunner

from blockmover.checkpoint import BEST, LAST, METRICS, STATE, save_weights
from blockmover.cli import app
from blockmover.config import load_config, save_config
from blockmover.errors import WriteError
from blockmover.files import CAUSES, write_file
from blockmover.probes import SHIPPED, read_probes, write_probes

runner = CliRunner()
EPOCHS = 2
SETTINGS = [*TINY, f"train.epochs={EPOCHS}", "train.batch_size=128", "train.threads=1"]
SETS = [arg for kv in SETTINGS for arg in ("--set", kv)]
OLD = b"the old file, whole\n"


# ---------------------------------------------------------------------------------------------
# the fault injection


@dataclass
class FailingDisk:
    """Under `root`, files opened for writing whose name holds `only` fail with `code`: at
    `os.open` (EROFS, EACCES; `os.mkdir` too), or for ENOSPC once `room` bytes are written."""

    root: Path
    code: int
    room: int = 0
    only: str = ""
    written: int = 0
    fds: set[int] = field(default_factory=set)

    def hits(self, path: object) -> bool:
        if not isinstance(path, (str, bytes, os.PathLike)):
            return False
        p = Path(os.path.abspath(os.fsdecode(path)))
        return (p == self.root or self.root in p.parents) and self.only in p.name

    def error(self, path: object) -> OSError:
        return OSError(self.code, os.strerror(self.code), os.fsdecode(path))  # type: ignore[arg-type]


@pytest.fixture
def failing_disk(monkeypatch) -> Callable[..., FailingDisk]:
    real_open, real_write, real_close = os.open, os.write, os.close
    real_mkdir, real_builtin_open = os.mkdir, builtins.open
    disks: list[FailingDisk] = []

    def disk_of(path: object) -> FailingDisk | None:
        return next((d for d in disks if d.hits(path)), None)

    def fake_open(path, flags, mode=0o777, *, dir_fd=None):
        disk = disk_of(path) if dir_fd is None else None
        if disk and flags & (os.O_WRONLY | os.O_RDWR | os.O_CREAT):
            if disk.code != errno.ENOSPC:
                raise disk.error(path)
            fd = real_open(path, flags, mode)
            disk.fds.add(fd)
            return fd
        return real_open(path, flags, mode, dir_fd=dir_fd)

    def fake_write(fd, data):
        disk = next((d for d in disks if fd in d.fds), None)
        if disk is None:
            return real_write(fd, data)
        room = disk.room - disk.written
        if room <= 0:
            raise OSError(errno.ENOSPC, os.strerror(errno.ENOSPC))
        count = real_write(fd, memoryview(data)[:room])  # a partial write, then ENOSPC
        disk.written += count
        return count

    def fake_close(fd):
        for d in disks:
            d.fds.discard(fd)
        return real_close(fd)

    def fake_mkdir(path, mode=0o777, *, dir_fd=None):
        disk = disk_of(path) if dir_fd is None else None
        if disk and disk.code != errno.ENOSPC:
            raise disk.error(path)
        return real_mkdir(path, mode, dir_fd=dir_fd)

    def fake_builtin_open(file, mode="r", *args, **kwargs):
        disk = disk_of(file)
        if disk and any(c in mode for c in "wax+"):
            raise disk.error(file)
        return real_builtin_open(file, mode, *args, **kwargs)

    monkeypatch.setattr(os, "open", fake_open)
    monkeypatch.setattr(os, "write", fake_write)
    monkeypatch.setattr(os, "close", fake_close)
    monkeypatch.setattr(os, "mkdir", fake_mkdir)
    monkeypatch.setattr(builtins, "open", fake_builtin_open)
    monkeypatch.setattr(io, "open", fake_builtin_open)

    def install(root: Path, code: int, room: int = 0, only: str = "") -> FailingDisk:
        disk = FailingDisk(Path(os.path.abspath(root)), code, room, only)
        disks.append(disk)
        return disk

    return install


FAULTS = {"ENOSPC": errno.ENOSPC, "EROFS": errno.EROFS, "EACCES": errno.EACCES}


def assert_write_error(result, path: Path, code: int, *fragments: str) -> str:
    """Exit 2 and one line `error: cannot write PATH: CAUSE...`; no traceback."""
    assert result.exit_code == 2, (result.exit_code, result.output, result.exception)
    lines = result.output.strip().splitlines()
    assert len(lines) == 1, result.output
    assert lines[0].startswith(f"error: cannot write {path}: {CAUSES[code]}"), lines[0]
    for fragment in fragments:
        assert fragment in lines[0], lines[0]
    return lines[0]


def files_in(folder: Path) -> dict[str, bytes]:
    """Every file below `folder` (temporary ones included), relative name -> bytes."""
    if not folder.exists():
        return {}
    return {str(p.relative_to(folder)): p.read_bytes() for p in folder.rglob("*") if p.is_file()}


@pytest.fixture
def out(tmp_path) -> Path:
    """The folder the faults are injected under."""
    folder = tmp_path / "disk"
    folder.mkdir()
    return folder


# ---------------------------------------------------------------------------------------------
# one tiny trained run, the reference for the resumes


def _train_args(run: Path, data_dir: Path, *extra: str) -> list[str]:
    return ["train", "--out", str(run), "--quiet", "--data-dir", str(data_dir), *SETS, *extra]


def _epochs(run: Path) -> list[int]:
    return [json.loads(line)["epoch"] for line in (run / METRICS).read_text().splitlines()]


def _comparable(run: Path) -> list[dict]:
    rows = [json.loads(line) for line in (run / METRICS).read_text().splitlines()]
    return [{k: v for k, v in r.items() if k != "seconds"} for r in rows]


@pytest.fixture(scope="module")
def trained(tmp_path_factory, data_dir) -> Path:
    """A tiny run, trained for EPOCHS epochs without a fault: `runs/full-0`."""
    run = tmp_path_factory.mktemp("trained") / "runs" / "full-0"
    result = runner.invoke(app, _train_args(run, data_dir))
    assert result.exit_code == 0, result.output
    return run


# ---------------------------------------------------------------------------------------------
# every command that writes, under every fault


def _commands(run: Path, data_dir: Path, out: Path) -> dict[str, tuple[list[str], Path]]:
    """command -> (arguments, the file it writes under `out`)."""
    data = ["--data-dir", str(data_dir)]
    dev = ["--split", "dev", *data]
    return {
        "predict --output": (
            ["predict", str(run), *dev, "--output", str(out / "p.jsonl")],
            out / "p.jsonl",
        ),  # fmt: skip
        "evaluate --errors": (
            ["evaluate", str(run), *dev, "--errors", str(out / "e.jsonl")],
            out / "e.jsonl",
        ),  # fmt: skip
        "render -o png": (
            ["render", str(run), *dev, "--index", "3", "-o", str(out / "r.png")],
            out / "r.png",
        ),  # fmt: skip
        "render -o svg": (
            ["render", str(run), *dev, "--index", "3", "-o", str(out / "r.svg")],
            out / "r.svg",
        ),  # fmt: skip
        "render --curves": (
            ["render", str(run), "--curves", "-o", str(out / "c.png")],
            out / "c.png",
        ),  # fmt: skip
        "reproduce --out": (
            [
                "reproduce",
                "--configs",
                "full",
                "--seeds",
                "1",
                "--runs",
                str(run.parent),
                "--out",
                str(out),
                *data,
                *SETS,
            ],
            out / "table1.md",
        ),  # fmt: skip
    }


COMMANDS = list(_commands(Path("r"), Path("d"), Path("o")))


# ENOSPC with and without an old file at the final name; the refusals once each.
FAULT_CASES = [("ENOSPC", False), ("ENOSPC", True), ("EROFS", False), ("EACCES", True)]


@pytest.mark.parametrize(
    ("fault", "old"), FAULT_CASES, ids=[f"{f}-{'old' if o else 'new'} file" for f, o in FAULT_CASES]
)
@pytest.mark.parametrize("command", COMMANDS)
def test_every_command_that_writes_fails_cleanly(
    tmp_path, out, data_dir, trained, failing_disk, command, fault, old
) -> None:
    """One error line naming the file and the cause; the old file untouched, or none at all;
    no temporary file left."""
    args, path = _commands(trained, data_dir, out)[command]
    if old:
        path.write_bytes(OLD)
    before = files_in(out)
    # ENOSPC partway through the file (reproduce's first table is smaller: at its first byte)
    failing_disk(out, FAULTS[fault], room=0 if command == "reproduce --out" else 4096)
    result = runner.invoke(app, args)
    assert_write_error(result, path, FAULTS[fault])
    assert files_in(out) == before


@pytest.mark.parametrize("fault", list(FAULTS))
def test_render_worst_into_a_folder_fails_cleanly(
    tmp_path, out, data_dir, trained, failing_disk, fault
) -> None:
    failing_disk(out, FAULTS[fault], room=4096)
    result = runner.invoke(
        app,
        [
            "render",
            str(trained),
            "--split",
            "dev",
            "--data-dir",
            str(data_dir),
            "--worst",
            "2",
            "-o",
            str(out / "worst"),
        ],
    )
    lines = result.output.strip().splitlines()
    assert result.exit_code == 2 and len(lines) == 1, result.output
    assert (
        lines[0].startswith(f"error: cannot write {out / 'worst'}")
        and CAUSES[FAULTS[fault]] in lines[0]
    )
    assert not [p for p in files_in(out) if not p.startswith(".")] and not files_in(out)


@pytest.mark.parametrize("fault", list(FAULTS))
def test_train_names_the_file_and_keeps_nothing_empty(
    tmp_path, out, data_dir, failing_disk, fault
) -> None:
    """A new run folder whose first file cannot be written: the error names it, and the folder,
    holding nothing, is not left behind."""
    run = out / "run"
    failing_disk(out, FAULTS[fault])
    result = runner.invoke(app, _train_args(run, data_dir))
    lines = result.output.strip().splitlines()
    assert result.exit_code == 2 and len(lines) == 1, result.output
    cause = CAUSES[FAULTS[fault]]
    if fault == "ENOSPC":
        assert_write_error(result, run / "config.yaml", errno.ENOSPC, "nothing was kept")
        assert "once there is room" in lines[0]
    else:  # refused at the folder itself
        assert lines[0] == f"error: cannot create the run folder {run}: {cause}", lines[0]
    assert files_in(out) == {} and not run.exists()


def test_the_library_writers_fail_cleanly(tmp_path, out, trained, failing_disk) -> None:
    """The writers behind the commands and scripts not run above (`sweep`'s results, the probe
    files, `scripts/ship_weights.py`'s save_weights, a config file): a WriteError naming the
    file, and the old file untouched."""
    from blockmover.experiments.sweep import load_sweep, write_results

    from_run = (trained / BEST).read_bytes()
    space = tmp_path / "space.yaml"
    space.write_text(
        "base: full\nspace:\n  train.lr: loguniform(1e-4, 3e-3)\ntrials: 2\n"
        "metric: combined\nmax_epochs: 2\n"
    )
    cases: dict[str, Callable[[], object]] = {
        "trials.json": lambda: write_results(load_sweep(space), [], None, out, 1),
        "probes.jsonl": lambda: write_probes(read_probes(SHIPPED)[:5], out / "probes.jsonl"),
        "best.safetensors": lambda: save_weights(out / "best.safetensors", _Weights(), {}),
        "config.yaml": lambda: save_config(load_config("full"), out / "config.yaml"),
        "raw.bin": lambda: write_file(out / "raw.bin", from_run),
    }
    for name in cases:
        (out / name).write_bytes(OLD)
    before = files_in(out)
    for code in FAULTS.values():
        disk = failing_disk(out, code, room=100)
        for name, write in cases.items():
            disk.written = 0
            with pytest.raises(WriteError) as caught:
                write()
            assert str(caught.value) == f"cannot write {out / name}: {CAUSES[code]}"
            assert caught.value.code == code
        disk.root = tmp_path / "elsewhere"  # this fault off
    assert files_in(out) == before


def test_the_causes_of_a_real_file_system_in_plain_words(tmp_path) -> None:
    """Refusals any user can meet without a full disk: a folder at the file's name, a name
    too long, a file where a folder should be; each a WriteError naming the path."""
    (tmp_path / "folder").mkdir()
    (tmp_path / "file").write_text("x")
    cases = {
        tmp_path / "folder": "a folder is there where a file was expected",
        tmp_path / ("n" * 300 + ".jsonl"): "the name is too long for the file system",
        tmp_path / "file" / "x.jsonl": "a file is there where a folder was expected",
    }
    for path, cause in cases.items():
        with pytest.raises(WriteError) as caught:
            write_file(path, "{}\n")
        assert str(caught.value) == f"cannot write {path}: {cause}"
    assert sorted(os.listdir(tmp_path)) == ["file", "folder"] and os.listdir(tmp_path / "folder") == []  # fmt: skip


class _Weights:
    def state_dict(self) -> dict:
        import torch

        return {"w": torch.zeros(1000)}


# ---------------------------------------------------------------------------------------------
# the table, row by row


def test_row_train_with_room_for_the_weights_but_not_the_state(
    tmp_path, out, data_dir, trained, failing_disk
) -> None:
    """The error names state.pt and where the run resumes; nothing half-written under a final
    name; the folder copied to a disk with room resumes to the end, every epoch once, with the
    numbers of the run that had room."""
    run = out / "run"
    failing_disk(out, errno.ENOSPC, room=(trained / STATE).stat().st_size // 2, only=STATE)
    result = runner.invoke(app, _train_args(run, data_dir))
    assert_write_error(
        result,
        run / STATE,
        errno.ENOSPC,
        "no epoch finished yet",
        "resumes from epoch 0",
        "once there is room",
    )
    assert not (run / STATE).exists() and not [p for p in os.listdir(run) if p.endswith(".tmp")]
    assert (run / LAST).read_bytes() != b""  # the weights had room and are whole
    copy = tmp_path / "roomy" / "run"
    shutil.copytree(run, copy)
    result = runner.invoke(app, _train_args(copy, data_dir))
    assert result.exit_code == 0, result.output
    assert _epochs(copy) == list(range(EPOCHS))
    assert _comparable(copy) == _comparable(trained)


# The two full-disk rows: a 4,096-byte truncated predictions file, an empty picture.
FULL_DISK_ROWS = {
    "predict --split test --output F": (["predict", "--split", "test", "--output"], "F", 4096),
    "render -o F.png": (["render", "--split", "dev", "-o"], "F.png", 0),
}


@pytest.mark.parametrize("row", list(FULL_DISK_ROWS))
def test_row_a_full_disk_leaves_no_part_of_a_file(
    tmp_path, out, data_dir, trained, failing_disk, row
) -> None:
    args, name, room = FULL_DISK_ROWS[row]
    failing_disk(out, errno.ENOSPC, room=room)
    path = out / name
    result = runner.invoke(app, [*args, str(path), str(trained), "--data-dir", str(data_dir)])
    assert_write_error(result, path, errno.ENOSPC)
    assert files_in(out) == {}


@pytest.mark.parametrize("command", ["predict --output", "render -o png", "evaluate --errors"])
def test_row_a_read_only_file_system(
    tmp_path, out, data_dir, trained, failing_disk, command
) -> None:
    args, path = _commands(trained, data_dir, out)[command]
    failing_disk(out, errno.EROFS)
    assert_write_error(runner.invoke(app, args), path, errno.EROFS)
    assert files_in(out) == {}


def test_row_dash_is_standard_output(tmp_path, data_dir, trained, monkeypatch) -> None:
    """`predict --output -` writes the predictions to stdout and no file named `-`;
    `evaluate --errors -` too, its table then going to stderr so that stdout stays JSON lines,
    the metrics line last."""
    monkeypatch.chdir(tmp_path)
    dev = ["--split", "dev", "--data-dir", str(data_dir)]
    result = runner.invoke(app, ["predict", str(trained), *dev, "--output", "-"])
    assert result.exit_code == 0, result.output
    rows = [json.loads(line) for line in result.stdout.splitlines()]
    assert len(rows) == 360 and {"scene", "start", "note", "source", "target"} <= rows[0].keys()
    assert "to standard output" in result.stderr
    assert os.listdir(tmp_path) == []
    result = runner.invoke(app, ["evaluate", str(trained), *dev, "--errors", "-"])
    assert result.exit_code == 0, result.output
    rows = [json.loads(line) for line in result.stdout.splitlines()]
    assert len(rows) == 361 and "target_error" in rows[0] and "source_acc" in rows[-1]
    assert "dev split" in result.stderr and os.listdir(tmp_path) == []


def _cli(*args: str) -> list[str]:
    return [sys.executable, "-m", "blockmover.cli", *args]


def test_a_closed_pipe_on_standard_output_ends_quietly(data_dir, trained) -> None:
    """The reader is gone before the predictions come: exit 141 (as a tool killed by
    SIGPIPE), nothing on stderr but the command's own progress, no traceback."""
    process = subprocess.Popen(
        _cli(
            "predict", str(trained), "--split", "dev", "--data-dir", str(data_dir), "--output", "-"
        ),
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
    )
    assert process.stdout is not None
    process.stdout.close()
    _, stderr = process.communicate(timeout=300)
    assert process.returncode == 128 + signal.SIGPIPE, stderr.decode()
    assert b"Traceback" not in stderr and b"error" not in stderr, stderr.decode()


def _wait_for(condition: Callable[[], bool], timeout: float = 300.0) -> None:
    deadline = time.monotonic() + timeout
    while not condition():
        assert time.monotonic() < deadline, "timed out"
        time.sleep(0.02)


def _stopped_line(line: str, run: Path, name: str, epochs: int) -> int:
    """The epochs finished, from the one line a stopped `train` prints."""
    found = re.fullmatch(
        rf"stopped by {name}: {re.escape(str(run))} is whole, (\d) of {epochs} epochs finished: "
        r"run the same command again and it resumes from epoch (\d)",
        line,
    )
    assert found and found[1] == found[2], line
    return int(found[1])


@pytest.mark.parametrize("signum", [signal.SIGTERM, signal.SIGINT], ids=["SIGTERM", "SIGINT"])
def test_row_a_signal_stops_train_saying_where_it_resumes(
    tmp_path, data_dir, trained, monkeypatch, signum
) -> None:
    """The signal comes right after the first epoch's state is saved: exit 128 + signum (143,
    130), one line saying 1 epoch finished and where the run resumes, and the resume ends with
    the numbers of the run never stopped. (The subprocess tests of `reproduce` and `sweep`
    below show the same handler in a real process.)"""
    import blockmover.train

    save_state = blockmover.train.save_state

    def save_then_interrupt(path: Path, state: dict) -> None:
        save_state(path, state)
        os.kill(os.getpid(), signum)

    monkeypatch.setattr(blockmover.train, "save_state", save_then_interrupt)
    run = tmp_path / "run"
    result = runner.invoke(app, _train_args(run, data_dir))
    assert result.exit_code == 128 + signum, result.output
    lines = result.output.strip().splitlines()
    name = signal.Signals(signum).name
    assert len(lines) == 1 and _stopped_line(lines[0], run, name, EPOCHS) == 1
    monkeypatch.setattr(blockmover.train, "save_state", save_state)
    result = runner.invoke(app, _train_args(run, data_dir))
    assert result.exit_code == 0, result.output
    assert _comparable(run) == _comparable(trained)


# ---------------------------------------------------------------------------------------------
# real file systems (root only: a tmpfs mount)


@pytest.fixture
def tmpfs(tmp_path) -> Iterator[Callable[..., Path]]:
    """`mount(size)` -> a fresh tmpfs of `size` (bytes, rounded up to pages); `ro(point)`
    remounts one read-only. Skipped without root, or where mounting is not allowed."""
    if os.geteuid() != 0:
        pytest.skip("mounting a tmpfs needs root")
    points: list[Path] = []

    def mount(size: int) -> Path:
        point = tmp_path / f"tmpfs{len(points)}"
        point.mkdir()
        done = subprocess.run(
            ["mount", "-t", "tmpfs", "-o", f"size={size}", "tmpfs", str(point)],
            capture_output=True,
            text=True,
        )
        if done.returncode != 0:
            pytest.skip(f"cannot mount a tmpfs here: {done.stderr.strip()}")
        points.append(point)
        return point

    yield mount
    for point in reversed(points):
        subprocess.run(["umount", "-l", str(point)], check=False)


def _read_only(point: Path) -> None:
    subprocess.run(["mount", "-o", "remount,ro", str(point)], check=True)


def _pages(size: int) -> int:
    return -(-size // 4096)


def test_tmpfs_train_on_a_disk_too_small_for_the_next_state(
    tmp_path, data_dir, trained, tmpfs
) -> None:
    """On a tmpfs with room for one epoch's files and the next epoch's new weights but not the
    next state.pt (written beside the old one until the rename): the error names state.pt and
    says the run resumes from epoch 1; the folder copied to a disk with room resumes to the end
    with every epoch once, and the numbers of the run that had room."""
    names = [".lock", "config.yaml", "config.json", "vocab.json", "provenance.json", METRICS]
    sizes = {n: _pages((trained / n).stat().st_size) for n in [*names, BEST, LAST, STATE]}
    assert sizes[STATE] - sizes[LAST] > 8
    free = (sizes[LAST] + sizes[STATE]) // 2  # pages left after the first epoch
    point = tmpfs(4096 * (sum(sizes.values()) + free))
    run = point / "run"
    result = runner.invoke(app, _train_args(run, data_dir))
    assert_write_error(
        result, run / STATE, errno.ENOSPC, f"1 of {EPOCHS} epochs finished", "resumes from epoch 1"
    )
    assert not [p for p in os.listdir(run) if p.endswith(".tmp")]
    copy = tmp_path / "roomy"
    shutil.copytree(run, copy)
    result = runner.invoke(app, _train_args(copy, data_dir))
    assert result.exit_code == 0, result.output
    assert _epochs(copy) == list(range(EPOCHS)) and _comparable(copy) == _comparable(trained)


@pytest.mark.parametrize("read_only", [False, True], ids=["64 KiB full", "read-only"])
@pytest.mark.parametrize("command", ["predict --output", "evaluate --errors", "render -o png"])
def test_tmpfs_outputs_on_a_full_or_read_only_disk(
    data_dir, trained, tmpfs, command, read_only
) -> None:
    """One error line; the old file untouched (read-only), or no file (full: 64 KiB, with a
    filler leaving 8 KiB free, as the predictions and the picture are larger)."""
    point = tmpfs(64 * 1024)
    args, path = _commands(trained, data_dir, point)[command]
    if read_only:
        path.write_bytes(OLD)
        _read_only(point)
    else:
        (point / "filler").write_bytes(b"\0" * 56 * 1024)
    before = files_in(point)
    result = runner.invoke(app, args)
    assert_write_error(result, path, errno.EROFS if read_only else errno.ENOSPC)
    assert files_in(point) == before


# ---------------------------------------------------------------------------------------------
# reproduce and sweep on Ray: SIGTERM stops them as Ctrl-C does


def _terminate_once_training(
    command: list[str], folder: Callable[[], Path | None]
) -> tuple[int, str, int]:
    """Start `command`, SIGTERM it once the run folder `folder()` names holds its first epoch;
    (exit status, stderr, the trainer's pid)."""
    process = subprocess.Popen(
        command, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True
    )
    trainer = 0
    try:

        def training() -> bool:
            run = folder()
            return process.poll() is not None or (
                run is not None
                and (run / METRICS).exists()
                and (lock_holder(run) or 0) not in (0, process.pid)
            )

        _wait_for(training)
        run = folder()
        trainer = (lock_holder(run) or 0) if run is not None else 0
    finally:
        process.send_signal(signal.SIGTERM)
        _, stderr = process.communicate(timeout=180)
    return process.returncode, stderr, trainer


@pytest.mark.slow
@pytest.mark.skipif(not Path("/proc").is_dir(), reason="reads /proc to see the trainer")
def test_sigterm_stops_reproduce_and_cancels_its_runs(tmp_path, data_dir, ray_cluster) -> None:
    runs = tmp_path / "runs"
    status, stderr, trainer = _terminate_once_training(
        _cli(
            "reproduce",
            "--configs",
            "full",
            "--seeds",
            "2",
            "--jobs",
            "1",
            "--runs",
            str(runs),
            "--out",
            str(tmp_path / "out"),
            "--data-dir",
            str(data_dir),
            "--address",
            ray_cluster.address,
            *SETS,
            "--set",
            "train.epochs=50",
        ),
        lambda: runs / "full-0",
    )
    assert status == 128 + signal.SIGTERM, stderr
    assert stderr.strip().splitlines()[-1] == (
        "stopped by SIGTERM: 0 of 2 runs finished; full-0 stopped at their last finished "
        "epoch: run the same command again to resume and train the rest"
    ), stderr
    _wait_for(lambda: not alive(trainer), timeout=60.0)  # its Ray task was cancelled
    assert not [p for p in os.listdir(runs / "full-0") if p.endswith(".tmp")]


@pytest.mark.slow
@pytest.mark.skipif(not Path("/proc").is_dir(), reason="reads /proc to see the trainer")
def test_sigterm_stops_a_sweep_and_writes_what_ended(tmp_path, data_dir, ray_cluster) -> None:
    (tmp_path / "tiny.yaml").write_text(
        "model: {embedding_dim: 16, hidden_dim: 16, block_dim: 8, cnn_filters: 4, "
        "offset_hidden: 8}\ntrain: {batch_size: 128}\n"
    )
    space = tmp_path / "space.yaml"
    space.write_text(
        "base: tiny.yaml\nspace:\n  train.lr: loguniform(1e-4, 1e-2)\ntrials: 2\n"
        "max_epochs: 50\ngrace_epochs: 40\n"
    )
    runs, out = tmp_path / "runs", tmp_path / "out"

    def first_trial() -> Path | None:
        folders = sorted(runs.glob("space-*")) if runs.exists() else []
        return folders[0] if folders else None

    status, stderr, trainer = _terminate_once_training(
        _cli(
            "sweep",
            str(space),
            "--jobs",
            "1",
            "--runs",
            str(runs),
            "--out",
            str(out),
            "--data-dir",
            str(data_dir),
            "--address",
            ray_cluster.address,
        ),
        first_trial,
    )
    assert status == 128 + signal.SIGTERM, stderr
    last = stderr.strip().splitlines()[-1]
    assert last.startswith("stopped by SIGTERM: 0 of 2 trials ended, 1 stopped with their run "), (
        last
    )
    assert "blockmover train --config RUN/config.yaml --out RUN" in last
    trials = json.loads((out / "trials.json").read_text())["trials"]
    assert [t["status"] for t in trials] == ["interrupted"] and trials[0]["epochs"] >= 1
    _wait_for(lambda: not alive(trainer), timeout=60.0)
    run = Path(trials[0]["folder"])
    result = runner.invoke(  # the stopped trial finishes as its note says
        app,
        [
            "train",
            "--config",
            str(run / "config.yaml"),
            "--out",
            str(run),
            "--quiet",
            "--data-dir",
            str(data_dir),
            "--set",
            "train.epochs=" + str(trials[0]["epochs"] + 1),
        ],
    )
    assert result.exit_code == 0, result.output
    assert _epochs(run) == list(range(trials[0]["epochs"] + 1))
