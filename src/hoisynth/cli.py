"""The ``hoisynth`` command line: a thin layer over the library.

Every command imports what it needs lazily, so ``hoisynth --help`` stays fast. User errors
(:class:`hoisynth.errors.HoisynthError`) are printed as one line and exit with status 2.
"""

from __future__ import annotations

import functools
import sys
from collections.abc import Callable
from pathlib import Path
from typing import Annotated, Any, TypeVar

import typer

from hoisynth.errors import HoisynthError

F = TypeVar("F", bound=Callable[..., Any])

app = typer.Typer(
    help="hoisynth: text-driven 3D hand-object interaction motion synthesis.",
    no_args_is_help=True,
    add_completion=False,
    pretty_exceptions_enable=False,
)
bench_app = typer.Typer(
    help="Speed and memory benchmarks that print figures.", no_args_is_help=True
)
hands_app = typer.Typer(
    help="Hand models: render poses, list the pose library.", no_args_is_help=True
)
mesh_app = typer.Typer(help="Object meshes: validate a mesh file.", no_args_is_help=True)
objects_app = typer.Typer(help="Built-in procedural objects.", no_args_is_help=True)
seq_app = typer.Typer(help="HOISequence files: inspect.", no_args_is_help=True)
data_app = typer.Typer(help="Datasets: synthesise, prepare GRAB, statistics.", no_args_is_help=True)
app.add_typer(bench_app, name="bench")
app.add_typer(hands_app, name="hands")
app.add_typer(mesh_app, name="mesh")
app.add_typer(objects_app, name="objects")
app.add_typer(seq_app, name="seq")
app.add_typer(data_app, name="data")


def user_errors(fn: F) -> F:
    """Turn :class:`HoisynthError` into a one-line message and exit status 2."""

    @functools.wraps(fn)
    def wrapper(*args: Any, **kwargs: Any) -> Any:
        try:
            return fn(*args, **kwargs)
        except HoisynthError as exc:
            typer.echo(f"error: {exc}", err=True)
            raise typer.Exit(code=2) from None

    return wrapper  # type: ignore[return-value]


def _hand_model(model: str, mano_dir: Path | None):  # noqa: ANN202 - returns a HandModel
    if model == "openhand":
        from hoisynth.hands.openhand import OpenHand

        return OpenHand()
    if model == "mano":
        from hoisynth.hands.mano import MANOModel

        return MANOModel.from_dir(mano_dir)
    raise HoisynthError(f"unknown hand model {model!r}; use 'openhand' or 'mano'")


@app.command()
@user_errors
def info() -> None:
    """Show versions, available hand models and built-in objects."""
    import os

    import torch

    from hoisynth import __version__
    from hoisynth.data.objects import list_builtin_objects

    mano_dir = os.environ.get("HOISYNTH_MANO_DIR")
    typer.echo(
        f"hoisynth {__version__}  (python {sys.version.split()[0]}, torch {torch.__version__})"
    )
    typer.echo(f"cuda available: {torch.cuda.is_available()}")
    typer.echo("hand models: openhand (built in)" + (f", mano ({mano_dir})" if mano_dir else ""))
    names = list_builtin_objects()
    typer.echo(f"built-in objects: {len(names)} ({', '.join(names[:6])}, ...)")


# ---------------------------------------------------------------- bench
@bench_app.command("geometry")
@user_errors
def bench_geometry(
    points: Annotated[int, typer.Option(help="Number of query points.")] = 1_000_000,
    faces: Annotated[int, typer.Option(help="Target triangle count of the test mesh.")] = 5000,
    seed: Annotated[int, typer.Option(help="Random seed of the query points.")] = 0,
) -> None:
    """Queries per second of distance, signed distance and SDF-grid lookups."""
    from hoisynth.geometry.bench import format_table, run_geometry_benchmark

    rows = run_geometry_benchmark(num_points=points, target_faces=faces, seed=seed)
    typer.echo(format_table(rows))


# ---------------------------------------------------------------- hands
@hands_app.command("render")
@user_errors
def hands_render(
    out: Annotated[Path, typer.Option("--out", "-o", help="PNG file to write.")],
    pose: Annotated[str, typer.Option(help="Pose from the library (see `hands poses`).")] = "rest",
    side: Annotated[str, typer.Option(help="right or left.")] = "right",
    model: Annotated[str, typer.Option(help="openhand or mano.")] = "openhand",
    mano_dir: Annotated[
        Path | None, typer.Option(envvar="HOISYNTH_MANO_DIR", help="Folder with MANO_*.pkl.")
    ] = None,
    view: Annotated[str, typer.Option(help="front, top or side.")] = "front",
    width: Annotated[int, typer.Option(help="Image width in pixels.")] = 640,
    height: Annotated[int, typer.Option(help="Image height in pixels.")] = 480,
) -> None:
    """Render a hand in a library pose to a PNG (offscreen, no GPU)."""
    import torch

    from hoisynth.hands.openhand import openhand_pose
    from hoisynth.viz.render import HAND_TO_WORLD_DORSAL, render_meshes, save_png

    if side not in ("right", "left"):
        raise HoisynthError(f"unknown side {side!r}; use 'right' or 'left'")
    hand = _hand_model(model, mano_dir)
    full_pose = torch.as_tensor(openhand_pose(pose, side), dtype=hand.dtype).reshape(1, 45)
    output = hand(torch.zeros(1, 3), hand.encode_hand_pose(full_pose, side), side=side)
    # Show the hand fingers-up, palm toward the camera (the renderer's world is y-up).
    verts = output.vertices[0].detach().double().numpy() @ HAND_TO_WORLD_DORSAL.T
    if side == "left":  # the left hand's fingers point along -x: turn it 180 degrees in view
        verts[:, :2] *= -1.0
    image = render_meshes(
        [(verts, output.faces.numpy(), (0.93, 0.75, 0.62))],
        width=width,
        height=height,
        view=view,
    )
    save_png(image, out)
    typer.echo(f"wrote {out}")


