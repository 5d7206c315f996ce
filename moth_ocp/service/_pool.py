"""Bounded pools of killable worker processes for the service's computations.

Each pool (one for /simulate, one for /inverse) owns ``workers`` long-lived processes, each with a
pipe.  A request waits for an idle worker in a bounded queue (beyond ``max_queue`` requests queued
or running: 429), sends it the function and arguments, and waits on the pipe without blocking
the event loop (``loop.add_reader``).  A computation that runs past the pool's ``deadline_s``,
or whose client has disconnected, is stopped: its worker process is killed and replaced in the
background.  So one endpoint can neither starve the other (separate processes; the inverse
workers also run at a lower CPU priority) nor the event loop, and no work goes on for a client
that has gone.
"""

from __future__ import annotations

import asyncio
import multiprocessing as mp
import os
import signal
import sys
import time
from collections.abc import Awaitable, Callable
from dataclasses import dataclass
from multiprocessing.connection import Connection
from typing import Any

__all__ = ["WorkerPool", "PoolBusy", "PoolDeadline", "PoolDisconnected", "PoolWorkerDied"]


class PoolBusy(Exception):
    """The pool's queue is full (answered 429)."""


class PoolDeadline(Exception):
    """The computation ran past the deadline and was stopped (answered 504)."""


class PoolDisconnected(Exception):
    """The client went away; the computation was stopped."""


class PoolWorkerDied(Exception):
    """The worker process died (killed, out of memory) while computing (answered 503)."""


def _worker_main(conn, nice: int, warm: Callable[[], None] | None) -> None:
    signal.signal(signal.SIGINT, signal.SIG_IGN)
    from .._util import watch_parent

    # a SIGKILLed server leaves no compute process behind (started by the event loop's executor
    # threads, which live as long as the server)
    watch_parent(exit_code=70, kill_with_parent=True)
    if warm is not None:
        warm()  # at the server's priority: on a machine busy with other work a niced warm-up
        # (imports, the compiled kernels' first load) was starved for minutes and the start timed out
    if nice > 0:
        os.nice(nice)  # the computations yield to the server's event loop and to other work
    conn.send(("ready", os.getpid()))
    while True:
        try:
            fn, args = conn.recv()
        except (EOFError, OSError):
            return
        try:
            out = ("ok", fn(*args))
        except ValueError as e:  # input the model code refused: the client's fault
            out = ("value", str(e))
        except Exception as e:
            out = ("error", f"{type(e).__name__}: {e}")
        conn.send(out)


@dataclass
class _Worker:
    proc: mp.process.BaseProcess
    conn: Connection


