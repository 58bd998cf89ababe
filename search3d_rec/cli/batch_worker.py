"""One recording of a batch: open it, run the pipeline, write `<name>.s3d` (+ `.rrd`) atomically.

`Worker` holds one encoder for all the recordings it processes (loaded once), reports the stage it is in,
its peak memory per recording and CPU seconds per stage, and turns every failure into a result line:
bad input (InputError), over memory or internal error, so one bad recording never stops the others.

Memory bound: a watchdog reads the process's peak resident memory (VmHWM, reset per recording, so a short
spike is not missed between samples). Above the bound a Ray worker leaves a marker beside the outputs and
exits at once (the driver reports the recording and starts a fresh worker); in process, where exiting would
end the batch, the recording is stopped at its next pipeline event instead.
"""

from __future__ import annotations

import contextlib
import ctypes
import dataclasses
import gc
import glob
import hashlib
import json
import os
import re
import threading
import time
from dataclasses import dataclass, field
from pathlib import Path

from search3d_rec import interrupts
from search3d_rec.errors import InputError
from search3d_rec.scenefile import read_header

FINGERPRINT_KEY = "batch_fingerprint"
WATCH_SECONDS = 0.2  # watchdog sampling period
OVER_MEMORY_EXIT = 137  # a worker's exit status above the bound (as after SIGKILL by an OOM killer)


class MemoryLimitExceeded(Exception):
    """A recording took its worker above --worker-memory."""


@dataclass
class Job:
    input: str  # path or spec, as `run` accepts it (paths made absolute by the driver)
    name: str  # output stem
    out_dir: str
    fingerprint: str
    record: bool = False
    loader: str | None = None
    options: dict = field(default_factory=dict)
    poses: str = "input"

    @property
    def scene_path(self) -> str:
        return os.path.join(self.out_dir, f"{self.name}.s3d")

    @property
    def rrd_path(self) -> str:
        return os.path.join(self.out_dir, f"{self.name}.rrd")

    @property
    def over_memory_path(self) -> str:
        """Marker a worker stopped above the memory bound leaves for the driver (peak and bound, MB)."""
        return os.path.join(self.out_dir, f".{self.name}.over-memory")


def expand_inputs(patterns: list[str]) -> tuple[list[str], list[str]]:
    """(inputs, patterns that matched nothing). Globs are expanded (sorted); specs such as `synthetic:...`
    and existing paths pass as they are."""
    found, missing = [], []
    for pattern in patterns:
        if ":" in pattern.split("/")[0] and not os.path.exists(pattern):  # a loader spec, not a path
            found.append(pattern)
        elif glob.has_magic(pattern):
            hits = sorted(glob.glob(pattern))
            (found.extend(hits) if hits else missing.append(pattern))
        else:
            found.append(os.path.abspath(pattern) if os.path.exists(pattern) else pattern)
    return list(dict.fromkeys(found)), missing


def output_name(source: str, taken: set[str]) -> str:
    """A file-system-safe output stem for an input (`log.mcap` → `log`), unique among `taken`."""
    if os.path.exists(source):
        path = Path(source.rstrip("/"))
        stem = path.name if path.is_dir() else path.stem
    else:
        stem = source
    stem = re.sub(r"[^A-Za-z0-9._-]+", "_", stem).strip("._") or "recording"
    name, k = stem, 2
    while name in taken:
        name, k = f"{stem}-{k}", k + 1
    taken.add(name)
    return name


def input_fingerprint(source: str, settings: dict) -> str:
    """sha256 over the input's identity (size + mtime of every file, or the spec text) and the settings
    (pipeline config, encoder, loader options) that shape the scene file."""
    digest = hashlib.sha256(json.dumps(settings, sort_keys=True, default=str).encode())
    if os.path.isdir(source):
        for root, dirs, files in os.walk(source):
            dirs.sort()
            for name in sorted(files):
                st = os.stat(os.path.join(root, name))
                digest.update(
                    f"{os.path.relpath(os.path.join(root, name), source)}:{st.st_size}:{st.st_mtime_ns};".encode()
                )
    elif os.path.exists(source):
        st = os.stat(source)
        digest.update(f"{st.st_size}:{st.st_mtime_ns}".encode())
    else:
        digest.update(source.encode())
    return digest.hexdigest()


def is_done(job: Job) -> bool:
    """The output exists, is a readable scene file and carries this job's fingerprint (and the .rrd too
    when recording)."""
    if not os.path.isfile(job.scene_path) or (job.record and not os.path.isfile(job.rrd_path)):
        return False
    try:
        return read_header(job.scene_path).get("provenance", {}).get(FINGERPRINT_KEY) == job.fingerprint
    except InputError:
        return False


