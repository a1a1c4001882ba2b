"""Bad input on the command line around run folders and configs (issue 11): damaged or crafted
run folders, numeric settings out of range, config files that are not mappings, user text that
looks like rich markup, options out of range. Each case is one line `error: ...` naming the
problem, exit status 2, and nothing written. No training: every case fails before the data
would load, except the one resume whose state does not fit the model (it needs the data)."""

from __future__ import annotations

import json
import os
import random
import shutil
import subprocess
import sys
import textwrap
from pathlib import Path

import pytest
import torch
from safetensors.torch import load_file, save_file
from test_bad_input_cli import GOOD, assert_user_error
from test_serve_live import write_untrained_run
from toys import TINY
from typer.testing import CliRunner

from blockmover.checkpoint import BEST, LOCK, STATE, lock_run_folder, read_header
from blockmover.cli import app
from blockmover.config import config_to_dict, config_yaml, load_config
from blockmover.errors import RunError

runner = CliRunner()
TRAIN_SET = [*TINY, "train.epochs=2", "train.batch_size=128"]
TINY_ARGS = [arg for kv in TRAIN_SET for arg in ("--set", kv)]


@pytest.fixture(scope="module")
def good_run(tmp_path_factory) -> Path:
    return write_untrained_run(tmp_path_factory.mktemp("good") / "run")


def _predict(run_dirs: list[Path], tmp_path: Path):
    world = tmp_path / "world.json"
    world.write_text(GOOD)
    args = ["predict", *map(str, run_dirs), "--world", str(world), "--instruction", "move it"]
    return runner.invoke(app, args)


# --- damaged and crafted weights files -------------------------------------------------------


def _rewrite(path: Path, edit) -> None:
    """Rewrite a weights file with `edit(tensors, metadata)` applied (metadata as plain values)."""
    tensors = load_file(str(path))
    _, meta = read_header(path)
    edit(tensors, meta)
    save_file(tensors, str(path), metadata={k: json.dumps(v) for k, v in meta.items()})


def _edit(edit):
    return lambda path: _rewrite(path, edit)


def _set_config(key: str, value):
    section, _, name = key.rpartition(".")

    def edit(tensors, meta):
        (meta["config"][section] if section else meta["config"])[name] = value

    return _edit(edit)


def _truncate(size):
    def damage(path: Path) -> None:
        data = path.read_bytes()
        path.write_bytes(data[: size(len(data))])

    return damage


def _bytes(data: bytes):
    return lambda path: path.write_bytes(data)


def _no_metadata(path: Path) -> None:
    save_file(load_file(str(path)), str(path))


def _drop(key: str):
    return lambda path: _rewrite(path, lambda tensors, meta: meta.pop(key))


def _raw_metadata(path: Path) -> None:
    save_file(load_file(str(path)), str(path), metadata={"config": "{not json", "vocab": "[]"})


def _as_folder(path: Path) -> None:
    path.unlink()
    path.mkdir()


def _pop_tensor(tensors, meta):
    tensors.pop(sorted(tensors)[0])


def _add_tensor(tensors, meta):
    tensors["extra.weight"] = torch.zeros(2)


