"""Helper processes that make calls side by side with this one, on every core.

Response models play their episodes this way (:mod:`irl.response.simulate`), and the
navigation experiment its K's.

:func:`map_in_processes` makes a list of calls of one function: this process takes calls
from the list while ``workers - 1`` helper processes take the others, one call at a time,
so a slow start or a slow call never leaves a core idle. ``python -m irl.processes``
is one helper: it reads the function and the arguments every call shares from stdin, then
one call after another until stdin closes, writing each result to stdout.

Helpers are fresh interpreters started with ``python -m``, not ``multiprocessing``
children: a spawned child re-imports the caller's main script, which runs a script without
an ``if __name__ == "__main__"`` guard all over again, and a forked child of a process
whose torch has started its threads can hang. Both ends of the pipes are this library in
processes it started, so the pickles are its own.
"""

from __future__ import annotations

import contextlib
import importlib
import os
import pickle
import subprocess
import sys
import tempfile
import threading
import warnings
from collections import deque
from collections.abc import Callable, Sequence
from typing import Any

__all__ = ["HelperPool", "map_in_processes", "process_count", "usable_cpus"]


_HELPER_VARIABLE = "CRLIRL_HELPER"  # set in a helper's environment


def usable_cpus() -> int:
    """CPUs this process may run on; 1 inside a helper, which has its one already, so its
    calls start no helpers of their own."""
    if os.environ.get(_HELPER_VARIABLE):
        return 1
    if hasattr(os, "sched_getaffinity"):
        return len(os.sched_getaffinity(0))
    return os.cpu_count() or 1


def process_count(requested: int, calls: int, *objects: Any) -> int:
    """How many processes to use: ``requested`` (0: one per usable CPU), at most one per
    call, and one when ``objects`` (what every call shares) cannot travel to a helper."""
    n = max(1, min(requested or usable_cpus(), calls))
    return n if n == 1 or picklable(*objects) else 1


def picklable(*objects: Any) -> bool:
    """Whether ``objects`` can travel to a worker (a lambda, for one, cannot)."""
    try:
        pickle.dumps(objects)
    except (pickle.PicklingError, AttributeError, TypeError):
        return False
    return True


def map_in_processes(fn: Callable[..., Any], shared: tuple, calls: Sequence[tuple],
                     workers: int, done: Callable[[int, Any], None],
                     tick: Callable[[int], None] | None = None) -> None:
    """``done(i, fn(*shared, *calls[i]))`` for every call, this process and ``workers - 1``
    helpers making them. ``fn`` must be importable by name (a module-level function).
    ``done`` runs in this process, one result at a time, in the order they finish. A helper
    that fails hands its call back to this process and a warning shows its error output.

    With ``tick``, ``fn`` is called with ``tick=`` a function of a count (work done so far,
    for a progress bar): helpers stream their counts back, and ``tick`` runs here.

    Several maps in a row can share their helpers: :class:`HelperPool`."""
    with HelperPool(workers) as pool:
        pool.map(fn, shared, calls, done, tick)


class _Helper:
    """One helper process, its pipes and its error output (a file, not a pipe, which could
    fill up and block it)."""

    def __init__(self) -> None:
        env = {**os.environ, "OMP_NUM_THREADS": "1", _HELPER_VARIABLE: "1"}  # one core each
        root = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))  # the checkout
        env["PYTHONPATH"] = os.pathsep.join(p for p in (root, env.get("PYTHONPATH")) if p)
        self.log = tempfile.TemporaryFile()  # noqa: SIM115 - stop() closes it
        self.stopped = False
        self.proc = subprocess.Popen([sys.executable, "-m", "irl.processes"],
                                     stdin=subprocess.PIPE, stdout=subprocess.PIPE, stderr=self.log,
                                     env=env)  # fmt: skip
        self.greeted = False  # told what this process runs as __main__ (first map)

    def send(self, obj: Any) -> None:
        assert self.proc.stdin is not None
        pickle.dump(obj, self.proc.stdin)
        self.proc.stdin.flush()

    def receive(self) -> tuple[str, Any]:
        assert self.proc.stdout is not None
        return pickle.load(self.proc.stdout)  # this library's own helper's

    def stop(self, failure: str | None = None) -> None:
        """End the process (killed with a ``failure``) and warn if it failed."""
        if self.stopped:
            return
        self.stopped = True
        if failure is not None:
            self.proc.kill()
        with contextlib.suppress(OSError):
            self.proc.stdin.close()  # type: ignore[union-attr]
        self.proc.wait()
        self.proc.stdout.close()  # type: ignore[union-attr]
        self.log.seek(0)
        tail = self.log.read().decode(errors="replace")[-2000:]
        self.log.close()
        if failure is not None or self.proc.returncode != 0:
            warnings.warn(f"a helper process failed ({failure or self.proc.returncode}); this "
                          f"process makes its calls:\n{tail}", RuntimeWarning,
                          stacklevel=1)  # fmt: skip


