"""``hoisynth retarget``, ``hoisynth simulate`` and ``hoisynth bench sim`` (registered by cli.py).

Only typer is imported here; everything else is imported when a command runs.
"""

from __future__ import annotations

import json
from collections.abc import Callable
from pathlib import Path
from typing import Annotated

import typer

from hoisynth.errors import HoisynthError

__all__ = ["register"]

RobotOption = Annotated[str, typer.Option("--robot", help="Robot hand: allegro or shadow.")]
GraspOption = Annotated[
    str,
    typer.Option(
        "--grasp",
        help="synth: robot grasps synthesised at the holding frames; replay: the retargeted "
        "human grasp (docs/physics.md).",
    ),
]


def _out_file(out: Path, flag: str = "--out") -> None:
    from hoisynth._io import check_output_file

    check_output_file(out, flag)


def _check_grasp(grasp: str) -> None:
    from hoisynth.sim.grasp import GRASP_MODES

    if grasp not in GRASP_MODES:
        raise HoisynthError(
            f"unknown grasp mode {grasp!r}; pass --grasp {' or '.join(GRASP_MODES)}"
        )


def _check_robot(robot: str) -> None:
    from hoisynth.sim.robots import ROBOT_NAMES

    if robot not in ROBOT_NAMES:
        raise HoisynthError(f"unknown robot {robot!r}; pass --robot {' or '.join(ROBOT_NAMES)}")


def retarget_cmd(
    seq: Annotated[Path, typer.Argument(help="HOISequence .npz file.")],
    robot: RobotOption = "allegro",
    out: Annotated[Path, typer.Option("--out", "-o", help="Trajectory .npz to write.")] = Path(
        "traj.npz"
    ),
) -> None:
    """Retarget the sequence's hands to a robot hand (joint trajectories per side, atomic .npz)."""
    from hoisynth.sim.motion import human_motion, load_sequence
    from hoisynth.sim.retarget import retarget

    _check_robot(robot)
    _out_file(out)
    motion = human_motion(load_sequence(seq))
    if not motion.sides:
        raise HoisynthError(f"{seq}: no hand comes within 3 cm of the object; nothing to retarget")
    traj = retarget(motion, robot)
    traj.save(out)
    stats = ", ".join(f"{k} {v:.2f}" for k, v in traj.summary().items())
    typer.echo(f"wrote {out} ({robot}, hands {', '.join(traj.hands)}; {stats})")


def simulate_cmd(
    seq: Annotated[Path, typer.Argument(help="HOISequence .npz file.")],
    robot: RobotOption = "allegro",
    trials: Annotated[int, typer.Option(help="Trials (trial 0 nominal, others randomised).")] = 10,
    seed: Annotated[int, typer.Option(help="Seed of the per-trial randomisation.")] = 0,
    out: Annotated[Path | None, typer.Option("--out", "-o", help="Also write JSON here.")] = None,
    render: Annotated[
        Path | None, typer.Option(help="Also render trial 0 to this .gif (MuJoCo, offscreen).")
    ] = None,
    grasp: GraspOption = "synth",
) -> None:
    """Retarget and simulate in MuJoCo: SR (both wordings, strict), HT, drop time, knocked."""
    import os
    import sys

    if render is not None:
        if render.suffix.lower() != ".gif":
            raise HoisynthError(f"--render {render}: only .gif is written; pass a .gif name")
        _out_file(render, "--render")
        if "mujoco" not in sys.modules:
            os.environ.setdefault("MUJOCO_GL", "egl")  # headless offscreen context
    from hoisynth._io import atomic_write_text
    from hoisynth.sim.motion import human_motion, load_sequence
    from hoisynth.sim.simulate import SimConfig, simulate

    _check_robot(robot)
    _check_grasp(grasp)
    if trials < 1:
        raise HoisynthError(f"--trials {trials}: need at least 1")
    if out is not None:
        _out_file(out)
    motion = human_motion(load_sequence(seq))
    config = SimConfig(trials=trials, seed=seed, grasp=grasp)
    result = simulate(motion, robot, config)
    m = result.metrics
    typer.echo(
        f"{seq.name} {robot} hands={','.join(result.sides) or 'none'} trials={trials}: "
        f"SR {m.sr:.2f} (lift {m.sr_lift:.2f}, track {m.sr_track:.2f}), "
        f"HT|success {m.ht_success_s:.2f} s, HT share {m.ht_share:.2f}, "
        f"knocked {m.knocked_rate:.2f}; grasp {grasp}"
        + (
            f" ({result.grasp['grasp_accepted']:.0f} of {result.grasp['grasp_windows']:.0f} "
            "windows)"
            if result.grasp
            else ""
        )
        + f"; retarget {result.seconds['retarget']:.1f} s, "
        f"simulate {result.seconds['simulate']:.1f} s"
    )
    if out is not None:
        atomic_write_text(out, json.dumps(result.as_dict(), indent=1) + "\n")
        typer.echo(f"wrote {out}")
    if render is not None:
        from hoisynth.sim.render import render_trial

        render_trial(motion, result.trajectory, config, render)
        typer.echo(f"wrote {render}")


def bench_sim_cmd(
    data: Annotated[Path, typer.Option(help="Dataset folder (index.json) of test sequences.")],
    robot: Annotated[str, typer.Option(help="Comma-separated robots.")] = "allegro,shadow",
    num: Annotated[int, typer.Option(help="Sequences of the split to use (first N).")] = 5,
    split: Annotated[str, typer.Option(help="Split of --data.")] = "test",
    trials: Annotated[int, typer.Option(help="Trials per sequence.")] = 10,
    controls: Annotated[bool, typer.Option(help="Also run the negative controls.")] = True,
    grasp: GraspOption = "synth",
) -> None:
    """Seconds per sequence (10 trials) and SR/HT on ground truth and negative controls."""
    from hoisynth.sim.bench import format_bench, run_bench

    robots = [r.strip() for r in robot.split(",") if r.strip()]
    for r in robots:
        _check_robot(r)
    _check_grasp(grasp)
    rows = run_bench(
        data, robots, num=num, split=split, trials=trials, controls=controls, grasp=grasp
    )
    typer.echo(format_bench(rows))


def register(app: typer.Typer, bench_app: typer.Typer, wrap: Callable) -> None:
    """Add the commands to the CLI; ``wrap`` turns HoisynthError into exit status 2."""
    app.command("retarget")(wrap(retarget_cmd))
    app.command("simulate")(wrap(simulate_cmd))
    bench_app.command("sim")(wrap(bench_sim_cmd))
