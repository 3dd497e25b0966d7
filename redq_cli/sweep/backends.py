"""Where sweep runs execute: one run per process (a local spawned worker or a Ray task).

`execute_job` is the unit of work both backends run: it trains or resumes
one run through `session.start_run` / `session.resume_run`, sends progress
to the sweep's overview through a queue, writes its output to
`<sweep>/logs/<run>.log` and never raises (a failure is a result). Ray is
imported only inside `run_ray`.
"""

from __future__ import annotations

import io
import multiprocessing as mp
import os
import queue as queue_mod
import signal
import time
import traceback
from collections import deque
from contextlib import redirect_stderr, redirect_stdout
from pathlib import Path
from typing import Any, Optional

from redq_cli.algo.config import ConfigError, RunConfig
from redq_cli.errors import RunError
from redq_cli.runs.paths import RunPaths, open_inside
from redq_cli.sweep.parent_lifeline import die_with_parent, orphaned, stop_if_orphaned
from redq_cli.train.events import MultiEvents, TrainEvents
from redq_cli.train.progress import StatusLine
from redq_cli.train.tracking import TensorBoardEvents

# ---------------------------------------------------------------------------- one run, in a worker


class QueueEvents(TrainEvents):
    """Sends a worker's progress to the sweep's overview, at most once a second."""

    def __init__(self, queue, name: str) -> None:
        self.queue, self.name = queue, name
        self.status = StatusLine()  # the same last-100 return as the run's own display
        self.last_sent = 0.0

    def _send(self, *item) -> None:
        try:
            self.queue.put((item[0], self.name, *item[1:]))
        except Exception:  # noqa: BLE001 - losing a progress tick must never kill a run
            pass

    def run_started(self, run_dir: Path, cfg, start_step: int) -> None:
        self._send("started", start_step, time.time())

    def restored(self, state: dict[str, Any]) -> None:
        """A resumed run: its last-100 return continues from the checkpoint's episodes."""
        self.status.restore(state)

    def episode_finished(self, row: dict[str, Any]) -> None:
        self.status.episode(row)

    def progress(self, step: int) -> None:
        now = time.monotonic()
        if now - self.last_sent >= 1.0:
            self.last_sent = now
            stop_if_orphaned()  # a worker whose sweep was killed saves, stops
            self._send("progress", step, self.status.mean100, time.time())


def execute_job(job: dict[str, Any], queue=None) -> dict[str, Any]:
    """Train or resume one run; never raises: a failure comes back as a result with its error."""
    from redq_cli.train.session import (  # torch: in the worker, not while a sweep is planned
        resume_run,
        start_run,
    )

    sweep_dir, name = Path(job["sweep_dir"]), job["name"]
    result: dict[str, Any] = {"name": name, "status": "failed", "error": None}
    try:  # logs/ and the log file inside the sweep folder only, never through a link or into a FIFO
        RunPaths(sweep_dir).folder("logs")
        log = io.TextIOWrapper(
            open_inside(sweep_dir, f"logs/{name}.log", "ab"), encoding="utf-8", line_buffering=True
        )
    except (RunError, OSError) as exc:
        return _reported({**result, "error": f"cannot write its log: {exc}"}, queue)
    with log, redirect_stdout(log), redirect_stderr(log):
        print(
            f"--- {time.strftime('%Y-%m-%d %H:%M:%S')} {job['action']} {name} (pid {os.getpid()})"
        )
        try:
            listeners = [QueueEvents(queue, name) if queue is not None else None]
            if job.get("tensorboard"):
                listeners.append(TensorBoardEvents())
            events = MultiEvents(*listeners)
            cfg = RunConfig.from_json(job["config"])
            if job["action"] == "resume":
                res = resume_run(
                    sweep_dir / name,
                    {"steps": cfg.steps, "threads": job["threads"]},
                    quiet=True,
                    extra_events=events,
                )
            else:
                cfg.threads = job["threads"]
                res = start_run(cfg, sweep_dir, name, quiet=True, extra_events=events)
            result.update(
                status="interrupted" if res.interrupted else "finished",
                step=res.step,
                last100=res.last100,
                best_eval=res.best_eval,
                train_time_s=res.train_time_s,
            )
        except KeyboardInterrupt:
            result.update(status="interrupted", error="interrupted")
        except BaseException as exc:  # noqa: BLE001 - recorded in the manifest; the sweep goes on
            traceback.print_exc()
            result.update(error=f"{type(exc).__name__}: {exc}")
    return _reported(result, queue)