class HelperPool:
    """``workers - 1`` helper processes started once for several :func:`map_in_processes`
    maps: a helper is an interpreter that imports torch, seconds to start, which a map of a
    few seconds' calls would otherwise wait for every time. A helper that fails is out of
    the pool for good; its calls go back to this process."""

    def __init__(self, workers: int) -> None:
        self.workers = max(1, int(workers))
        self._helpers = [_Helper() for _ in range(self.workers - 1)]

    def __enter__(self) -> HelperPool:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    def close(self) -> None:
        """Let the helpers end (their stdin closes) and warn of any that failed."""
        for helper in self._helpers:
            helper.stop()
        self._helpers = []

    def map(self, fn: Callable[..., Any], shared: tuple, calls: Sequence[tuple],
            done: Callable[[int, Any], None], tick: Callable[[int], None] | None = None
            ) -> None:
        """:func:`map_in_processes` on this pool's processes."""
        pending = deque(range(len(calls)))
        lock = threading.Lock()

        def take() -> int | None:
            with lock:
                return pending.popleft() if pending else None

        def serve(helper: _Helper) -> None:
            i, ticked = None, 0
            try:
                if not helper.greeted:
                    # What this process runs as __main__ (``python -m NAME``): a function
                    # or class defined there pickles as ``__main__.X``, which the helper
                    # finds under NAME.
                    main = getattr(sys.modules["__main__"], "__spec__", None)
                    helper.send(getattr(main, "name", None))
                    helper.greeted = True
                helper.send((fn, shared, tick is not None))
                while (i := take()) is not None:
                    helper.send(calls[i])
                    while True:
                        kind, value = helper.receive()
                        with lock:
                            if kind == "done":
                                done(i, value)
                                break
                            ticked += value
                            tick(value)  # type: ignore[misc]
                    i, ticked = None, 0
                helper.send(None)  # the end of this map's calls
            except Exception as exc:  # noqa: BLE001 - the call goes back; the error is shown
                if i is not None:
                    with lock:
                        pending.appendleft(i)
                        if ticked:
                            tick(-ticked)  # type: ignore[misc]  # the call starts over here
                helper.stop(repr(exc))

        live = [h for h in self._helpers if not h.stopped]
        threads = [threading.Thread(target=serve, args=(h,), daemon=True) for h in live]
        for thread in threads:
            thread.start()

        def local_tick(n: int) -> None:
            with lock:
                tick(n)  # type: ignore[misc]

        extra = {} if tick is None else {"tick": local_tick}
        while (i := take()) is not None:
            result = fn(*shared, *calls[i], **extra)
            with lock:
                done(i, result)
        for thread in threads:
            thread.join()
        while (i := take()) is not None:  # calls a failed helper handed back late
            done(i, fn(*shared, *calls[i], **extra))


def _serve() -> None:
    import torch

    torch.set_num_threads(1)
    # The results travel on a copy of stdout; stdout itself (Python's and the C library's)
    # goes to stderr, so that nothing a call prints can break the stream.
    out = os.fdopen(os.dup(1), "wb")
    os.dup2(2, 1)
    sys.stdout = sys.stderr
    stdin = sys.stdin.buffer
    main = pickle.load(stdin)  # from the process that started this one, as all below
    if main and main != __spec__.name:
        sys.modules["__main__"] = importlib.import_module(main)

    def send(kind: str, value: Any) -> None:
        pickle.dump((kind, value), out)
        out.flush()

    while True:  # maps, each its function and shared arguments, its calls, then None
        try:
            fn, shared, ticks = pickle.load(stdin)
        except EOFError:
            return
        extra = {"tick": lambda n: send("tick", n)} if ticks else {}
        while (call := pickle.load(stdin)) is not None:
            send("done", fn(*shared, *call, **extra))


if __name__ == "__main__":
    _serve()
