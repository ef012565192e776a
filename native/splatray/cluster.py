"""Work spread over machines with Dask `distributed`: the renders of `python -m splatray.blender render --cluster`
and the trainings of `python -m splatray sweep --cluster`.

Dask is the scheduler, the queue, the transport and the worker pool; this module only connects to it, checks that
every worker sees the output folder, and submits tasks with a progress bar. Each task asks for one `splatray`
slot (a Dask worker resource): a worker runs one render or training at a time, with all its threads. Workers of
an existing cluster offer it with `dask worker tcp://host:8786 --resources splatray=1` (docs/distributed.md).
Dask is imported lazily: the engine and the Blender add-on work without it.
"""

from __future__ import annotations

import logging
import os
import sys
import uuid
from contextlib import contextmanager
from pathlib import Path

SLOT = "splatray"
CONNECT_SECONDS = 5  # an unreachable scheduler is reported after this long


class ClusterError(RuntimeError):
    """The cluster cannot do the job: its scheduler is unreachable, or a worker lacks the slot or the folder."""


def local_cores() -> int:
    return len(os.sched_getaffinity(0)) if hasattr(os, "sched_getaffinity") else os.cpu_count() or 1


@contextmanager
def connect(spec: str):
    """A distributed.Client for `spec`: 'local:N' starts a LocalCluster of N worker processes that split this
    machine's cores; anything else is a scheduler's address (tcp://host:8786)."""
    try:
        from distributed import Client, LocalCluster
    except ImportError:
        raise ClusterError(f"--cluster needs Dask distributed, which is not installed in {sys.executable}: "
                           "pip install -r requirements.txt (it pins dask[distributed])") from None
    if spec.startswith("local:"):
        try:
            workers = int(spec[len("local:"):])
            if workers < 1:
                raise ValueError
        except ValueError:
            raise ClusterError(f"--cluster {spec}: N in local:N must be a whole number >= 1") from None
        cluster = LocalCluster(n_workers=workers, threads_per_worker=max(1, local_cores() // workers),
                               processes=True, resources={SLOT: 1}, dashboard_address=None,
                               silence_logs=logging.CRITICAL)
        try:
            with Client(cluster) as client:
                yield client
        finally:
            cluster.close()
        return
    try:
        client = Client(spec, timeout=CONNECT_SECONDS)
    except (OSError, TimeoutError, ValueError) as error:
        raise ClusterError(f"cannot reach the Dask scheduler at {spec} (within {CONNECT_SECONDS} s): {error}") \
            from None
    with client:
        check_slots(client, spec)
        yield client


def check_slots(client, spec: str) -> None:
    workers = client.scheduler_info()["workers"]
    if not workers:
        raise ClusterError(f"the Dask scheduler at {spec} has no workers")
    if not any(SLOT in w.get("resources", {}) for w in workers.values()):
        raise ClusterError(f"no worker of the Dask scheduler at {spec} offers the '{SLOT}' resource: start the "
                           f"workers with dask worker {spec} --resources {SLOT}=1")


def check_folder(client, folder) -> None:
    """Raises ClusterError naming each worker that cannot see or write `folder` (the job's output)."""
    import splatray_dask

    folder = Path(folder).resolve()
    folder.mkdir(parents=True, exist_ok=True)
    marker = f"{splatray_dask.WRITE_PROBE}{uuid.uuid4().hex}"
    (folder / marker).write_bytes(b"")
    try:
        answers = client.run(splatray_dask.probe_folder, str(folder), marker)
    finally:
        (folder / marker).unlink()
    problems = [f"worker {address} {problem}" for address, problem in sorted(answers.items()) if problem]
    if problems:
        raise ClusterError("; ".join(problems))


def worker_threads() -> int:
    """In a task: the threads of the worker running it (its share of the machine), else all cores."""
    from distributed import get_worker
    try:
        return get_worker().state.nthreads
    except ValueError:  # not in a worker
        return 0


def run_tasks(client, function, items: list[tuple], *, key: str, retries: int, on_result, bar) -> list[tuple]:
    """Submits function(*item) for each item, each holding one slot, and calls on_result(item, result) as each
    finishes (in completion order). A task that raises is rerun up to `retries` times, and one whose worker dies
    is rerun elsewhere (Dask's allowed-failures); what still fails is returned as [(item, error)] while the rest
    finish. `bar` (a tqdm) is where errors are written as they happen."""
    from distributed import as_completed

    token = uuid.uuid4().hex[:8]
    futures = {client.submit(function, *item, key=f"{key}-{index}-{token}", retries=retries,
                             resources={SLOT: 1}, pure=False): item for index, item in enumerate(items)}
    failures = []
    for future in as_completed(futures):
        item = futures[future]
        if future.status == "error":
            error = future.exception()
            failures.append((item, error))
            bar.write(f"failed: {describe_error(error)}")
        else:
            on_result(item, future.result())
        future.release()
    return failures


def describe_error(error: BaseException) -> str:
    text = str(error).strip() or type(error).__name__
    return text if type(error).__name__ in text else f"{type(error).__name__}: {text}"
