"""Ray, the engine under `reproduce` and `sweep`: one place that joins a cluster or starts one
on this machine, checks that every node sees the runs folder, and waits for a run folder's lock.

Ray is imported here, inside functions, and only the commands that run many runs call them: it
is an optional dependency (`pip install 'blockmover[ray]'`) and importing it costs a second, which
`blockmover --help` and the other commands must not pay.

A run folder is the checkpoint: a task that Ray retries after its worker or node died calls
`train()` on the same folder, which resumes after its last finished epoch. Two writers on one
folder are impossible because `train()` holds the folder's `flock`; that needs a shared
filesystem whose locks reach every node (NFSv4, Lustre, GPFS, CephFS do; docs/reproduce.md).
"""

from __future__ import annotations

import contextlib
import logging
import os
import secrets
import signal
import threading
import time
from collections.abc import Iterator, Sequence
from pathlib import Path
from typing import Any

from blockmover.checkpoint import lock_run_folder
from blockmover.errors import InputError, RunError

LOCAL_OBJECT_STORE = 256 * 2**20
"""Bytes of Ray's object store when the command starts Ray itself: runs exchange only small
dicts (the weights stay in the run folders), so Ray's default (30% of the memory) is waste."""

LOCK_WAIT = 120.0
"""Seconds a task waits for its run folder's lock before `train()` refuses the folder. A retry
can start while the worker it replaces is still dying (same machine: a second or two), and on
NFS the lock of a node that died is freed when its lease expires (90 s by default)."""


def import_ray() -> Any:
    """`ray`, or an InputError saying how to install it."""
    try:
        import ray
    except ImportError:
        raise InputError(
            "reproduce and sweep run on Ray, which is not installed here: "
            "pip install 'blockmover[ray]'"
        ) from None
    return ray


@contextlib.contextmanager
def ray_session(address: str | None = None) -> Iterator[Any]:
    """Ray for the block: the session already open in this process if there is one (tests,
    notebooks; left open), else the cluster at `address` (`auto` or HOST:PORT), else a Ray
    started here with this machine's cores, shut down at the end."""
    ray = import_ray()
    check_address(address)
    if ray.is_initialized():
        yield ray
        return
    quiet: dict[str, Any] = {"logging_level": logging.WARNING, "log_to_driver": False}
    # ray.init makes SIGTERM a bare sys.exit; the command's own handler (stop as on Ctrl-C:
    # cancel the tasks, say what finished) is put back.
    on_sigterm = signal.getsignal(signal.SIGTERM)
    try:
        if address:
            ray.init(address=address, **quiet)
        else:
            ray.init(
                address="local",  # a new Ray, even if `ray start` runs one here (--address auto)
                num_cpus=os.cpu_count() or 1,
                object_store_memory=LOCAL_OBJECT_STORE,
                include_dashboard=False,  # the command shows its own progress; docs/reproduce.md says how
                # Ray starts its workers at nice 15 so that its daemons stay responsive; here the
                # workers are the work (the subprocess trainers before them ran at 0), and at 15
                # every other process, the driver's display included, takes a core from them.
                _system_config={"worker_niceness": 0},
                **quiet,
            )
    except (ConnectionError, RuntimeError, ValueError) as err:
        where = f"--address {address}" if address else "a local Ray"
        raise InputError(f"{where}: cannot start or join Ray ({err})") from None
    if threading.current_thread() is threading.main_thread() and on_sigterm is not None:
        signal.signal(signal.SIGTERM, on_sigterm)
    try:
        yield ray
    finally:
        ray.shutdown()


