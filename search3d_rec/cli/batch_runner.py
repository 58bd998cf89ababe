"""Where a batch's recordings run: in this process, or on Ray actors (one encoder each), with progress.

Progress shows one overall bar (recordings done / total, ETA) and one line per worker: the recording it is
on, its current pipeline stage and its memory.
"""

from __future__ import annotations

import os
import threading
from contextlib import contextmanager

from search3d_rec.cli.batch_worker import Job, Worker, take_over_memory_marker


class _Display:
    """rich progress: an overall bar plus a status line per worker (nothing when quiet)."""

    def __init__(self, total: int, workers: int, quiet: bool) -> None:
        self._rich = None
        if quiet or not total:
            return
        from rich.progress import BarColumn, MofNCompleteColumn, Progress, TextColumn, TimeRemainingColumn

        self._rich = Progress(
            TextColumn("{task.description}"),
            BarColumn(),
            MofNCompleteColumn(),
            TextColumn("ETA"),
            TimeRemainingColumn(),
            transient=True,
        )
        self._overall = self._rich.add_task("recordings", total=total)
        self._workers = [self._rich.add_task(f"  worker {i}: starting", total=None) for i in range(workers)]

    @contextmanager
    def shown(self):
        if self._rich is None:
            yield self
            return
        with self._rich:
            yield self

    def done(self, row: dict) -> None:
        if self._rich is not None:
            self._rich.advance(self._overall)
            self._rich.console.print(f"{row['name']}: {row['status']} ({row.get('seconds', 0):.1f} s)")

    def worker(self, i: int, name: str, stage: str, rss_mb: float) -> None:
        if self._rich is not None and i < len(self._workers):
            text = f"  worker {i}: {name} · {stage}" if name else f"  worker {i}: idle"
            self._rich.update(self._workers[i], description=f"{text} · {rss_mb:.0f} MB")


def run_in_process(jobs: list[Job], worker: Worker, quiet: bool = False) -> list[dict]:
    """One recording after another in this process (no Ray)."""
    rows: list[dict] = []
    display = _Display(len(jobs), 1, quiet)
    stop = threading.Event()

    def poll() -> None:
        while not stop.wait(0.5):
            display.worker(0, *worker.status())

    with display.shown():
        threading.Thread(target=poll, daemon=True).start()
        try:
            for job in jobs:
                rows.append(worker.process(job))
                display.done(rows[-1])
        except KeyboardInterrupt as interrupt:  # keeps its kind: Ctrl-C or SIGTERM (Terminated)
            raise type(interrupt)(rows) from None
        finally:
            stop.set()
    return rows


def _package_path() -> str:
    """PYTHONPATH for local Ray workers: where this package (and loaders/, recorders/) are imported from."""
    import search3d_rec

    root = os.path.dirname(os.path.dirname(os.path.abspath(search3d_rec.__file__)))
    return os.pathsep.join(p for p in (root, os.environ.get("PYTHONPATH", "")) if p)


LOOPBACK_ENV = (
    "RAY_ENABLE_WINDOWS_OR_OSX_CLUSTER"  # "0": Ray's single-machine mode, every server on 127.0.0.1
)


@contextmanager
def ray_session(address: str | None, workers: int | None):
    """A local Ray for this batch (loopback only, no dashboard; shut down after) or a connection to `address`.

    Ray turns a node address of 127.0.0.1 into the machine's routable one unless it runs in its
    single-machine mode, which binds the GCS, raylets and workers to 127.0.0.1; the local cluster uses it
    (also when Ray was imported before, hence the constant as well as the environment of its processes).
    """
    previous = os.environ.get(LOOPBACK_ENV)
    if address is None:
        os.environ[LOOPBACK_ENV] = "0"
    import ray
    from ray._private import ray_constants

    cluster_mode = ray_constants.ENABLE_RAY_CLUSTER
    try:
        if address is None:
            ray_constants.ENABLE_RAY_CLUSTER = False
            ray.init(
                num_cpus=workers or os.cpu_count(),
                include_dashboard=False,
                log_to_driver=False,
                logging_level="ERROR",
                runtime_env={"env_vars": {"PYTHONPATH": _package_path()}},
            )
        else:
            ray.init(address=address, log_to_driver=False, logging_level="ERROR")
        yield ray
    finally:
        ray.shutdown()
        ray_constants.ENABLE_RAY_CLUSTER = cluster_mode
        if previous is None:
            os.environ.pop(LOOPBACK_ENV, None)
        else:
            os.environ[LOOPBACK_ENV] = previous