class WorkerPool:
    """``workers`` processes, at most ``max_queue`` requests queued or running, ``deadline_s`` per
    computation; ``nice``: niceness increment of the workers (applied after the warm-up);
    ``warm``: called once in each worker (module-level function, at the server's priority) before it
    takes work."""

    def __init__(self, name: str, workers: int, max_queue: int, deadline_s: float, *, nice: int = 0,
                 warm: Callable[[], None] | None = None, start_timeout_s: float = 300.0) -> None:
        self.name, self.workers, self.max_queue, self.deadline_s = name, workers, max_queue, deadline_s
        self.nice, self.warm, self.start_timeout_s = nice, warm, start_timeout_s
        self.inflight = 0
        self.stopped_by_deadline = 0
        self.stopped_by_disconnect = 0
        from .._util import spawn_context

        self._ctx = spawn_context()
        self._all: set[int] = set()
        self._procs: dict[int, _Worker] = {}
        self._idle: asyncio.Queue | None = None
        self._ready: list[_Worker] = []
        self._tasks: set = set()
        self._closed = False

    # -- lifecycle (start/stop are blocking: call them from a thread) ---------------------------
    def _launch(self) -> tuple:
        parent, child = self._ctx.Pipe()
        p = self._ctx.Process(target=_worker_main, args=(child, self.nice, self.warm),
                              name=f"moth-ocp-{self.name}")
        p.start()
        child.close()
        return p, parent

    def _await_ready(self, p, parent) -> _Worker:
        deadline = time.monotonic() + self.start_timeout_s
        while not parent.poll(0.2):
            if not p.is_alive() or time.monotonic() > deadline:
                p.kill()
                p.join(5)
                raise RuntimeError(f"a {self.name} worker did not start (exit status {p.exitcode})")
        parent.recv()
        w = _Worker(p, parent)
        self._procs[p.pid] = w
        return w

    def start(self) -> None:
        launched = [self._launch() for _ in range(self.workers)]
        self._ready = [self._await_ready(p, c) for p, c in launched]

    def stop(self) -> None:
        self._closed = True
        for w in list(self._procs.values()):
            if w.proc.is_alive():
                w.proc.kill()
        for w in list(self._procs.values()):
            w.proc.join(5)
            try:
                w.conn.close()
            except OSError:
                pass
        self._procs.clear()

    def _queue(self) -> asyncio.Queue:
        if self._idle is None:
            self._idle = asyncio.Queue()
            for w in self._ready:
                self._idle.put_nowait(w)
            self._ready = []
        return self._idle

    def _replace(self, w: _Worker) -> None:
        """Kill ``w`` and start a replacement in the background (it joins the idle queue)."""
        try:
            w.proc.kill()
        except (OSError, AttributeError):
            pass
        if w.proc.pid is not None:
            self._procs.pop(w.proc.pid, None)
        try:
            w.conn.close()
        except OSError:
            pass
        if self._closed:
            return
        loop = asyncio.get_running_loop()

        async def respawn() -> None:
            await loop.run_in_executor(None, w.proc.join, 5)
            for attempt in range(5):
                if self._closed:
                    return
                try:
                    p, c = await loop.run_in_executor(None, self._launch)
                    nw = await loop.run_in_executor(None, self._await_ready, p, c)
                except (RuntimeError, OSError) as e:
                    print(f"moth-ocp serve: restarting a {self.name} worker failed: {e}", file=sys.stderr)
                    await asyncio.sleep(1.0 + attempt)
                    continue
                if self._closed:
                    nw.proc.kill()
                    return
                self._queue().put_nowait(nw)
                return

        t = asyncio.ensure_future(respawn())
        self._tasks.add(t)
        t.add_done_callback(self._tasks.discard)

    # -- running ---------------------------------------------------------------------------------
    async def run(self, fn: Callable[..., Any], *args: Any,
                  is_disconnected: Callable[[], Awaitable[bool]] | None = None,
                  poll_s: float = 0.25) -> Any:
        """``fn(*args)`` in a worker; raises PoolBusy, PoolDeadline, PoolDisconnected,
        PoolWorkerDied, ValueError (the function refused its input) or RuntimeError."""
        if self.inflight >= self.max_queue:
            raise PoolBusy(f"{self.name}: {self.inflight} requests queued or running (limit "
                           f"{self.max_queue}); retry later")
        self.inflight += 1
        try:
            q = self._queue()
            w = await q.get()
            ok = False
            try:
                kind, val = await self._exchange(w, fn, args, is_disconnected, poll_s)
                ok = True
            finally:
                if ok:
                    q.put_nowait(w)
                else:
                    self._replace(w)
        finally:
            self.inflight -= 1
        if kind == "ok":
            return val
        if kind == "value":
            raise ValueError(val)
        raise RuntimeError(val)

    async def _exchange(self, w: _Worker, fn, args, is_disconnected, poll_s):
        loop = asyncio.get_running_loop()
        try:
            w.conn.send((fn, args))
        except OSError:  # the idle worker had died (killed, out of memory)
            raise PoolWorkerDied(f"a {self.name} worker had died (killed, or out of memory?); it is being "
                                 "restarted, retry the request") from None
        fut = loop.create_future()
        fd = w.conn.fileno()

        def readable() -> None:
            if not fut.done():
                fut.set_result(None)

        loop.add_reader(fd, readable)
        try:
            t_end = loop.time() + self.deadline_s
            while not fut.done():
                remaining = t_end - loop.time()
                if remaining <= 0:
                    self.stopped_by_deadline += 1
                    raise PoolDeadline(f"the computation ran past this server's deadline of "
                                       f"{self.deadline_s:g} s and was stopped; send fewer rows")
                await asyncio.wait({fut}, timeout=min(poll_s, remaining))
                if not fut.done() and is_disconnected is not None and await is_disconnected():
                    self.stopped_by_disconnect += 1
                    raise PoolDisconnected("the client disconnected; the computation was stopped")
        finally:
            loop.remove_reader(fd)
        try:
            return w.conn.recv()
        except (EOFError, OSError):
            raise PoolWorkerDied(f"a {self.name} worker died (killed, or out of memory?); it is being "
                                 "restarted, retry the request") from None
