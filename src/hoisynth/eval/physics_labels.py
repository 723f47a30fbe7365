"""The names and labels of the physics columns (SR, SR lift, HT, HT share per robot).

The simulator (:mod:`hoisynth.sim.evaluate`) computes the values; the reports of ``hoisynth
eval`` and ``hoisynth benchmark`` print them. The labels live here, in the evaluation layer, so
that a report can print a saved physics table without importing the simulator.
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import Literal

from hoisynth.eval.report import METRICS, MetricInfo

__all__ = ["PHYSICS_COLUMNS", "ROBOT_TITLES", "physics_keys", "register_metrics"]

#: column stem -> (label, unit, better)
PHYSICS_COLUMNS: dict[str, tuple[str, str, Literal["higher"]]] = {
    "sr": ("SR", "ratio", "higher"),
    "sr_lift": ("SR lift", "ratio", "higher"),
    "ht": ("HT", "s", "higher"),
    "ht_share": ("HT share", "ratio", "higher"),
}

#: robot name -> its name in a column label
ROBOT_TITLES: dict[str, str] = {"allegro": "Allegro", "shadow": "Shadow"}


def physics_keys(robots: Sequence[str]) -> list[str]:
    """The row keys of the physics columns, ``<stem>_<robot>``, robot by robot."""
    return [f"{stem}_{robot}" for robot in robots for stem in PHYSICS_COLUMNS]


def register_metrics(robots: Sequence[str]) -> None:
    """Add the physics columns' labels to :data:`hoisynth.eval.report.METRICS`."""
    for robot in robots:
        for stem, (label, unit, better) in PHYSICS_COLUMNS.items():
            METRICS.setdefault(
                f"{stem}_{robot}",
                MetricInfo(
                    f"{label} {ROBOT_TITLES.get(robot, robot)}",
                    unit,
                    better,
                    "FlowHOI supp. E, hoisynth.sim (MuJoCo)",
                ),
            )