def check_address(address: str | None, timeout: float = 10.0) -> None:
    """InputError unless `address` is None, `auto`, or a HOST:PORT that accepts a TCP
    connection: Ray itself keeps retrying a wrong address for many minutes before it gives up."""
    import socket

    if not address or address == "auto":
        return
    host, _, port = address.removeprefix("ray://").rpartition(":")
    if not host or not port.isdigit():
        raise InputError(f"--address takes auto or HOST:PORT (the head's GCS port), not {address}")
    try:
        socket.create_connection((host, int(port)), timeout=timeout).close()
    except OSError as err:
        raise InputError(
            f"--address {address}: nothing answers there ({err.strerror or err}); start the "
            "cluster's head with `ray start --head` and give its address (docs/reproduce.md, 'On a cluster')"
        ) from None


def cluster_cpus(ray: Any) -> float:
    """The CPUs of the live nodes (0 while a cluster has none, e.g. a head with num_cpus=0)."""
    return float(ray.cluster_resources().get("CPU", 0.0))


def node_label(ray: Any) -> str:
    """Where this task runs, for logs: the node's IP and the first characters of its id."""
    context = ray.get_runtime_context()
    return f"{ray.util.get_node_ip_address()} ({context.get_node_id()[:8]})"


def _probe(folder: str, token: str) -> tuple[str, str | None]:
    """On one node: read the driver's token file in `folder` and write this node's own. Returns
    (this node's id, None) or (id, what went wrong)."""
    import ray

    node = ray.get_runtime_context().get_node_id()
    try:
        seen = (Path(folder) / f".shared-{token}").read_text()
    except OSError as err:
        return node, f"it cannot read a file the driver wrote there ({err.strerror or err})"
    if seen != token:
        return node, "it reads another file under that name"
    try:
        (Path(folder) / f".shared-{token}-{node}").write_text(node)
    except OSError as err:
        return node, f"it cannot write there ({err.strerror or err})"
    return node, None


def check_shared(ray: Any, folders: Sequence[Path], timeout: float = 120.0) -> None:
    """InputError unless every live node of the cluster reads a file the driver writes into each
    folder, and the driver reads the file each node writes back: the run folders must be one
    filesystem for all (a node-local /tmp is the usual mistake). Nodes added later are not
    checked."""
    from ray.util.scheduling_strategies import NodeAffinitySchedulingStrategy

    probe = ray.remote(num_cpus=0, max_retries=0)(_probe)
    nodes = {n["NodeID"]: n.get("NodeManagerAddress", "?") for n in ray.nodes() if n["Alive"]}
    for folder in folders:
        folder.mkdir(parents=True, exist_ok=True)
        token = secrets.token_hex(8)
        mine = folder / f".shared-{token}"
        mine.write_text(token)
        try:
            refs = [
                probe.options(
                    scheduling_strategy=NodeAffinitySchedulingStrategy(node, soft=False)
                ).remote(str(folder), token)
                for node in nodes
            ]
            try:
                answers = ray.get(refs, timeout=timeout)
            except ray.exceptions.GetTimeoutError:
                raise InputError(
                    f"checking that every node sees {folder}: a node did not answer in "
                    f"{timeout:.0f} s"
                ) from None
            for node, problem in answers:
                if problem is None and not (folder / f".shared-{token}-{node}").exists():
                    problem = "the driver cannot see the file it wrote there"
                if problem:
                    raise InputError(
                        f"{folder} is not shared with node {nodes.get(node, '?')} "
                        f"({node[:8]}): {problem}. On a cluster the runs folder must be one "
                        "path every node mounts, on a shared filesystem with POSIX locks "
                        "(docs/reproduce.md, 'On a cluster'); give it with --runs"
                    )
        finally:
            for path in folder.glob(f".shared-{token}*"):
                path.unlink(missing_ok=True)


def wait_for_lock(folder: Path, timeout: float = LOCK_WAIT, poll: float = 1.0) -> None:
    """Return once the run folder's lock is free (or after `timeout`, leaving `train()` to name
    the holder). For a retried task whose predecessor has not quite died yet."""
    if not folder.is_dir():
        return
    deadline = time.monotonic() + timeout
    while True:
        try:
            with lock_run_folder(folder):
                return
        except RunError:
            if time.monotonic() >= deadline:
                return
            time.sleep(poll)
