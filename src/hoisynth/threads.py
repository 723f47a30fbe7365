"""How many CPU threads torch uses.

torch's default is one thread per core. On a laptop or a shared 2-core machine whose cores are
already busy that oversubscribes them: OpenMP threads spin waiting for each other, and measured
``hoisynth generate`` took 78 s with torch's default and 9 s with one thread on 2 busy cores
(the small networks gain little from more threads even when the cores are idle). So hoisynth
picks the number of *idle* cores by default (at most :data:`MAX_AUTO_THREADS`), unless the user
chose: ``--threads N`` on the command line, else ``$HOISYNTH_THREADS``, else ``$OMP_NUM_THREADS``.
The count does not change the numbers a seed gives (reductions of these networks do not depend
on it; a test checks one and two threads).
"""

from __future__ import annotations

import os

from hoisynth.errors import HoisynthError

ENV_VAR = "HOISYNTH_THREADS"
#: The automatic choice never takes more threads than this (small networks stop gaining).
MAX_AUTO_THREADS = 4


def _cores() -> int:
    try:
        return len(os.sched_getaffinity(0))
    except AttributeError:  # not on Linux
        return os.cpu_count() or 1


def auto_threads() -> int:
    """Idle cores (cores minus the 1-minute load average, rounded), between 1 and the cap."""
    cores = _cores()
    try:
        busy = int(round(os.getloadavg()[0]))
    except (AttributeError, OSError):  # no load average on this platform
        busy = 0
    return max(1, min(MAX_AUTO_THREADS, cores - busy))


def resolve_threads(requested: int | None = None) -> int:
    """The thread count to use: ``requested`` if given, else the environment's, else automatic."""
    if requested is None:
        for name in (ENV_VAR, "OMP_NUM_THREADS"):
            value = os.environ.get(name, "").strip()
            if value:
                try:
                    requested = int(value)
                except ValueError:
                    raise HoisynthError(
                        f"${name}={value!r} is not a whole number; set it to e.g. 1 or unset it"
                    ) from None
                break
    if requested is None:
        return auto_threads()
    if requested < 1:
        raise HoisynthError(f"the thread count must be at least 1, got {requested}")
    return int(requested)


def set_threads(requested: int | None = None) -> int:
    """Apply :func:`resolve_threads` to torch; returns the count used."""
    import torch

    count = resolve_threads(requested)
    torch.set_num_threads(count)
    return count
