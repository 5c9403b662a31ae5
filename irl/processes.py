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

__all__ = ["map_in_processes", "process_count", "usable_cpus"]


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
    for a progress bar): helpers stream their counts back, and ``tick`` runs here."""
    pending = deque(range(len(calls)))
    lock = threading.Lock()

    def take() -> int | None:
        with lock:
            return pending.popleft() if pending else None

    def helper(log: Any) -> None:
        env = {**os.environ, "OMP_NUM_THREADS": "1", _HELPER_VARIABLE: "1"}  # one core each
        root = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))  # the checkout
        env["PYTHONPATH"] = os.pathsep.join(p for p in (root, env.get("PYTHONPATH")) if p)
        # Its stderr goes to a file, not a pipe, which could fill up and block it.
        proc = subprocess.Popen([sys.executable, "-m", "irl.processes"],
                                stdin=subprocess.PIPE, stdout=subprocess.PIPE, stderr=log,
                                env=env)  # fmt: skip
        assert proc.stdin is not None and proc.stdout is not None
        i, ticked = None, 0
        try:
            # What this process runs as __main__ (``python -m NAME``): a function or class
            # defined there pickles as ``__main__.X``, which the helper finds under NAME.
            main = getattr(sys.modules["__main__"], "__spec__", None)
            pickle.dump(getattr(main, "name", None), proc.stdin)
            pickle.dump((fn, shared, tick is not None), proc.stdin)
            while (i := take()) is not None:
                pickle.dump(calls[i], proc.stdin)
                proc.stdin.flush()
                while True:
                    kind, value = pickle.load(proc.stdout)  # this library's own helper's
                    with lock:
                        if kind == "done":
                            done(i, value)
                            break
                        ticked += value
                        tick(value)  # type: ignore[misc]
                i, ticked = None, 0
        except Exception as exc:  # noqa: BLE001 - the call goes back; the error is shown
            if i is not None:
                with lock:
                    pending.appendleft(i)
                    if ticked:
                        tick(-ticked)  # type: ignore[misc]  # the call starts over here
            proc.kill()
            failure = repr(exc)
        else:
            failure = None
        finally:
            with contextlib.suppress(OSError):
                proc.stdin.close()
            proc.wait()
            proc.stdout.close()
        if failure is not None or proc.returncode != 0:
            log.seek(0)
            tail = log.read().decode(errors="replace")[-2000:]
            warnings.warn(f"a helper process failed ({failure or proc.returncode});"
                          f" this process makes its calls:\n{tail}", RuntimeWarning,
                          stacklevel=1)  # fmt: skip

    with contextlib.ExitStack() as stack:
        threads = [threading.Thread(target=helper, args=(stack.enter_context(
            tempfile.TemporaryFile()),), daemon=True) for _ in range(workers - 1)]  # fmt: skip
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
            result = fn(*shared, *calls[i], **extra)
            done(i, result)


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
    fn, shared, ticks = pickle.load(stdin)

    def send(kind: str, value: Any) -> None:
        pickle.dump((kind, value), out)
        out.flush()

    extra = {"tick": lambda n: send("tick", n)} if ticks else {}
    while True:
        try:
            call = pickle.load(stdin)
        except EOFError:
            return
        send("done", fn(*shared, *call, **extra))


if __name__ == "__main__":
    _serve()
