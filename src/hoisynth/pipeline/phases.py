"""Where a generation's time goes: wall and CPU seconds per phase (``hoisynth bench generate``).

:func:`phase_times` wraps, for the duration of a ``with`` block, the functions that make up one
pass of :meth:`hoisynth.pipeline.HOIPipeline.generate` (docs/architecture.md) and adds up the
seconds spent in each, *exclusive* of the wrapped phases it calls (the contact-consistent
track's own pull-in refinement counts as ``refine``, not twice). What is left (prompt checks,
metadata, the transition velocity) is ``other``. Nothing changes what a generation computes; the
wrappers are removed when the block ends, also on an error.

CPU seconds are the process's (all threads: with 2 torch threads a phase's CPU time can be up
to twice its wall time); on a machine shared with other jobs they are the steadier figure.
"""

from __future__ import annotations

import contextlib
import functools
import importlib
import time
from collections.abc import Callable, Iterator
from typing import Any

__all__ = ["PHASES", "PhaseTimes", "phase_times"]

#: phase -> (module, attribute path) of what it times; ``sampling`` is split by stage below.
PHASES: dict[str, tuple[str, str]] = {
    "object": ("hoisynth.pipeline.core", "placed_object"),
    "encode": ("hoisynth.pipeline.core", "HOIPipeline.encode_inputs"),
    "sampling": ("hoisynth.pipeline.core", "HOIPipeline._sample_stage"),
    "decode": ("hoisynth.pipeline.core", "FeatureCodec.decode"),
    "sdf": ("hoisynth.pipeline.core", "HOIPipeline.object_sdf"),
    "cleanup": ("hoisynth.pipeline.core", "postprocess"),
    "refine": ("hoisynth.refine", "refine_contacts"),
    "track": ("hoisynth.refine_track", "consistent_track"),
    "hands_apart": ("hoisynth.refine_track", "separate_hands"),
    "hands_lift": ("hoisynth.refine_track", "lift_above_table"),
    "hand_posing": ("hoisynth.pipeline.core", "HOISequence.hand_outputs"),
}


class PhaseTimes:
    """Seconds per phase: ``wall[name]``, ``cpu[name]`` and ``calls[name]``, filled while the
    :func:`phase_times` block runs; ``total_wall`` / ``total_cpu`` are the whole block's."""

    def __init__(self) -> None:
        self.wall: dict[str, float] = {}
        self.cpu: dict[str, float] = {}
        self.calls: dict[str, int] = {}
        self.total_wall = 0.0
        self.total_cpu = 0.0
        self._stack: list[list[float]] = []  # per open phase: [child wall, child cpu]

    def _add(self, name: str, wall: float, cpu: float) -> None:
        self.wall[name] = self.wall.get(name, 0.0) + wall
        self.cpu[name] = self.cpu.get(name, 0.0) + cpu
        self.calls[name] = self.calls.get(name, 0) + 1

    def timed(self, name: Callable[..., str] | str, fn: Callable[..., Any]) -> Callable[..., Any]:
        """``fn`` wrapped to add its exclusive time to phase ``name`` (or ``name(*args)``)."""

        @functools.wraps(fn)
        def wrapper(*args: Any, **kwargs: Any) -> Any:
            label = name(*args) if callable(name) else name
            self._stack.append([0.0, 0.0])
            w0, c0 = time.perf_counter(), time.process_time()
            try:
                return fn(*args, **kwargs)
            finally:
                wall, cpu = time.perf_counter() - w0, time.process_time() - c0
                child_wall, child_cpu = self._stack.pop()
                self._add(label, wall - child_wall, cpu - child_cpu)
                if self._stack:  # the enclosing phase excludes this one
                    self._stack[-1][0] += wall
                    self._stack[-1][1] += cpu

        return wrapper

    def rows(self) -> list[tuple[str, float, float, int]]:
        """(phase, wall s, CPU s, calls) in :data:`PHASES` order, then ``other`` (the rest of
        the block)."""
        order = ["object", "encode", "sampling.grasp", "sampling.interaction", *PHASES, *self.wall]
        order = [n for n in dict.fromkeys(order) if n in self.wall]
        out = [(n, self.wall[n], self.cpu[n], self.calls[n]) for n in order]
        other_w = self.total_wall - sum(self.wall.values())
        other_c = self.total_cpu - sum(self.cpu.values())
        return [*out, ("other", max(other_w, 0.0), max(other_c, 0.0), 0)]

    def format(self) -> str:
        """One line per phase: wall and CPU seconds and the share of the block's wall time."""
        lines = [f"{'phase':<20} {'wall s':>7} {'cpu s':>7} {'share':>6}  calls"]
        total = max(self.total_wall, 1e-9)
        for name, wall, cpu, calls in self.rows():
            share = f"{100 * wall / total:5.1f}%"
            lines.append(f"{name:<20} {wall:7.3f} {cpu:7.3f} {share:>6}  {calls or '-'}")
        lines.append(f"{'total':<20} {self.total_wall:7.3f} {self.total_cpu:7.3f}")
        return "\n".join(lines)

    def as_dict(self) -> dict[str, dict[str, float]]:
        """``{phase: {"wall_s", "cpu_s"}}`` rounded to the millisecond (for ``--json``)."""
        rows = [*self.rows(), ("total", self.total_wall, self.total_cpu, 0)]
        return {n: {"wall_s": round(w, 4), "cpu_s": round(c, 4)} for n, w, c, _ in rows}


def _resolve(module: str, path: str) -> tuple[Any, str]:
    owner: Any = importlib.import_module(module)
    *parents, attr = path.split(".")
    for part in parents:
        owner = getattr(owner, part)
    return owner, attr


def _stage_label(pipe: Any, stage: Any, *_: Any, **__: Any) -> str:
    return "sampling.grasp" if stage is getattr(pipe, "grasp", None) else "sampling.interaction"


@contextlib.contextmanager
def phase_times(extra: dict[str, tuple[str, str]] | None = None) -> Iterator[PhaseTimes]:
    """Time the phases of every generation run inside the block (see the module docstring).

    ``extra``: more phases, ``{name: (module, attribute path)}``, e.g. a scene guide's parts
    (a higher layer's functions, which this module does not name itself)."""
    times = PhaseTimes()
    saved: list[tuple[Any, str, Any]] = []
    try:
        for name, (module, path) in {**PHASES, **(extra or {})}.items():
            owner, attr = _resolve(module, path)
            original = owner.__dict__[attr] if isinstance(owner, type) else getattr(owner, attr)
            label: Callable[..., str] | str = _stage_label if name == "sampling" else name
            setattr(owner, attr, times.timed(label, original))
            saved.append((owner, attr, original))
        w0, c0 = time.perf_counter(), time.process_time()
        try:
            yield times
        finally:
            times.total_wall = time.perf_counter() - w0
            times.total_cpu = time.process_time() - c0
    finally:
        for owner, attr, original in reversed(saved):
            setattr(owner, attr, original)
