"""Run as ``python -m processes_main`` by tests/test_response_workers.py: helper processes make
calls of a function defined in the ``__main__`` module of the process that starts them."""

import time

from irl.processes import map_in_processes


def slow_square(x: int) -> int:
    time.sleep(0.2)  # long enough that the helper takes some of the calls
    return x * x


if __name__ == "__main__":
    got: dict[int, int] = {}
    map_in_processes(slow_square, (), [(i,) for i in range(8)], 2, got.__setitem__)
    print(sorted(got.values()))
