"""Run the cells that are not finished yet, on a local process pool or as Ray tasks.

A cell is finished when its ``cell.json`` exists with the same config hash and cache manifest
hash (``cells.read_finished``): re-running a benchmark skips it, so a crashed or interrupted
benchmark resumes where it stopped (and an interrupted learner resumes from its last epoch
checkpoint). A cell that fails (an exception, or a worker process that died) is retried once,
then recorded as failed with its error; it is never dropped.

Local pool: one single-worker ``ProcessPoolExecutor`` (spawn context) per slot, so a worker
that dies (``BrokenProcessPool``) is charged to exactly the cell it was running and only that
slot is replaced. Ray: one ``@ray.remote(num_cpus=threads_per_cell, max_retries=0)`` task per
cell (the retry is ours, the same as locally).
"""

from __future__ import annotations

import multiprocessing
import os
import time
import traceback
from collections import deque
from collections.abc import Callable
from concurrent.futures import FIRST_COMPLETED, Future, ProcessPoolExecutor, wait
from concurrent.futures.process import BrokenProcessPool
from dataclasses import dataclass, field
from typing import Any

from tqdm import tqdm

from ludo_policy.benchmark.cells import (
    CELL_FILE,
    ERROR_FILE,
    CellSpec,
    cell_meta,
    failed_records,
    read_finished,
    run_cell,
    write_cell_file,
)

ATTEMPTS = 2  # a failing cell is tried twice: once, and one retry
RAY_HINT = 'pip install -r requirements-ray.txt'


@dataclass
class Outcome:
    """What a benchmark run produced: records of every cell (finished or failed), and counts."""

    records: dict[str, list[dict[str, Any]]] = field(default_factory=dict)  # cell_id -> records
    skipped: int = 0
    ran: int = 0
    failed: dict[str, str] = field(default_factory=dict)  # cell_id -> error
    interrupted: bool = False  # Ctrl-C: the rest did not run


