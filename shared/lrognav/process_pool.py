"""Tasks in spawned worker processes that outlive a worker's death and stop on an interrupt.

Consumes a list of picklable tasks, a worker factory (a picklable callable run once in each
worker, returning ``work(task, announce) -> result``) and callbacks; produces each task's result
in the parent, in the order they finish (``take``). ``lrognav eval --workers`` runs its episodes
through it (:func:`lrognav.evaluation.evaluate`).

Why not ``multiprocessing.Pool``: a pool whose worker dies waits for that worker's task for
ever, and an interrupted parent leaves its workers taking new tasks. Here each worker has its own
pipe and one task at a time, so the parent knows which task a dead worker had: the task runs
again in a fresh worker, and once it has killed ``deaths_per_task`` workers, ``lost(task, info,
reason)`` makes its result instead. An exception a task raises in its worker is raised in the
parent (``work`` turns what it can survive into results). Any exception in the parent
(KeyboardInterrupt included)
terminates every worker (SIGTERM, then SIGKILL after ``stop_timeout_s``) before it propagates.
Workers ignore SIGINT (a terminal's Ctrl-C reaches the whole process group: the parent decides)
and exit when the parent goes away.
"""

from __future__ import annotations

import os
import signal
import threading
import time
from collections import deque
from collections.abc import Callable, Sequence
from multiprocessing import connection, get_context
from typing import Any

# How often a worker checks that its parent is still there, s.
PARENT_CHECK_S = 1.0


def _exit_with_parent(parent_pid: int) -> None:
    while True:
        time.sleep(PARENT_CHECK_S)
        if os.getppid() != parent_pid:
            os._exit(1)


def _worker_main(conn: connection.Connection, make_worker: Callable[[], Any]) -> None:
    signal.signal(signal.SIGINT, signal.SIG_IGN)
    threading.Thread(target=_exit_with_parent, args=(os.getppid(),), daemon=True).start()
    work = make_worker()
    try:
        while True:
            try:
                task = conn.recv()
            except (EOFError, OSError):
                return
            if task is None:
                return
            try:
                result = work(task, lambda info: conn.send(("started", info)))
            except Exception as exc:  # the parent raises it: a task may refuse the whole run
                conn.send(("raised", exc))
                return
            conn.send(("done", result))
    finally:
        close = getattr(work, "close", None)
        if close is not None:
            close()


class _Worker:
    def __init__(self, ctx: Any, make_worker: Callable[[], Any]) -> None:
        self.conn, child = ctx.Pipe()
        self.process = ctx.Process(target=_worker_main, args=(child, make_worker), daemon=True)
        self.process.start()
        child.close()
        self.task: int | None = None  # index of the task in flight
        self.info: Any = None  # what the worker announced about it

    def stop(self) -> None:
        if self.process.is_alive():
            self.process.terminate()


def run_in_workers(
    tasks: Sequence[Any],
    workers: int,
    make_worker: Callable[[], Any],
    take: Callable[[Any], None],
    lost: Callable[[Any, Any, str], Any],
    deaths_per_task: int = 2,
    stop_timeout_s: float = 3.0,
) -> None:
    """Run every task in ``workers`` spawned processes; ``take(result)`` for each.

    ``lost(task, info, reason)``: the result of a task whose workers died ``deaths_per_task``
    times (``info``: what the worker announced for it, None if nothing)."""
    if not tasks:
        return
    ctx = get_context("spawn")  # each worker makes its own EGL context; a forked one would share
    pending = deque(range(len(tasks)))
    deaths: dict[int, int] = {}
    pool: list[_Worker] = []
    finished = False

    def dispatch(w: _Worker) -> _Worker:
        while pending:
            i = pending.popleft()
            try:
                w.conn.send(tasks[i])
            except (BrokenPipeError, OSError):
                pending.appendleft(i)  # it died idle: the task never started there
                w = _Worker(ctx, make_worker)
                continue
            w.task, w.info = i, None
            return w
        w.task = None
        return w

    try:
        pool = [_Worker(ctx, make_worker) for _ in range(max(1, min(workers, len(tasks))))]
        pool = [dispatch(w) for w in pool]
        while any(w.task is not None for w in pool):
            busy = [w for w in pool if w.task is not None]
            ready = connection.wait(
                [w.conn for w in busy] + [w.process.sentinel for w in busy], timeout=1.0
            )
            for n, w in enumerate(pool):
                if w.task is None or (w.conn not in ready and w.process.sentinel not in ready):
                    continue
                result_ready = False
                try:
                    while w.conn.poll():  # what a worker sent before it died is still there
                        kind, value = w.conn.recv()
                        if kind == "started":
                            w.info = value
                        elif kind == "raised":
                            raise value
                        else:
                            result_ready = True
                            break
                except (EOFError, OSError):
                    pass
                if result_ready:
                    w.task, w.info = None, None
                    take(value)
                    pool[n] = dispatch(w)
                elif not w.process.is_alive():
                    w.process.join()
                    i, code = w.task, w.process.exitcode
                    deaths[i] = deaths.get(i, 0) + 1
                    if deaths[i] >= deaths_per_task:
                        take(
                            lost(
                                tasks[i],
                                w.info,
                                f"its worker process died {deaths[i]} times "
                                f"(last exit code {code})",
                            )
                        )
                    else:
                        pending.appendleft(i)
                    w.task = None
                    if pending:
                        pool[n] = dispatch(_Worker(ctx, make_worker))
        finished = True
    finally:
        for w in pool:
            if finished:
                try:
                    w.conn.send(None)
                except (BrokenPipeError, OSError):
                    pass
            else:
                w.stop()
        deadline = time.monotonic() + stop_timeout_s
        for w in pool:
            w.process.join(max(0.0, deadline - time.monotonic()))
            if w.process.is_alive():
                w.process.kill()
                w.process.join(1.0)
            w.conn.close()