def _reported(result: dict[str, Any], queue) -> dict[str, Any]:
    """`result`, after telling the sweep (its queue) that this run is done: every way out of
    `execute_job` passes here, since a local sweep waits for that message before it hands the worker
    its next run."""
    if queue is not None:
        try:
            queue.put(("done", result["name"], result))
        except Exception:  # noqa: BLE001 - the parent also reads the return value / exit code
            pass
    return result


# ---------------------------------------------------------------------------- backends


def available_cores() -> int:
    try:
        return len(os.sched_getaffinity(0))
    except AttributeError:  # not on Linux
        return os.cpu_count() or 1


def split_cores(workers: int, threads: int, runs: int, cores: int, warn) -> tuple[int, int]:
    """Workers x threads <= cores unless the user insists (then a warning)."""
    if workers < 0 or threads < 0:
        raise ConfigError("--workers and --threads must be >= 0 (0: automatic)")
    workers = workers or max(1, min(cores, runs))
    threads = threads or max(1, cores // workers)
    if workers * threads > cores:
        warn(
            f"warning: {workers} workers x {threads} threads exceeds the {cores} cores here; "
            "runs will compete"
        )
    return workers, threads


def _worker_main(inbox, outbox, parent_pid: int = 0) -> None:
    """A long-lived local worker: trains the runs it is handed, one after another, until told to
    stop or until its sweep is gone, however it died (sweep/parent_lifeline.py)."""
    try:
        if parent_pid:
            die_with_parent(parent_pid)
        while True:
            try:
                job = inbox.get(timeout=1.0)
            except queue_mod.Empty:
                if parent_pid and orphaned(parent_pid):  # no one hands it a run again
                    return
                continue
            if job is None:
                return
            execute_job(job, outbox)
    except KeyboardInterrupt:  # Ctrl-C while idle: nothing to save
        return


def run_local(jobs: list[dict[str, Any]], workers: int, handle) -> None:
    """`workers` spawned processes, each handed one run at a time; one that dies takes only its run
    down.

    Workers live for the whole sweep so Python, torch and gymnasium are imported
    once per worker, not once per run; a dead worker is replaced.
    """
    ctx = mp.get_context("spawn")  # no fork: torch thread pools and rich do not survive it
    outbox = ctx.Queue()
    pending = deque(jobs)
    pool: list[dict[str, Any]] = []  # {"proc", "inbox", "job": name of the run it trains or None}
    reported: set[str] = set()

    def spawn() -> None:
        inbox = ctx.Queue()
        proc = ctx.Process(
            target=_worker_main, args=(inbox, outbox, os.getpid()), name=f"redq-worker-{len(pool)}"
        )
        proc.start()
        pool.append({"proc": proc, "inbox": inbox, "job": None})

    def drain(timeout: float) -> None:
        try:
            item = outbox.get(timeout=timeout) if timeout > 0 else outbox.get_nowait()
        except queue_mod.Empty:
            return
        while True:
            if item[0] == "done":
                reported.add(item[1])
                for w in pool:
                    if w["job"] == item[1]:
                        w["job"] = None
            handle(*item)
            try:
                item = outbox.get_nowait()
            except queue_mod.Empty:
                return

    def on_sigterm(
        signum, frame
    ):  # a scheduler's SIGTERM: pass it on so every run saves a checkpoint
        for w in pool:
            if w["proc"].is_alive() and w["job"]:
                os.kill(w["proc"].pid, signal.SIGTERM)
        raise KeyboardInterrupt

    previous = signal.signal(signal.SIGTERM, on_sigterm)
    try:
        for _ in range(min(workers, len(pending))):
            spawn()
        while pending or any(w["job"] for w in pool):
            for w in pool:
                if w["job"] is None and pending and w["proc"].is_alive():
                    job = pending.popleft()
                    w["job"] = job["name"]
                    w["inbox"].put(job)
                    handle("launched", job["name"])
            drain(0.5)
            for w in list(pool):
                if w["proc"].is_alive():
                    continue
                drain(0.2)  # its last messages
                if w["job"] and w["job"] not in reported:
                    reported.add(w["job"])
                    handle(
                        "done",
                        w["job"],
                        {
                            "name": w["job"],
                            "status": "failed",
                            "error": f"worker process died with exit code {w['proc'].exitcode}",
                        },
                    )
                pool.remove(w)
                if pending:
                    spawn()
    except KeyboardInterrupt:
        # Ctrl-C reached the workers too (same process group): give them time to save a checkpoint.
        deadline = time.monotonic() + 120
        for w in pool:
            if w["proc"].is_alive():
                w["inbox"].put(None)  # no new run after the current one has saved and stopped
        for w in pool:
            w["proc"].join(timeout=max(deadline - time.monotonic(), 1))
        drain(0.5)
        for w in pool:
            if w["job"] and w["job"] not in reported:
                handle(
                    "done",
                    w["job"],
                    {"name": w["job"], "status": "interrupted", "error": "interrupted"},
                )
        raise
    finally:
        signal.signal(signal.SIGTERM, previous)
        for w in pool:
            if w["proc"].is_alive():
                w["inbox"].put(None)
        for w in pool:
            w["proc"].join(timeout=30)
            if w["proc"].is_alive():
                w["proc"].terminate()


def ray_module():
    try:
        import ray
    except ImportError:
        raise ConfigError("--backend ray needs Ray: pip install -e '.[ray]'") from None
    return ray


def run_ray(
    jobs: list[dict[str, Any]], address: Optional[str], cpus: float, gpus: float, handle
) -> None:
    """One Ray task per run; the run folders live under a path every node can reach."""
    ray = ray_module()
    from ray.util.queue import Empty, Queue

    try:
        # address None: Ray's own lookup (RAY_ADDRESS, then a cluster started on this machine, else
        # a new local instance); an explicit address must answer.
        ray.init(address=address, log_to_driver=False, ignore_reinit_error=True)
    except Exception as exc:  # noqa: BLE001 - connection problems are the user's to fix
        raise RunError(
            f"cannot connect to the Ray cluster at {address or 'the default address'}: "
            f"{type(exc).__name__}: {exc}"
        ) from None
    try:
        progress = Queue(actor_options={"num_cpus": 0})
        task = ray.remote(execute_job).options(num_cpus=cpus, num_gpus=gpus, max_retries=0)
        refs = {}
        for job in jobs:
            refs[task.remote(job, progress)] = job["name"]
            handle("launched", job["name"])
        done: set[str] = set()

        def drain() -> None:
            while True:
                try:
                    item = progress.get_nowait()
                except Empty:
                    return
                if item[0] == "done":
                    if item[1] in done:
                        continue
                    done.add(item[1])
                handle(*item)

        try:
            while refs:
                ready, _ = ray.wait(list(refs), num_returns=1, timeout=0.5)
                drain()
                for ref in ready:
                    name = refs.pop(ref)
                    try:
                        result = ray.get(ref)
                    except Exception as exc:  # noqa: BLE001 - the task's process died
                        result = {
                            "name": name,
                            "status": "failed",
                            "error": f"Ray task failed: {exc}",
                        }
                    if name not in done:
                        done.add(name)
                        handle("done", name, result)
        except KeyboardInterrupt:
            for ref in refs:
                ray.cancel(ref)
            raise
    finally:
        ray.shutdown()