def default_workers(threads_per_cell: int) -> int:
    cores = (
        len(os.sched_getaffinity(0)) if hasattr(os, 'sched_getaffinity') else (os.cpu_count() or 1)
    )
    return max(1, cores // threads_per_cell)


def _init_worker(threads: int) -> None:
    """Pin the BLAS/OpenMP pools before torch is imported in the worker."""
    for name in ('OMP_NUM_THREADS', 'MKL_NUM_THREADS', 'OPENBLAS_NUM_THREADS'):
        os.environ[name] = str(threads)


def _error_line(exc: BaseException) -> str:
    text = str(exc).strip().splitlines()
    return f'{type(exc).__name__}: {text[0] if text else ""}'.rstrip(': ')


def _write_error(spec: CellSpec, attempt: int, text: str) -> None:
    try:
        spec.directory.mkdir(parents=True, exist_ok=True)
        with (spec.directory / ERROR_FILE).open('a', encoding='utf-8') as fh:
            fh.write(f'--- attempt {attempt}\n{text.rstrip()}\n')
    except OSError:
        pass


class _Progress:
    def __init__(self, total: int, initial: int, enabled: bool):
        self.done, self.failed = initial, 0
        self.bar = tqdm(
            total=total,
            initial=initial,
            desc='benchmark',
            unit='cell',
            disable=not enabled,
            dynamic_ncols=True,
        )
        self.update(0, 0)

    def update(self, done: int, failed: int, running: int = 0) -> None:
        self.done += done
        self.failed += failed
        self.bar.set_postfix_str(
            f'done {self.done} failed {self.failed} running {running}', refresh=False
        )
        self.bar.update(done + failed)

    def close(self) -> None:
        self.bar.close()


def run_cells(
    specs: list[CellSpec],
    workers: int,
    threads_per_cell: int = 1,
    ray: str | None = None,
    progress: bool = True,
    log: Callable[[str], None] = print,
) -> Outcome:
    """Run every cell of ``specs`` that is not finished; returns the records of all of them."""
    outcome = Outcome()
    pending = []
    for spec in specs:
        finished = read_finished(spec, cell_meta(spec))
        if finished is None:
            pending.append(spec)
        else:
            outcome.records[spec.cell_id] = finished
            outcome.skipped += 1
    if outcome.skipped:
        log(f'benchmark: {outcome.skipped} of {len(specs)} cells already finished (skipped)')
    if not pending:
        return outcome
    bar = _Progress(len(specs), outcome.skipped, progress)
    started = time.perf_counter()

    def finish(
        spec: CellSpec, records: list[dict[str, Any]] | None, error: str | None, running: int
    ) -> None:
        if error is None:
            outcome.records[spec.cell_id] = records
            outcome.ran += 1
            bar.update(1, 0, running)
            line = f'cell {spec.cell_id} done in {records[0]["wall_s"]:.0f} s'
        else:
            outcome.records[spec.cell_id] = failed_records(spec, error)
            outcome.failed[spec.cell_id] = error
            bar.update(0, 1, running)
            line = f'cell {spec.cell_id} failed twice: {error}'
        if progress and error is not None:
            tqdm.write(f'benchmark: {line}')
        elif not progress:  # a log file still says how far it got, one line per cell
            elapsed = time.perf_counter() - started
            log(
                f'benchmark: [{bar.done + bar.failed}/{len(specs)}, {elapsed / 60:.1f} min] {line}'
            )

    try:
        if ray is None:
            _run_local(pending, workers, threads_per_cell, finish)
        else:
            _run_ray(pending, workers, threads_per_cell, ray, finish)
    except KeyboardInterrupt:
        outcome.interrupted = True
    finally:
        bar.close()
    log(
        f'benchmark: ran {outcome.ran} cells, {len(outcome.failed)} failed, '
        f'in {time.perf_counter() - started:.0f} s'
    )
    return outcome


def _run_local(pending: list[CellSpec], workers: int, threads: int, finish) -> None:
    context = multiprocessing.get_context('spawn')

    def new_slot() -> ProcessPoolExecutor:
        return ProcessPoolExecutor(
            max_workers=1, mp_context=context, initializer=_init_worker, initargs=(threads,)
        )

    queue = deque((spec, 1) for spec in pending)
    idle = [new_slot() for _ in range(min(workers, len(pending)))]
    running: dict[Future, tuple[CellSpec, int, ProcessPoolExecutor, list]] = {}
    try:
        while queue or running:
            while queue and idle:
                spec, attempt = queue.popleft()
                slot = idle.pop()
                future = slot.submit(run_cell, spec)
                running[future] = (
                    spec,
                    attempt,
                    slot,
                    list((getattr(slot, '_processes', None) or {}).values()),
                )
            done, _ = wait(running, return_when=FIRST_COMPLETED)
            for future in done:
                spec, attempt, slot, processes = running.pop(future)
                error = None
                try:
                    records = future.result()
                except BrokenProcessPool:
                    codes = _exit_codes(processes)
                    error = (
                        f'the worker process died (exit code {codes[0] if codes else "unknown"})'
                    )
                    _write_error(spec, attempt, error)
                    slot.shutdown(wait=False, cancel_futures=True)
                    slot = new_slot()
                except Exception as exc:  # the cell's own error, with the worker's traceback
                    error = _error_line(exc)
                    _write_error(spec, attempt, ''.join(traceback.format_exception(exc)))
                idle.append(slot)
                if error is not None and attempt < ATTEMPTS:
                    queue.append((spec, attempt + 1))
                    continue
                finish(spec, None if error else records, error, len(running))
    except BaseException:
        # Ctrl-C (or a bug here): stop the workers we started; finished cells are on disk already
        for _, _, slot, processes in running.values():
            for process in processes:
                if process.is_alive():
                    process.terminate()
            slot.shutdown(wait=False, cancel_futures=True)
        raise
    finally:
        for slot in idle:
            slot.shutdown(wait=True)


def _exit_codes(processes: list, timeout: float = 10.0) -> list[int]:
    """The exit codes of dead pool workers. The pool's manager thread reaps them too: when it
    wins the race, our own wait sees no child and the code shows up on the shared process
    object a moment later, so wait for it rather than report it unknown."""
    deadline = time.monotonic() + timeout
    for process in processes:
        process.join(timeout=max(0.0, deadline - time.monotonic()))
    while any(p.exitcode is None for p in processes) and time.monotonic() < deadline:
        time.sleep(0.05)
    return [p.exitcode for p in processes if p.exitcode is not None]


class RayStartError(RuntimeError):
    """Ray is missing, or cannot start / reach the cluster: nothing ran."""


def _import_ray():
    try:
        import ray
    except ImportError:
        raise RayStartError(f'--ray needs Ray, which is not installed: {RAY_HINT}') from None
    return ray


def _ray_cell(spec: CellSpec) -> list[dict[str, Any]]:
    _init_worker(spec.threads)
    return run_cell(spec)


def _run_ray(pending: list[CellSpec], workers: int, threads: int, address: str, finish) -> None:
    ray = _import_ray()
    try:
        if address == 'local':
            ray.init(
                num_cpus=workers * threads,
                include_dashboard=False,
                log_to_driver=False,
                configure_logging=False,
            )
        else:
            ray.init(address=address, log_to_driver=False, configure_logging=False)
    except Exception as exc:  # no cluster there, or Ray cannot start here
        raise RayStartError(f'--ray {address}: {_error_line(exc)}') from None
    running: dict[Any, tuple[CellSpec, int]] = {}
    try:
        task = ray.remote(num_cpus=threads, max_retries=0)(_ray_cell)
        running.update({task.remote(spec): (spec, 1) for spec in pending})
        while running:
            done, _ = ray.wait(list(running), num_returns=1)
            for ref in done:
                spec, attempt = running.pop(ref)
                error = None
                try:
                    records = ray.get(ref)
                except ray.exceptions.RayTaskError as exc:  # the cell raised
                    cause = getattr(exc, 'cause', None)
                    error = (
                        _error_line(cause)
                        if isinstance(cause, BaseException)
                        else _error_line(exc)
                    )
                    _write_error(spec, attempt, str(exc))
                except ray.exceptions.RayError as exc:  # the worker died, or the node
                    error = f'the Ray worker died ({type(exc).__name__})'
                    _write_error(spec, attempt, str(exc))
                if error is not None and attempt < ATTEMPTS:
                    running[task.remote(spec)] = (spec, attempt + 1)
                    continue
                finish(
                    spec, None if error else _ensure_cell_file(spec, records), error, len(running)
                )
    except BaseException:
        for ref in running:  # Ctrl-C: stop the tasks still running
            ray.cancel(ref, force=True)
        raise
    finally:
        ray.shutdown()


def _ensure_cell_file(spec: CellSpec, records: list[dict[str, Any]]) -> list[dict[str, Any]]:
    """Without a shared file system the worker's cell.json is on its node: keep one here too."""
    if records and not (spec.directory / CELL_FILE).is_file():
        write_cell_file(spec, records)
    return records