def rss_mb() -> float:
    """Resident memory of this process now, MB."""
    import psutil

    return psutil.Process().memory_info().rss / 2**20


def peak_rss_mb() -> float:
    """Peak resident memory since the last `reset_peak` (Linux VmHWM; elsewhere the current RSS), MB."""
    try:
        with open("/proc/self/status") as f:
            for line in f:
                if line.startswith("VmHWM:"):
                    return int(line.split()[1]) / 1024
    except OSError:
        pass
    return rss_mb()


def reset_peak() -> None:
    """Start a new peak-memory measurement at the current RSS (Linux ≥ 4.0; silently not elsewhere)."""
    try:
        with open("/proc/self/clear_refs", "w") as f:
            f.write("5")
    except OSError:
        pass


def release_memory() -> None:
    """Collect garbage and hand freed heap pages back to the system (glibc keeps them otherwise), so one
    large recording does not count against the next one's memory bound."""
    gc.collect()
    try:
        ctypes.CDLL("libc.so.6").malloc_trim(0)
    except (OSError, AttributeError):
        pass


def over_memory_message(peak_mb: float, limit_mb: float) -> str:
    return (
        f"stopped above --worker-memory {limit_mb / 1024:g} GB (peak {peak_mb:.0f} MB); "
        "rerun it with a larger --worker-memory"
    )


def take_over_memory_marker(job: Job) -> str | None:
    """The over-memory message a stopped worker left for `job` (the marker is removed), or None."""
    try:
        with open(job.over_memory_path) as f:
            info = json.load(f)
        os.unlink(job.over_memory_path)
        return over_memory_message(float(info["peak_mb"]), float(info["limit_mb"]))
    except (OSError, ValueError, KeyError, TypeError):
        return None


class _StageRecorder:
    """Forwards every event to the real recorder; `on_stage` also notes CPU seconds per stage."""

    # The pipeline reports stages 2 and 3 together (after both ran), so their CPU time is one entry.
    STAGES = {
        1: "1 geometry",
        2: "2-3 objects + segments",
        3: "2-3 objects + segments",
        4: "4 object features",
        5: "5 segment features",
        6: "6 scene file/search",
    }

    def __init__(self, inner, worker: Worker) -> None:
        self._inner = inner
        self._worker = worker
        self._cpu = time.process_time()
        self.stage_cpu: dict[str, float] = {}

    def on_stage(self, stage: int, name: str, seconds: float, counts: dict) -> None:
        now = time.process_time()
        key = self.STAGES.get(stage, name)
        self.stage_cpu[key] = self.stage_cpu.get(key, 0.0) + now - self._cpu
        self._cpu = now
        self._worker.stage = self.STAGES.get(stage + 1, "writing")
        self._worker.check_memory()
        self._inner.on_stage(stage, name, seconds, counts)

    def __getattr__(self, name: str):
        """Every other event is forwarded too, after the worker checked its memory bound."""
        attr = getattr(self._inner, name)
        if not name.startswith("on_") or not callable(attr):
            return attr

        def checked(*args, **kwargs):
            self._worker.check_memory()
            return attr(*args, **kwargs)

        return checked