@hands_app.command("poses")
@user_errors
def hands_poses() -> None:
    """List the named poses of the built-in pose library."""
    from hoisynth.hands.openhand import openhand_pose_names

    for name in openhand_pose_names():
        typer.echo(name)


# ---------------------------------------------------------------- meshes and objects
@mesh_app.command("check")
@user_errors
def mesh_check(
    path: Annotated[Path, typer.Argument(help="Mesh file (.obj, .ply, .stl, .glb).")],
    units: Annotated[str, typer.Option(help="auto, m, cm or mm.")] = "auto",
) -> None:
    """Load and validate an object mesh; print its size and triangle count."""
    from hoisynth.geometry.mesh import ObjectMesh

    mesh = ObjectMesh.load(path, units=units)
    ext = ", ".join(f"{e * 100:.1f}" for e in mesh.extents)
    typer.echo(
        f"ok: {path.name}: {len(mesh.vertices)} vertices, {len(mesh.faces)} faces, "
        f"extents ({ext}) cm, volume {mesh.volume * 1e6:.1f} cm^3, watertight"
    )


@objects_app.command("list")
@user_errors
def objects_list() -> None:
    """List the names of the built-in objects (family_size)."""
    from hoisynth.data.objects import list_builtin_objects, object_split

    split = object_split()
    test = set(split["test"])
    for name in list_builtin_objects():
        typer.echo(f"{name}\t{'test (unseen)' if name in test else 'train'}")


@objects_app.command("export")
@user_errors
def objects_export(
    name: Annotated[str, typer.Argument(help="Built-in object name, e.g. mug_medium.")],
    out: Annotated[Path, typer.Option("--out", "-o", help="Mesh file to write (.obj/.ply/.stl).")],
) -> None:
    """Write a built-in object's mesh to a file."""
    from hoisynth._io import atomic_write_bytes
    from hoisynth.data.objects import builtin_object

    obj = builtin_object(name)
    suffix = out.suffix.lower().lstrip(".")
    if suffix not in ("obj", "ply", "stl", "glb"):
        raise HoisynthError(
            f"unsupported mesh extension {out.suffix!r}; use .obj, .ply, .stl or .glb"
        )
    data = obj.mesh.export(file_type=suffix)
    atomic_write_bytes(out, data.encode() if isinstance(data, str) else data)
    typer.echo(f"wrote {out}")


# ---------------------------------------------------------------- sequences
@seq_app.command("info")
@user_errors
def seq_info(path: Annotated[Path, typer.Argument(help="HOISequence .npz file.")]) -> None:
    """Print a summary of a HOISequence file."""
    from hoisynth.data.sequence import HOISequence

    seq = HOISequence.load(path)
    typer.echo(f"{path.name}: {seq.num_frames} frames at {seq.fps:g} fps, object {seq.object_name}")
    typer.echo(f"hand model: {seq.hand_model}; labels: {seq.labels}")
    for level, texts in seq.texts.items():
        for text in texts:
            typer.echo(f"  [{level}] {text}")


# ---------------------------------------------------------------- datasets
@data_app.command("synth")
@user_errors
def data_synth(
    out: Annotated[Path, typer.Option("--out", "-o", help="Empty folder to write the dataset to.")],
    num: Annotated[int, typer.Option(help="Number of training sequences.")] = 2000,
    num_test: Annotated[int, typer.Option(help="Number of test sequences (unseen objects).")] = 400,
    seed: Annotated[int, typer.Option(help="Random seed (same seed, same dataset).")] = 0,
    fps: Annotated[float, typer.Option(help="Frame rate.")] = 20.0,
    workers: Annotated[int, typer.Option(help="Worker processes.")] = 2,
    objects: Annotated[
        str | None, typer.Option(help="Comma-separated object names to restrict to.")
    ] = None,
) -> None:
    """Generate the synthetic HOI dataset (the embedded default training data)."""
    from hoisynth.data.synth.generate import SynthConfig, generate_dataset

    if num < 0 or num_test < 0:
        raise HoisynthError("--num and --num-test must be >= 0")
    config = SynthConfig(
        num_train=num,
        num_test=num_test,
        seed=seed,
        fps=fps,
        workers=workers,
        objects=[o.strip() for o in objects.split(",")] if objects else None,
    )
    path = generate_dataset(out, config)
    typer.echo(f"wrote {num + num_test} sequences to {path}")


@data_app.command("stats")
@user_errors
def data_stats(
    directory: Annotated[Path, typer.Argument(help="Dataset folder (with index.json).")],
    max_sequences: Annotated[
        int, typer.Option(help="Sequences to measure quality on (0: labels only, -1: all).")
    ] = 200,
    stride: Annotated[int, typer.Option(help="Measure every k-th frame.")] = 2,
) -> None:
    """Label counts and ground-truth quality (penetration depth, contact while holding)."""
    from hoisynth.data.stats import dataset_stats, format_stats

    stats = dataset_stats(
        directory, max_sequences=None if max_sequences < 0 else max_sequences, stride=stride
    )
    typer.echo(format_stats(stats))


def main() -> None:  # pragma: no cover - console entry point alias
    app()


if __name__ == "__main__":  # pragma: no cover
    main()