def run_on_ray(
    jobs: list[Job],
    config: dict,
    queries: list[str],
    *,
    workers: int | None,
    address: str | None,
    memory_gb: float,
    quiet: bool = False,
) -> list[dict]:
    """Recordings on Ray actors: each actor loads the encoder once and takes the next recording when done."""
    if not jobs:
        return []
    rows: list[dict] = []
    with ray_session(address, workers) as ray:
        cpus = int(ray.cluster_resources().get("CPU", 1))
        n = max(1, min(workers or cpus, len(jobs)))
        memory = ray.cluster_resources().get("memory", 0)
        if memory_gb and memory and n * memory_gb * 2**30 > memory:
            n = max(1, int(memory // (memory_gb * 2**30)))  # never ask for more memory than the cluster has
        actor_cls = ray.remote(Worker).options(
            num_cpus=1,
            memory=int(memory_gb * 2**30) if memory_gb else None,
            max_concurrency=2,
            max_restarts=0,
        )

        def start():
            return actor_cls.remote(config, queries, memory_gb * 1024 if memory_gb else None)

        actors = [start() for _ in range(n)]
        pending, running = list(jobs), {}
        display = _Display(len(jobs), n, quiet)

        def submit(i: int) -> None:
            job = pending.pop(0)
            running[actors[i].process.remote(job)] = (i, job)

        try:
            with display.shown():
                for i in range(min(n, len(pending))):
                    submit(i)
                while running:
                    done, _ = ray.wait(list(running), num_returns=1, timeout=0.5)
                    _poll_status(ray, actors, display)
                    for ref in done:
                        i, job = running.pop(ref)
                        rows.append(_result(ray, ref, job))
                        rows[-1]["ray_address"] = ray.get_runtime_context().gcs_address
                        if rows[-1].get("worker_died"):
                            actors[i] = start()
                        display.done(rows[-1])
                        if pending:
                            submit(i)
        except KeyboardInterrupt as interrupt:
            for actor in actors:
                ray.kill(actor)
            raise type(interrupt)(rows) from None
    return rows


def _result(ray, ref, job: Job) -> dict:
    """The worker's result row, or one made here when the worker process died on the recording: over the
    memory bound (the marker its watchdog left, or Ray's own memory monitor) or a crash."""
    try:
        return ray.get(ref)
    except ray.exceptions.OutOfMemoryError:
        return {
            "name": job.name,
            "input": job.input,
            "status": "over memory",
            "worker_died": True,
            "message": "Ray stopped the worker: the node ran low on memory; use fewer --workers or more memory",
        }
    except ray.exceptions.RayActorError:
        over = take_over_memory_marker(job)
        return {
            "name": job.name,
            "input": job.input,
            "status": "over memory" if over else "error",
            "worker_died": True,
            "message": over or "the worker process died on it (a crash; see the Ray worker logs)",
        }
    except ray.exceptions.RayError as err:
        return {
            "name": job.name,
            "input": job.input,
            "status": "error",
            "message": f"{type(err).__name__}: {' '.join(str(err).split())[:300]}",
        }


def _poll_status(ray, actors, display: _Display) -> None:
    if display._rich is None:
        return
    refs = [a.status.remote() for a in actors]
    try:
        ready, _ = ray.wait(refs, num_returns=len(refs), timeout=0.2)
        for i, ref in enumerate(refs):
            if ref in ready:
                display.worker(i, *ray.get(ref))
    except ray.exceptions.RayError:
        pass