class Worker:
    """Processes jobs with one encoder; `stage` and `memory_mb` are read by the progress display.

    `memory_limit_mb` bounds the process's memory per recording (None: unbounded); `exit_on_limit` says
    how a recording above it is stopped: the process exits (a Ray worker) or the recording raises
    `MemoryLimitExceeded` at its next pipeline event (in process). `encoder` reuses one already loaded.
    """

    def __init__(
        self,
        config: dict,
        queries: list[str],
        memory_limit_mb: float | None = None,
        exit_on_limit: bool = True,
        encoder=None,
    ) -> None:
        from search3d_rec.pipeline import PipelineConfig, prepare_encoder

        self.config = PipelineConfig(**config)
        self.queries = list(queries)
        self.encoder = encoder if encoder is not None else prepare_encoder(self.config, self.queries)
        self.stage = "idle"
        self.current = ""
        self.memory_limit_mb = memory_limit_mb
        self.exit_on_limit = exit_on_limit
        self.over_memory_mb: float | None = None
        self._job: Job | None = None
        self._peak = peak_rss_mb()
        self._watch = threading.Event()
        if memory_limit_mb:
            threading.Thread(target=self._watchdog, daemon=True).start()

    def _watchdog(self) -> None:
        """Sample the peak memory while a recording runs; past the bound, stop it (see `check_memory`)."""
        while not self._watch.wait(WATCH_SECONDS):
            self._sample()

    def _sample(self) -> None:
        peak = peak_rss_mb()
        self._peak = max(self._peak, peak)
        job, limit = self._job, self.memory_limit_mb
        if job is None or not limit or peak <= limit or self.over_memory_mb is not None:
            return
        self.over_memory_mb = peak
        if self.exit_on_limit:  # a separate worker process: leave the reason, then go at once
            tmp = f"{job.over_memory_path}.{os.getpid()}.tmp"
            try:
                with open(tmp, "w") as f:
                    json.dump({"peak_mb": peak, "limit_mb": limit}, f)
                os.replace(tmp, job.over_memory_path)
            except OSError:
                pass
            os._exit(OVER_MEMORY_EXIT)

    def check_memory(self) -> None:
        """Raise `MemoryLimitExceeded` if the current recording went above the bound (sampled now too)."""
        if self.memory_limit_mb and self._job is not None:
            self._sample()
        if self.over_memory_mb is not None:
            raise MemoryLimitExceeded(over_memory_message(self.over_memory_mb, self.memory_limit_mb or 0))

    def status(self) -> tuple[str, str, float]:
        return self.current, self.stage, rss_mb()

    def process(self, job: Job) -> dict:
        interrupts.pause_point("batch-recording")
        self.current, self.stage = job.name, "opening input"
        reset_peak()
        self._peak, self.over_memory_mb, self._job = peak_rss_mb(), None, job
        started, cpu0 = time.perf_counter(), time.process_time()
        row = {"name": job.name, "input": job.input, "scene": job.scene_path}
        try:
            row.update(self._run(job))
            row["status"] = "ok"
        except MemoryLimitExceeded as err:
            row.update(status="over memory", message=str(err))
        except MemoryError:
            row.update(status="over memory", message="ran out of memory; rerun it with more memory")
        except InputError as err:
            row.update(status="bad input", message=" ".join(str(err).split()))
        except Exception as err:  # noqa: BLE001 - one recording's crash is its own result line
            row.update(status="error", message=f"{type(err).__name__}: {' '.join(str(err).split())}")
        finally:
            self._job = None
        row["seconds"] = time.perf_counter() - started
        row["cpu_seconds"] = time.process_time() - cpu0
        row["peak_rss_mb"] = max(self._peak, peak_rss_mb())
        row["worker_pid"], row["encoder_id"] = os.getpid(), id(self.encoder)
        self.current, self.stage = "", "idle"
        release_memory()
        return row

    def _run(self, job: Job) -> dict:
        from loaders import open_scan
        from search3d_rec.outputs import OutputPlan
        from search3d_rec.pipeline import run_pipeline, write_scene
        from search3d_rec.recorder import NullRecorder

        scan = open_scan(job.input, loader=job.loader, **job.options)
        if job.poses == "kiss-icp":
            from loaders.kiss_icp import estimate_poses

            scan = estimate_poses(scan)
        outputs = {"scene": job.scene_path, "rrd": job.rrd_path if job.record else None}
        plan = OutputPlan(outputs, inputs=[job.input]).prepare()  # both renamed together at the end
        try:
            inner = NullRecorder()
            if job.record:
                from recorders.rerun import RerunRecorder

                inner = RerunRecorder(job.rrd_path, recording_id=job.name, partial=plan.partial("rrd"))
            recorder = _StageRecorder(inner, self)
            with inner if job.record else contextlib.nullcontext():  # closes on success, aborts on failure
                result = run_pipeline(
                    scan, self.config, recorder=recorder, queries=self.queries, encoder=self.encoder
                )
                self.stage = "6 scene file/search"
                cpu = time.process_time()
                write_scene(
                    result,
                    str(plan.partial("scene")),
                    self.encoder,
                    {FINGERPRINT_KEY: job.fingerprint, "batch_input": job.input},
                )
                recorder.stage_cpu["6 scene file/search"] = recorder.stage_cpu.get(
                    "6 scene file/search", 0.0
                ) + (time.process_time() - cpu)
            plan.commit(final=False)  # a signal meanwhile stops the batch after both files are in place
        finally:
            plan.discard()
        return {
            "frames": result.counts.get("frames"),
            "objects": result.hierarchy.num_objects,
            "segments": result.hierarchy.num_segments,
            "stage_cpu": recorder.stage_cpu,
            "stage_wall": dict(result.timings),
            "hits": {
                r.query: [(h.kind, int(h.id), round(float(h.score), 4)) for h in r.hits[:3]]
                for r in result.query_results
            },
        }


def config_dict(config) -> dict:
    return dataclasses.asdict(config)