rng = random.Random(0)
# (name, damage(best.safetensors), fragments of the message besides the file's path)
BAD_WEIGHTS = [
    ("truncated to half", _truncate(lambda n: n // 2), []),
    ("truncated to 100 bytes", _truncate(lambda n: 100), []),
    ("truncated to 8 bytes", _truncate(lambda n: 8), []),
    ("zero bytes", _bytes(b""), []),
    ("random bytes", _bytes(bytes(rng.getrandbits(8) for _ in range(4096))), []),
    ("a huge header length", _bytes((2**62).to_bytes(8, "little") + b"{}"), []),
    ("JSON, not safetensors", _bytes(b'{"config": {}}'), []),
    ("a folder", _as_folder, []),
    ("no metadata at all", _no_metadata, ["no config or vocab"]),
    ("no vocab", _drop("vocab"), ["no vocab"]),
    ("metadata not JSON", _raw_metadata, ["not JSON"]),
    ("config not a mapping", _edit(lambda t, m: m.update(config=5)), ["not int"]),
    ("vocab not words", _edit(lambda t, m: m.update(vocab={"a": 1})), ["not a list of words"]),
    ("epoch a string", _edit(lambda t, m: m.update(epoch="3")), ["epoch is '3'"]),
    ("unknown config key", _set_config("model.colour", 3), ["colour"]),
    ("bad choice", _set_config("loss.target", "bogus"), ["loss.target", "expectation, sampling"]),
    ("epochs 0", _set_config("train.epochs", 0), ["train.epochs cannot be 0", "1 to"]),
    ("dims of petabytes", _set_config("model.embedding_dim", 10**12), ["model.embedding_dim"]),
    (
        "dims that differ",
        _set_config("model.embedding_dim", 24),
        ["does not match", "needs [20, 24]"],
    ),
    ("wider offset MLP", _set_config("model.offset_hidden", 4096), ["does not match"]),
    ("another attention", _set_config("model.attention", "dual"), ["does not match"]),
    ("a longer vocab", _edit(lambda t, m: m["vocab"].append("zzz")), ["does not match"]),
    ("a tensor missing", _edit(_pop_tensor), ["does not match", "no tensor"]),
    ("a tensor extra", _edit(_add_tensor), ["does not match", "unexpected tensor extra.weight"]),
    ("env interpolation", _set_config("name", "${oc.env:SECRET}"), ["name holds '${'"]),
    ("interpolated size", _set_config("model.hidden_dim", "${oc.env:SECRET}"), ["hidden_dim"]),
    ("interpolated list", _set_config("model.cnn_kernel_sizes", ["${x}"]), ["cnn_kernel_sizes"]),
]


@pytest.mark.parametrize(
    ("damage", "fragments"),
    [case[1:] for case in BAD_WEIGHTS],
    ids=[case[0] for case in BAD_WEIGHTS],
)
def test_damaged_weights(good_run, tmp_path, monkeypatch, damage, fragments) -> None:
    monkeypatch.setenv("SECRET", "hunter2")
    run = tmp_path / "run"
    shutil.copytree(good_run, run)
    damage(run / BEST)
    line = assert_user_error(
        _predict([run], tmp_path),
        f"{run / BEST} is damaged or not a blockmover weights file",
        *fragments,
    )
    assert "hunter2" not in line and "Traceback" not in line


def test_a_damaged_member_of_an_ensemble_is_named(good_run, tmp_path) -> None:
    runs = [tmp_path / name for name in ("a", "b", "c")]
    for run in runs:
        shutil.copytree(good_run, run)
    _truncate(lambda n: n // 2)(runs[1] / BEST)
    line = assert_user_error(_predict(runs, tmp_path), f"{runs[1] / BEST} is damaged")
    assert str(runs[0]) not in line


def test_the_good_run_predicts(good_run, tmp_path) -> None:
    """The fixture the damaged cases start from is itself fine."""
    result = _predict([good_run], tmp_path)
    assert result.exit_code == 0, result.output


# --- resuming a damaged or crafted run folder -------------------------------------------------


class Evil:
    """Pickled with a call to os.system: `weights_only=True` must refuse to make it."""

    def __reduce__(self):
        return (os.system, ("touch PWNED",))


def _state(**fields):
    base = {"epoch": 1, "best_score": 1.0, "best_epoch": 0}
    return lambda path: torch.save({**base, **fields}, path)


def _config_json(text: str):
    return lambda folder: (folder / "config.json").write_text(text)


# (name, what to do to the folder, fragments); the folder holds config.json of this very run
BAD_RESUMES = [
    ("state.pt random bytes", {STATE: _bytes(os.urandom(2048))}, [STATE, "damaged or not"]),
    ("state.pt zero bytes", {STATE: _bytes(b"")}, [STATE, "resume state"]),
    ("state.pt half a file", {STATE: "half"}, [STATE, "resume state"]),
    (
        "state.pt calls os.system",
        {STATE: lambda p: torch.save(Evil(), p)},
        [STATE, "objects other"],
    ),
    ("state.pt a list", {STATE: lambda p: torch.save([1, 2], p)}, [STATE, "a list, not a dict"]),
    ("state.pt without epoch", {STATE: lambda p: torch.save({}, p)}, [STATE, "'epoch'"]),
    ("state.pt epoch -3", {STATE: _state(epoch=-3)}, [STATE, "epoch -3"]),
    ("config.json garbage", {"config.json": _bytes(b"{'no")}, ["config.json", "not a readable"]),
    ("config.json not UTF-8", {"config.json": _bytes(b"\xff\xfe")}, ["config.json"]),
    ("config.json a list", {"config.json": _bytes(b"[1, 2]")}, ["config.json", "not list"]),
    ("config.json missing", {"config.json": "delete"}, ["no config.json"]),
    ("config.json deep", {"config.json": _bytes(b"[" * 100_000)}, ["config.json"]),
    ("config.json secret", {"config.json": "secret"}, ["config.json", "name holds '${'"]),
    ("config.json other run", {"config.json": "other"}, ["different config"]),
    ("metrics.jsonl garbage", {"metrics.jsonl": _bytes(b'{"epoch": 0}\nnot json\n')}, ["line 2"]),
    ("metrics.jsonl a list", {"metrics.jsonl": _bytes(b"[1]\n")}, ["metrics.jsonl, line 1"]),
]


def _resumable_folder(folder: Path) -> None:
    """A folder as `train` leaves it after its first epoch, of the config TINY_ARGS give."""
    cfg = load_config("full", [*TRAIN_SET, "seed=0"])
    folder.mkdir(parents=True)
    (folder / "config.json").write_text(json.dumps(config_to_dict(cfg), indent=2))
    (folder / "config.yaml").write_text(config_yaml(cfg))
    (folder / "metrics.jsonl").write_text(json.dumps({"epoch": 0, "best": True}) + "\n")
    _state()(folder / STATE)


def _apply(folder: Path, changes: dict) -> None:
    for name, change in changes.items():
        path = folder / name
        if change == "delete":
            path.unlink()
        elif change == "half":
            path.write_bytes(path.read_bytes()[: path.stat().st_size // 2])
        elif change == "secret":
            values = json.loads(path.read_text())
            values["name"] = "${oc.env:SECRET}"
            path.write_text(json.dumps(values))
        elif change == "other":
            values = json.loads(path.read_text())
            values["model"]["attention"] = "dual"
            path.write_text(json.dumps(values))
        else:
            change(path)


@pytest.mark.parametrize(
    ("changes", "fragments"),
    [case[1:] for case in BAD_RESUMES],
    ids=[case[0] for case in BAD_RESUMES],
)
def test_bad_resume(tmp_path, monkeypatch, changes, fragments) -> None:
    monkeypatch.setenv("SECRET", "hunter2")
    monkeypatch.chdir(tmp_path)
    run = tmp_path / "run"
    _resumable_folder(run)
    _apply(run, changes)
    before = {p.name: p.read_bytes() for p in run.iterdir() if p.is_file()}
    args = ["train", "--out", str(run), "--quiet", "--data-dir", str(tmp_path / "no-data")]
    line = assert_user_error(runner.invoke(app, [*args, *TINY_ARGS]), *fragments)
    assert "hunter2" not in line and "weights_only" not in line
    after = {p.name: p.read_bytes() for p in run.iterdir() if p.is_file() and p.name != LOCK}
    assert after == before  # nothing rewritten, config.json included
    assert not (tmp_path / "PWNED").exists()


def test_a_state_that_does_not_fit_the_model_rewrites_nothing(tmp_path, data_dir) -> None:
    run = tmp_path / "run"
    _resumable_folder(run)
    _state(model={"nope": torch.zeros(1)}, criterion={}, optimizer={})(run / STATE)
    before = {p.name: p.read_bytes() for p in run.iterdir()}
    args = ["train", "--out", str(run), "--quiet", "--data-dir", str(data_dir), *TINY_ARGS]
    assert_user_error(runner.invoke(app, args), f"{run / STATE}", "does not fit this run")
    assert {p.name: p.read_bytes() for p in run.iterdir() if p.name != LOCK} == before


def test_a_symlinked_config_is_replaced_not_written_through(tmp_path, data_dir) -> None:
    """A crafted folder whose config.yaml points outside: resuming replaces the link."""
    run, outside = tmp_path / "run", tmp_path / "outside.txt"
    outside.write_text("precious\n")
    args = ["train", "--out", str(run), "--quiet", "--data-dir", str(data_dir)]
    short = [*TINY_ARGS, "--set", "train.epochs=1"]
    assert runner.invoke(app, [*args, *short]).exit_code == 0
    (run / "config.yaml").unlink()
    (run / "config.yaml").symlink_to(outside)
    result = runner.invoke(app, [*args, *TINY_ARGS])  # resume for the second epoch
    assert result.exit_code == 0, result.output
    assert outside.read_text() == "precious\n"
    assert (
        not (run / "config.yaml").is_symlink() and "epochs: 2" in (run / "config.yaml").read_text()
    )
    modes = {p.name: p.stat().st_mode & 0o777 for p in run.iterdir() if p.is_file()}
    assert len(set(modes.values())) == 1, modes  # one mode for every run file


# --- the folder's one writer ------------------------------------------------------------------


def test_a_second_writer_is_refused_naming_the_holder(tmp_path) -> None:
    run = tmp_path / "run"
    run.mkdir()
    holder = subprocess.Popen(
        [
            sys.executable,
            "-c",
            textwrap.dedent(f"""
                import sys, time
                from blockmover.checkpoint import lock_run_folder
                with lock_run_folder({str(run)!r}):
                    print("locked", flush=True)
                    time.sleep(60)
            """),
        ],
        stdout=subprocess.PIPE,
        text=True,
    )
    try:
        assert holder.stdout is not None and holder.stdout.readline().strip() == "locked"
        args = ["train", "--out", str(run), "--quiet", "--data-dir", str(tmp_path / "none")]
        assert_user_error(
            runner.invoke(app, [*args, *TINY_ARGS]),
            f"{run} is being written by another process (pid {holder.pid})",
        )
        with pytest.raises(RunError, match=f"pid {holder.pid}"), lock_run_folder(run):
            pass
    finally:
        holder.kill()  # kill -9: the kernel releases its lock
        holder.wait()
    with lock_run_folder(run):  # at once, no stale lock
        assert (run / LOCK).read_text().strip() == str(os.getpid())


# --- configs -------------------------------------------------------------------------------

# (--set items, fragments): every numeric setting is checked when the config loads
BAD_SETTINGS = [
    (["train.epochs=0"], ["train.epochs cannot be 0", "1 to 100000"]),
    (["train.epochs=-1"], ["train.epochs cannot be -1"]),
    (["train.batch_size=0"], ["train.batch_size cannot be 0", "1 to"]),
    (["train.batch_size=-32"], ["train.batch_size"]),
    (["train.lr=0"], ["train.lr cannot be 0.0", "above 0"]),
    (["train.lr=-0.001"], ["train.lr"]),
    (["train.lr=nan"], ["train.lr cannot be nan"]),
    (["train.lr=inf"], ["train.lr cannot be inf"]),
    (["train.weight_decay=-1"], ["train.weight_decay", "0 or more"]),
    (["train.clip_norm=0"], ["train.clip_norm", "above 0"]),
    (["train.local_noise=-0.1"], ["train.local_noise"]),
    (["train.global_noise=-1"], ["train.global_noise"]),
    (["train.threads=-1"], ["train.threads cannot be -1", "0 to 4096"]),
    (["model.embedding_dim=0"], ["model.embedding_dim cannot be 0", "1 to 65536"]),
    (["model.embedding_dim=1000000000000"], ["model.embedding_dim", "1 to 65536"]),
    (["model.hidden_dim=-5"], ["model.hidden_dim"]),
    (["model.block_dim=0"], ["model.block_dim"]),
    (["model.cnn_filters=0"], ["model.cnn_filters"]),
    (["model.offset_hidden=0"], ["model.offset_hidden"]),
    (["model.cnn_kernel_sizes=[]"], ["model.cnn_kernel_sizes is empty"]),
    (["model.cnn_kernel_sizes=[3,0]"], ["model.cnn_kernel_sizes", "each number must be 1 to 64"]),
    (["model.dropout=1.0"], ["model.dropout cannot be 1.0", "0 to below 1"]),
    (["model.dropout=-0.1"], ["model.dropout"]),
    (["model.board_half_extent=0"], ["model.board_half_extent", "above 0"]),
    (["model.feature_scale=-4"], ["model.feature_scale"]),
    (["model.max_words=0"], ["model.max_words"]),
    (["loss.samples=0"], ["loss.samples cannot be 0"]),
    (["loss.offset_std=0"], ["loss.offset_std", "above 0"]),
    (["loss.source_weight=-1"], ["loss.source_weight"]),
    (["loss.anneal_samples=[]"], ["loss.anneal_samples is empty"]),
    (["loss.anneal_samples=[20,0]"], ["loss.anneal_samples"]),
    (["loss.anneal_stage_epochs=0"], ["loss.anneal_stage_epochs"]),
    (["loss.anneal_expectation_epochs=-1"], ["loss.anneal_expectation_epochs"]),
    (["train.epochs=true"], ["train.epochs", "bool"]),
]


@pytest.mark.parametrize(("items", "fragments"), BAD_SETTINGS, ids=[c[0][0] for c in BAD_SETTINGS])
def test_bad_setting(tmp_path, items, fragments) -> None:
    sets = [arg for item in items for arg in ("--set", item)]
    out = tmp_path / "run"
    assert_user_error(runner.invoke(app, ["train", "--out", str(out), *sets]), *fragments)
    assert not out.exists()


# (YAML text, fragments)
BAD_CONFIG_FILES = [
    ("- 1\n- 2\n", ["a config file is a mapping", "not a list"]),
    ("just words\n", ["just words"]),
    ("train: [1, 2]\n", ["train"]),
    ("train:\n  epochs: 0\n", ["train.epochs cannot be 0"]),
    ("model:\n  attention: cnnn\n", ["model.attention", "cnn, last-hidden, dual"]),
    ("train: {epochs: 3\n", ["not valid YAML"]),
    ("[" * 5000 + "]" * 5000 + "\n", ["config"]),
]


@pytest.mark.parametrize(("text", "fragments"), BAD_CONFIG_FILES)
def test_bad_config_file(tmp_path, text, fragments) -> None:
    path = tmp_path / "mine.yaml"
    path.write_text(text)
    out = tmp_path / "run"
    result = runner.invoke(app, ["train", "--out", str(out), "--config", str(path)])
    assert_user_error(result, *fragments)
    assert not out.exists()


def test_out_names_an_existing_file(tmp_path) -> None:
    out = tmp_path / "a-file"
    out.write_text("mine\n")
    result = runner.invoke(app, ["train", "--out", str(out), *TINY_ARGS])
    assert_user_error(result, f"{out} is a file, not a run folder")
    assert out.read_text() == "mine\n"
    below = runner.invoke(app, ["train", "--out", str(out / "run"), *TINY_ARGS])
    assert_user_error(below, f"cannot create the run folder {out / 'run'}")


# --- user text that looks like markup, and options out of range ---------------------------


# (arguments with {tmp} for the test's folder, fragments that must survive verbatim)
MARKUP = [
    (["train", "--out", "{tmp}/r", "--config", "{tmp}/[/x].yaml"], ["[/x].yaml"]),
    (["train", "--out", "{tmp}/r", "--config", "[bold]nope[/bold]"], ["[bold]nope[/bold]"]),
    (["train", "--out", "{tmp}/r", "--set", "[/x]=1"], ["unknown key '[/x]'"]),
    (["train", "--out", "{tmp}/r", "--set", "train.epochs=[/x]"], ["train.epochs"]),
    (
        ["train", "--out", "{tmp}/r", "--set", "model.attention=[red]cnn"],
        ["model.attention=[red]cnn"],
    ),
    (["predict", "{tmp}/[/x]run", "--world", "{world}", "--instruction", "a"], ["[/x]run"]),
    (["predict", "{run}", "--world", "{tmp}/[/x].json", "--instruction", "a"], ["[/x].json"]),
    (["predict", "{run}", "--world", "{bad_world}", "--instruction", "a"], ["[x, y, z]"]),
    (["predict", "{run}", "--split", "[/x]"], ["--split needs --output"]),
    (["evaluate", "{run}", "--split", "[/x]", "--data-dir", "{tmp}/[/d]"], ["[/"]),
    (["render", "{tmp}/[/x]", "--curves", "{tmp}/c.png"], ["[/x]"]),
]


@pytest.mark.parametrize(("args", "fragments"), MARKUP, ids=[" ".join(c[0][:3]) for c in MARKUP])
def test_user_text_is_not_markup(good_run, tmp_path, args, fragments) -> None:
    (tmp_path / "world.json").write_text(GOOD)
    (tmp_path / "bad.json").write_text("[1]")
    values = {
        "tmp": str(tmp_path),
        "run": str(good_run),
        "world": str(tmp_path / "world.json"),
        "bad_world": str(tmp_path / "bad.json"),
    }
    result = runner.invoke(app, [a.format(**values) for a in args])
    assert_user_error(result, *fragments)


BAD_OPTIONS = [
    (["serve", "{run}", "--port", "99999"], ["--port", "1 to 65535", "99999"]),
    (["serve", "{run}", "--port", "0"], ["--port"]),
    (["serve", "{run}", "--port", "-1"], ["--port"]),
    (["reproduce", "--out", "{file}", "--runs", "{tmp}/runs"], ["--out", "is a file"]),
    (["reproduce", "--runs", "{file}", "--out", "{tmp}/out"], ["--runs", "is a file"]),
    (["reproduce", "--jobs", "0", "--runs", "{tmp}/runs"], ["--jobs"]),
    (["reproduce", "--cpus-per-run", "0", "--runs", "{tmp}/runs"], ["--cpus-per-run"]),
    (["reproduce", "--seeds", "0", "--runs", "{tmp}/runs"], ["--seeds"]),
    (["reproduce", "--configs", "ful", "--runs", "{tmp}/runs"], ["--configs: ful"]),
    (["reproduce", "--address", "nowhere", "--runs", "{tmp}/runs"], ["--address", "HOST:PORT"]),
    (["reproduce", "--address", "127.0.0.1:1", "--runs", "{tmp}/runs"], ["nothing answers"]),
    (["sweep", "full-8", "--out", "{tmp}/out", "--jobs", "0", "--runs", "{tmp}/runs"], ["--jobs"]),
    (
        ["sweep", "full-8", "--out", "{tmp}/out", "--cpus-per-run", "0", "--runs", "{tmp}/runs"],
        ["--cpus-per-run"],
    ),
    (
        ["sweep", "full-8", "--out", "{tmp}/out", "--max-epochs", "0", "--runs", "{tmp}/runs"],
        ["--max-epochs"],
    ),
    (
        [
            "sweep",
            "full-8",
            "--out",
            "{tmp}/out",
            "--address",
            "127.0.0.1:1",
            "--runs",
            "{tmp}/runs",
        ],
        ["nothing answers"],
    ),
    (["sweep", "full-8", "--out", "{tmp}/out", "--runs", "{file}"], ["--runs", "is a file"]),
    (
        ["sweep", "{tmp}/no-such.yaml", "--out", "{tmp}/out", "--runs", "{tmp}/runs"],
        ["cannot read the space file"],
    ),
]


@pytest.mark.parametrize(
    ("args", "fragments"), BAD_OPTIONS, ids=[" ".join(c[0]) for c in BAD_OPTIONS]
)
def test_bad_option(good_run, tmp_path, args, fragments) -> None:
    (tmp_path / "file").write_text("mine\n")
    values = {"tmp": str(tmp_path), "run": str(good_run), "file": str(tmp_path / "file")}
    result = runner.invoke(app, [a.format(**values) for a in args])
    assert_user_error(result, *fragments)
    assert (tmp_path / "file").read_text() == "mine\n" and not (tmp_path / "runs").exists()
