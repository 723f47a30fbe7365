"""The ``hoisynth`` command line: a thin layer over the library.

Every command imports what it needs lazily, so ``hoisynth --help`` stays fast. User errors
(:class:`hoisynth.errors.HoisynthError`) are printed as one line and exit with status 2.
"""

from __future__ import annotations

import contextlib
import functools
import os
import sys
import warnings
from collections.abc import Callable, Iterator
from pathlib import Path
from typing import TYPE_CHECKING, Annotated, Any, TypeVar

import typer

from hoisynth.errors import HoisynthError

if TYPE_CHECKING:
    from tqdm import tqdm

    from hoisynth.geometry.mesh import ObjectMesh
    from hoisynth.geometry.mesh_import import MeshImportOptions
    from hoisynth.hands.base import HandModel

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
scene_app = typer.Typer(
    help="Scene-conditioned models: fine-tune, measure (docs/scenes.md).", no_args_is_help=True
)
app.add_typer(scene_app, name="scene")
recognizer_app = typer.Typer(
    help="The action-recognition evaluator (AR/FID/KID/DIV/MM features).", no_args_is_help=True
)
app.add_typer(recognizer_app, name="recognizer")
evaluator_app = typer.Typer(
    help="The motion-text evaluator (direction-aware AR, FID-MT, R-precision).",
    no_args_is_help=True,
)
app.add_typer(evaluator_app, name="evaluator")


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


def _register_sim() -> None:
    """``retarget``, ``simulate`` and ``bench sim`` live in hoisynth.sim.commands."""
    from hoisynth.sim.commands import register

    register(app, bench_app, user_errors)


_register_sim()


HandModelOption = Annotated[
    str | None,
    typer.Option(
        "--hand-model",
        help="Hand model: openhand or mano (default: the one the model, dataset or sequence "
        "records).",
    ),
]
ManoDirOption = Annotated[
    Path | None,
    typer.Option(
        "--mano-dir",
        envvar="HOISYNTH_MANO_DIR",
        help="Folder with MANO_RIGHT.pkl and MANO_LEFT.pkl (for the mano hand model).",
    ),
]
ProtocolOption = Annotated[
    list[str] | None,
    typer.Option(
        "--protocol",
        help="Physical-metric protocol: hoisynth (default), diffh2o or flowhoi (the papers' "
        "frames, hand aggregation and definitions; docs/benchmark.md); repeat or comma-separate "
        "for several side by side.",
    ),
]
EvaluatorOption = Annotated[
    str | None,
    typer.Option(
        "--evaluator",
        help="Motion-text evaluator for AR dir / FID-MT / KID-MT / R-precision / matching score: "
        "'default' (shipped), a path, or 'none'.",
    ),
]
ShellVoxelsOption = Annotated[
    bool,
    typer.Option(
        "--shell-voxels",
        help="IV of the diffh2o/flowhoi protocols by DiffH2O's released code's surface-shell "
        "voxels (to compare with its tables; undercounts deep penetration).",
    ),
]


def _hand_model(model: str, mano_dir: Path | None) -> HandModel:
    from hoisynth import hands

    return hands.create(model, mano_dir)


def _check_hand_name(name: str | None) -> str | None:
    """A ``--hand-model`` value checked before any work (None: the recorded one)."""
    from hoisynth import hands

    return None if name is None else hands.check_name(name)


def _sequence_hand_model(
    paths: list[Path], name: str | None, mano_dir: Path | None
) -> HandModel | None:
    """The hand model to show sequence files with: ``--hand-model``, else the files' own when
    they agree; None leaves the choice to the viewer (each sequence's own model)."""
    from hoisynth import hands
    from hoisynth.data.sequence import HOISequence

    if name is None and mano_dir is None:
        return None  # each sequence's own model (MANO would need a folder)
    if name is None:
        names = {HOISequence.load(p).hand_model for p in paths}
        if len(names) != 1:
            return None
        name = names.pop()
    return hands.create(hands.check_name(name), mano_dir, flat_hand_mean=True)


@app.command()
@user_errors
def info() -> None:
    """Show versions, available hand models and built-in objects."""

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


@bench_app.command("scene")
@user_errors
def bench_scene(
    probe: Annotated[
        bool, typer.Option(help="Also train the goal-localisation probe of each scene encoder.")
    ] = False,
    steps: Annotated[int, typer.Option(help="Probe training steps per encoder.")] = 300,
    seed: Annotated[int, typer.Option(help="Random seed.")] = 0,
) -> None:
    """Seconds per scene step (sampling, FPS, features, encoders, SDF); --probe: encoder ablation."""
    import torch

    from hoisynth.scene.bench import format_rows, run_scene_benchmark

    torch.set_num_threads(1)
    typer.echo(format_rows(run_scene_benchmark(seed=seed)))
    if probe:
        from hoisynth.scene.probe import format_probe, run_goal_probe

        typer.echo(format_probe(run_goal_probe(steps=steps, seed=seed)))


def _named_folder(item: str, bare: bool = False) -> tuple[str, str]:
    """``--model NAME=FOLDER`` as (name, folder); with ``bare`` a lone FOLDER names itself."""
    if bare and "=" not in item:
        return item, item
    name, sep, folder = item.partition("=")
    if not sep or not name or not folder:
        raise HoisynthError(f"--model {item!r}: write NAME=FOLDER, e.g. scene=runs/scene")
    return name, folder


@scene_app.command(
    "train", context_settings={"allow_extra_args": True, "ignore_unknown_options": True}
)
@user_errors
def scene_train(
    ctx: typer.Context,
    out: Annotated[Path, typer.Option("--out", "-o", help="Run folder (its full stage).")],
    data: Annotated[
        Path | None, typer.Option(help="Scene dataset folder (data synth --scenes).")
    ] = None,
    encoder: Annotated[
        str, typer.Option(help="Scene encoder: pointnet, fused, or none (the control).")
    ] = "pointnet",
    init_from: Annotated[
        str, typer.Option(help="Stage to start from: 'default' (the shipped full stage) or a run.")
    ] = "default",
    resume: Annotated[bool, typer.Option(help="Continue the run in --out exactly.")] = False,
    export: Annotated[
        Path | None,
        typer.Option(help="Also write a model folder (shipped grasp stage + this full stage)."),
    ] = None,
) -> None:
    """Fine-tune the interaction stage with a scene encoder; KEY=VALUE arguments override the
    config (e.g. max_steps=300)."""
    from hoisynth.scene.training import export_scene_model, train_scene_stage

    if not resume:
        _check_output_folder(out)
    start = init_from
    if init_from == "default":
        from hoisynth.pipeline.core import DEFAULT_MODEL_DIR

        start = str(DEFAULT_MODEL_DIR / "full")
    result = train_scene_stage(data, out, encoder, start, list(ctx.args), resume)
    typer.echo(f"trained {out} to step {result.step}")
    if export is not None:
        base = "default" if init_from == "default" else Path(init_from).parent
        typer.echo(f"wrote {export_scene_model(out, base, export)} (use --model with it)")


@scene_app.command("eval")
@user_errors
def scene_eval(
    data: Annotated[
        list[Path], typer.Option(help="Scene dataset folder (its test split); repeatable.")
    ],
    model: Annotated[
        list[str] | None,
        typer.Option(
            help="NAME=FOLDER of a model folder ('default': the shipped one); FOLDER@full or "
            "FOLDER@goal runs it with scene guidance; repeat for each model."
        ),
    ] = None,
    num: Annotated[int | None, typer.Option(help="Only the first N sequences of each.")] = None,
    split: Annotated[str, typer.Option(help="Dataset split.")] = "test",
    seed: Annotated[int, typer.Option(help="Sampling seed (the same for every model).")] = 0,
    out: Annotated[Path | None, typer.Option(help="Also write the figures as JSON.")] = None,
) -> None:
    """Hand/object-scene collision rates and goal reaching of models on unseen scenes."""
    import json

    from hoisynth._io import atomic_write_text
    from hoisynth.scene.evaluate import evaluate_scene_generation, format_scene_table

    models = dict(_named_folder(item) for item in model or [])
    results = evaluate_scene_generation(list(data), models, split, num, seed)
    if out is not None:
        atomic_write_text(out, json.dumps(results, indent=2))
    typer.echo(format_scene_table(results))


@bench_app.command("reconstruct")
@user_errors
def bench_reconstruct(
    data: Annotated[Path, typer.Option(help="Synthetic dataset folder (its test split is used).")],
    num: Annotated[int, typer.Option(help="Sequences to reconstruct.")] = 20,
    noise: Annotated[str, typer.Option(help="Comma-separated keypoint noise levels in mm.")] = (
        "0,5,10,20"
    ),
    seed: Annotated[int, typer.Option(help="Noise seed (same seed, same figures).")] = 0,
    method: Annotated[str, typer.Option(help="contact (default) or paper (the earlier rule).")] = (
        "contact"
    ),
    video: Annotated[
        bool, typer.Option(help="Render single-hand sequences, run the video path (video extra).")
    ] = False,
    landmarks_cache: Annotated[
        Path | None, typer.Option(help="--video: keep/reuse the landmarks in this folder.")
    ] = None,
    fit_cache: Annotated[
        Path | None, typer.Option(help="Keep/reuse the hand fits in this folder (tracks, video).")
    ] = None,
) -> None:
    """Reconstruct noisy tracks (or rendered videos) of ground-truth sequences against truth."""
    from hoisynth.reconstruct.bench import (
        baseline_config,
        format_table,
        load_sequences,
        run_reconstruct_benchmark,
    )
    from hoisynth.reconstruct.pipeline import ReconstructConfig

    if method not in ("contact", "paper"):
        raise HoisynthError(f"--method {method!r} is unknown; use contact or paper")
    levels = [float(x) for x in noise.split(",") if x.strip()]
    config = baseline_config() if method == "paper" else ReconstructConfig()
    if video:
        from hoisynth.reconstruct.video import landmarker_model_path
        from hoisynth.reconstruct.video_bench import (
            format_video_table,
            run_video_benchmark,
            single_hand_sequences,
        )

        landmarker_model_path()  # the extra is installed, before any work
        seqs = single_hand_sequences(load_sequences(data, 10**9))[:num]
        if not seqs:
            raise HoisynthError(f"--data {data} holds no single-hand sequences; run hoisynth "
                                "data synth first")  # fmt: skip
        rows = run_video_benchmark(seqs, config, landmarks_cache=landmarks_cache,
                                   fit_cache=fit_cache)  # fmt: skip
        typer.echo(format_video_table(rows))
        return
    seqs = load_sequences(data, num)
    if not seqs:
        raise HoisynthError(f"--data {data} holds no sequences; run hoisynth data synth first")
    rows = run_reconstruct_benchmark(seqs, levels, seed=seed, config=config, fit_cache=fit_cache)
    typer.echo(format_table(rows))


@bench_app.command("sampling")
@user_errors
def bench_sampling(
    backbone: Annotated[str, typer.Option(help="Backbone preset to time.")] = "dit-tiny",
    frames: Annotated[int, typer.Option(help="Frames per sequence.")] = 200,
    device: Annotated[str, typer.Option(help="cpu or cuda.")] = "cpu",
) -> None:
    """Network evaluations and seconds per sequence of DDPM-1000, DDIM-50, Euler-50, Heun-10."""
    from hoisynth.generative.bench import format_sampling_table, run_sampling_benchmark

    rows = run_sampling_benchmark(backbone=backbone, frames=frames, device=device)
    typer.echo(format_sampling_table(rows, backbone))


@bench_app.command("eval")
@user_errors
def bench_eval(
    frames: Annotated[int, typer.Option(help="Frames of the test sequence.")] = 200,
    pitch: Annotated[float, typer.Option(help="Voxel pitch of IV in metres.")] = 0.005,
    data: Annotated[
        Path | None,
        typer.Option(help="Also time the per-sequence metrics of a whole dataset split."),
    ] = None,
    split: Annotated[str, typer.Option(help="Split of --data.")] = "test",
    workers: Annotated[int, typer.Option(help="Processes for --data.")] = 1,
) -> None:
    """Seconds per sequence of the physical metrics on every frame (two hands); with --data,
    the physical + motion metrics of every sequence of a split (the benchmark's evaluation)."""
    import time

    from hoisynth.eval import benchmark_physical

    typer.echo(benchmark_physical(num_frames=frames, pitch_m=pitch).summary())
    if data is None:
        return
    from hoisynth.data.sequence import HOISequence
    from hoisynth.eval.benchmark import evaluate_all
    from hoisynth.eval.physical import PhysicalConfig
    from hoisynth.eval.records import split_records
    from hoisynth.eval.report import EvalConfig

    records = split_records(data, split)
    t0 = time.perf_counter()
    seqs = [HOISequence.load(data / r.file) for r in records]
    cfg = EvalConfig(physical=PhysicalConfig(pitch_m=pitch))
    evaluate_all(seqs, [r.file for r in records], cfg, workers, f"eval {split}")
    total = time.perf_counter() - t0
    frames_total = sum(s.num_frames for s in seqs)
    typer.echo(
        f"{split} split of {data}: {len(seqs)} sequences ({frames_total} frames, every frame) in "
        f"{total:.1f} s with {workers} worker(s): {total / len(seqs):.3f} s per sequence"
    )


@bench_app.command("paraphrases")
@user_errors
def bench_paraphrases(
    model: Annotated[
        list[str],
        typer.Option(help="NAME=FOLDER (or a folder, or 'default'); repeat to compare models."),
    ],
    split: Annotated[str, typer.Option(help="Half of the paraphrase set: dev or test.")] = "test",
    seed: Annotated[int, typer.Option(help="Seed of the first prompt (row k: seed + k).")] = 0,
    limit: Annotated[int, typer.Option(help="Only the first N prompts (0: all).")] = 0,
    out: Annotated[
        Path | None, typer.Option(help="Also write every prompt's result as JSON here.")
    ] = None,
) -> None:
    """Generate one motion per sentence of the hand-written paraphrase set (on its object) and
    read it back: recognizer AR, the motion-text evaluator's AR and AR dir, named hands, the
    functional checks; for all sentences and for those sharing no word 4-gram with the captions."""
    import json

    from hoisynth.eval.paraphrases import (
        evaluate_paraphrases,
        load_paraphrase_set,
        template_overlap,
    )
    from hoisynth.pipeline import HOIPipeline

    prompts = load_paraphrase_set(split)
    if limit > 0:
        prompts = prompts[:limit]
    fair = [not o for o in template_overlap(prompts)]
    keys = ("n", "ar", "ar_evaluator", "ar_dir", "hands", "action_check_ok", "put_down_ok")
    rows, report = [], {}
    for spec in model:
        name, folder = _named_folder(spec, bare=True)
        pipe = HOIPipeline.from_pretrained(folder)
        res = evaluate_paraphrases(pipe, prompts, seed=seed, evaluator="default")
        subsets = {"all": res.summary(), "share nothing": res.summary(fair)}
        for subset, values in subsets.items():
            cells = [f"{values.get(k, float('nan')):.3g}" for k in keys]
            rows.append(f"| {name} | {subset} | " + " | ".join(cells) + " |")
        report[name] = {
            "model": folder,
            "summary": subsets,
            "prompts": [
                {"text": p.text, "object": p.object, "action": p.action, "hands": p.hands,
                 "share_nothing": f, "recognized": r, "evaluator": e, "forward_prob": fp,
                 "active_hands": h}
                for p, f, r, e, fp, h in zip(prompts, fair, res.recognized,
                                             res.evaluator_actions, res.forward_prob,
                                             res.active_hands, strict=True)
            ],
        }  # fmt: skip
    header = "| model | prompts | " + " | ".join(keys) + " |"
    typer.echo("\n".join([header, "|---" * (len(keys) + 2) + "|", *rows]))
    if out is not None:
        from hoisynth._io import atomic_write_text

        atomic_write_text(out, json.dumps(report, indent=1, default=float))
        typer.echo(f"wrote {out}")


@bench_app.command("denoising")
@user_errors
def bench_denoising(
    data: Annotated[Path, typer.Option(help="Dataset folder (its --split sequences are noised).")],
    model: Annotated[
        list[str], typer.Option(help="NAME=FOLDER (or a folder, or 'default'); repeatable.")
    ] = ["default"],  # noqa: B006 - typer needs a list default
    split: Annotated[str, typer.Option(help="Split of --data.")] = "test",
    num: Annotated[int, typer.Option(help="First N sequences of the split.")] = 16,
    taus: Annotated[str, typer.Option(help="Comma-separated flow times in (0, 1).")] = (
        "0.5,0.7,0.8,0.9,0.95,0.98"
    ),
    groups: Annotated[bool, typer.Option(help="Also the ratio per feature group.")] = False,
    seed: Annotated[int, typer.Option(help="Seed of the noise.")] = 0,
) -> None:
    """Error of the interaction stage's clean estimate against the identity x_tau / tau, per
    noise level, on noised real sequences: where the network is worse than its own input, the
    last sampling steps erase detail (docs/default_model.md)."""
    from hoisynth.data.sequence import HOISequence
    from hoisynth.eval.denoising import denoising_errors, format_denoising_table
    from hoisynth.eval.records import split_records
    from hoisynth.pipeline import HOIPipeline

    try:
        levels = [float(t) for t in taus.split(",") if t.strip()]
    except ValueError:
        raise HoisynthError(
            f"--taus {taus!r}: give comma-separated numbers, e.g. 0.9,0.95"
        ) from None
    records = split_records(data, split)[: max(num, 1)]
    seqs = [HOISequence.load(data / r.file) for r in records]
    for spec in model:
        name, folder = _named_folder(spec, bare=True)
        rows = denoising_errors(HOIPipeline.from_pretrained(folder), seqs, levels, seed)
        typer.echo(f"{name}: {len(seqs)} {split} sequences of {data}")
        typer.echo(format_denoising_table(rows, groups))


@bench_app.command("generate")
@user_errors
def bench_generate(
    text: Annotated[
        str, typer.Option(help="Prompt.")
    ] = "The person picks up the mug with their right hand and drinks from it.",
    object_: Annotated[
        str, typer.Option("--object", help="Object name or mesh file.")
    ] = "mug_medium",
    checkpoint: Annotated[str, typer.Option(help="Model folder or 'default'.")] = "default",
    repeats: Annotated[int, typer.Option(help="Timed generations after the first.")] = 3,
    steps: Annotated[int | None, typer.Option(help="Sampling steps per stage.")] = None,
    no_refine: Annotated[
        bool, typer.Option(help="Time it without the contact refinement.")
    ] = False,
    processes: Annotated[
        int,
        typer.Option(
            help="Time N fresh processes (imports, load and first sequence each) and print the "
            "median, min and max: robust figures on a busy machine."
        ),
    ] = 0,
    json_out: Annotated[
        bool, typer.Option("--json", help="Print the figures as one JSON line.")
    ] = False,
    threads: Annotated[
        int | None, typer.Option(min=1, help="CPU threads (default: as `generate` chooses).")
    ] = None,
    scene: Annotated[
        Path | None,
        typer.Option(
            help="Scene file: time `generate --scene` (scene guidance; the prompt "
            "names one of its goals)."
        ),
    ] = None,
) -> None:
    """End-to-end time of one sequence: imports, model and text-encoder load, then generation,
    with the first sequence's time per phase (sampling, refinement, contact track, ...) in wall
    and CPU seconds."""
    import json
    import time

    from hoisynth.threads import set_threads

    if processes > 0:
        import resource
        import statistics
        import subprocess
        import sys

        cmd = [sys.executable, "-m", "hoisynth.cli", "bench", "generate", "--json",
               "--repeats", "0", "--text", text, "--object", object_, "--checkpoint", checkpoint]  # fmt: skip
        cmd += (["--steps", str(steps)] if steps else []) + (["--no-refine"] if no_refine else [])
        cmd += ["--threads", str(threads)] if threads else []
        cmd += ["--scene", str(scene)] if scene is not None else []
        runs = []
        for _ in range(processes):
            start = time.perf_counter()
            before = resource.getrusage(resource.RUSAGE_CHILDREN)
            done = subprocess.run(cmd, capture_output=True, text=True)
            wall = time.perf_counter() - start
            after = resource.getrusage(resource.RUSAGE_CHILDREN)
            cpu = (after.ru_utime - before.ru_utime) + (after.ru_stime - before.ru_stime)
            if done.returncode != 0:
                raise HoisynthError(f"a timed process failed: {done.stderr.strip()[-300:]}")
            runs.append({**json.loads(done.stdout.strip().splitlines()[-1]), "process_s": wall,
                         "process_cpu_s": cpu})  # fmt: skip
        labels = {"load_s": "imports + model load", "first_sequence_s": "first sequence",
                  "end_to_end_s": "end to end (imports, load, first sequence)",
                  "end_to_end_cpu_s": "end to end, CPU (user + sys, all threads)",
                  "process_s": "whole process (interpreter start to exit)",
                  "process_cpu_s": "whole process, CPU (user + sys)"}  # fmt: skip
        for key, label in labels.items():
            vals = [r[key] for r in runs]
            typer.echo(f"{label}: median {statistics.median(vals):.3f} s "
                       f"(min {min(vals):.3f}, max {max(vals):.3f}) over {processes} processes")  # fmt: skip
        typer.echo("first sequence per phase, median over the processes:")
        typer.echo(_median_phases([r["phases"] for r in runs]))
        fast = runs[-1]
        typer.echo(f"shipped mesh/SDF/BPS used: {fast['shipped_mesh']}/{fast['shipped_sdf']}/"
                   f"{fast['shipped_bps']}; mesh libraries imported: "
                   f"{', '.join(fast['mesh_libraries']) or 'none'}; threads {fast['threads']}; "
                   f"load average {_load_average()}")  # fmt: skip
        return
    t0 = time.perf_counter()  # before torch is imported (set_threads imports it)
    c0 = time.process_time()
    num_threads = set_threads(threads)
    from hoisynth.pipeline import HOIPipeline

    pipe = HOIPipeline.from_pretrained(checkpoint)
    t1 = time.perf_counter()
    pipe.text_encoder  # noqa: B018 - load it now, to time it
    t2 = time.perf_counter()
    from hoisynth.pipeline import GenerationConfig
    from hoisynth.pipeline.phases import phase_times

    config = GenerationConfig(steps=steps, refine_contacts=not no_refine)
    if scene is not None:  # as `generate --scene` does it (scene guidance with these weights)
        config = _bench_scene_config(config, scene, checkpoint, text)
    scene_phases = {  # scene guidance's parts (the guide's own functions)
        "scene.plan": ("hoisynth.pipeline.core", "HOIPipeline._guide_callback"),
        "scene.path": ("hoisynth.scene.guidance", "_PathImpute.__call__"),
        "scene.clearance": ("hoisynth.scene.guidance", "_HandClearance.__call__"),
        "scene.finish": ("hoisynth.scene.guidance", "SceneGuidance.finish"),
    }
    with phase_times(scene_phases if scene is not None else None) as phases:
        pipe.generate(text, object_, 1, 0, config)
    t3 = time.perf_counter()
    c3 = time.process_time()
    times = []
    for k in range(repeats):
        s = time.perf_counter()
        pipe.generate(text, object_, 1, k + 1, config)
        times.append(time.perf_counter() - s)
    fast = {**_fast_path(pipe, object_), "threads": num_threads}
    if json_out:
        figures = {"load_s": t2 - t0, "first_sequence_s": t3 - t2, "end_to_end_s": t3 - t0,
                   "end_to_end_cpu_s": c3 - c0}  # fmt: skip
        if times:
            figures["next_sequence_s"] = sorted(times)[len(times) // 2]
        typer.echo(json.dumps({**{k: round(v, 4) for k, v in figures.items()}, **fast,
                               "phases": phases.as_dict()}))  # fmt: skip
        return
    typer.echo(f"model load {t1 - t0:.3f} s, text encoder load {t2 - t1:.3f} s, "
               f"first sequence {t3 - t2:.3f} s; end to end (load + first) {t3 - t0:.3f} s, "
               f"{c3 - c0:.3f} s CPU ({num_threads} thread(s), load average "
               f"{_load_average()})")  # fmt: skip
    typer.echo("first sequence per phase:")
    typer.echo(phases.format())
    yes = {True: "yes", False: "no"}
    typer.echo(f"shipped assets used: mesh {yes[fast['shipped_mesh']]}, SDF grid "
               f"{yes[fast['shipped_sdf']]}, BPS code {yes[fast['shipped_bps']]}; mesh libraries "
               f"imported: {', '.join(fast['mesh_libraries']) or 'none'}")  # fmt: skip
    if times:
        typer.echo(f"next sequences: median {sorted(times)[len(times) // 2]:.3f} s over {repeats}")


def _bench_scene_config(config: Any, scene: Path, checkpoint: str, text: str) -> Any:
    """``config`` with the scene guidance `generate --scene` runs for this model and prompt."""
    from dataclasses import replace

    from hoisynth.scene.format import load_scene
    from hoisynth.scene.generation import check_scene_generation
    from hoisynth.scene.guidance import SceneGuidance

    info, preset = check_scene_generation(scene, checkpoint, "auto", [text])
    if info is not None or preset is None:
        raise HoisynthError(
            f"bench generate --scene times scene guidance; {checkpoint} is a scene model "
            "(time it with `generate --scene` instead)"
        )
    return replace(config, scene_guidance=SceneGuidance(load_scene(scene), text, preset))


def _load_average() -> str:
    try:
        return ", ".join(f"{v:.2f}" for v in os.getloadavg())
    except OSError:
        return "unknown"


def _median_phases(runs: list[dict[str, dict[str, float]]]) -> str:
    """Per phase the median wall and CPU seconds over processes (``--json``'s ``phases``)."""
    import statistics

    names = list(dict.fromkeys(n for r in runs for n in r))
    lines = [f"{'phase':<20} {'wall s':>7} {'cpu s':>7}"]
    for n in names:
        wall = statistics.median(r.get(n, {}).get("wall_s", 0.0) for r in runs)
        cpu = statistics.median(r.get(n, {}).get("cpu_s", 0.0) for r in runs)
        lines.append(f"{n:<20} {wall:7.3f} {cpu:7.3f}")
    return "\n".join(lines)


def _fast_path(pipe: Any, object_: str) -> dict[str, Any]:
    """Whether generating from ``object_`` used the shipped mesh, SDF grid and BPS code, and
    which mesh libraries the run imported (none on the fast path of a built-in object)."""
    from hoisynth.data.builtin_meshes import load_builtin_mesh, shipped_bps_code, shipped_sdf
    from hoisynth.pipeline import placed_object
    from hoisynth.refine import RefineConfig, grid_padding

    libraries = sorted(
        m for m in ("trimesh", "igl", "scipy.spatial", "scipy.ndimage") if m in sys.modules
    )  # read before the checks below, which import nothing more for a built-in object
    builtin = load_builtin_mesh(object_) is not None
    mesh = placed_object(object_)
    cfg = RefineConfig()
    return {
        "shipped_mesh": builtin,
        "shipped_sdf": shipped_sdf(mesh, cfg.grid_resolution, grid_padding(cfg)) is not None,
        "shipped_bps": shipped_bps_code(mesh, pipe.bps) is not None,
        "mesh_libraries": libraries,
    }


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
    _check_output_file(out)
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
UnitsOption = Annotated[
    str,
    typer.Option(
        "--units",
        help="Unit of a mesh file's coordinates: auto (the one of m/cm/mm giving a graspable "
        "3-60 cm object), m, cm or mm.",
    ),
]
ScaleOption = Annotated[
    float | None,
    typer.Option("--scale", help="Factor applied to a mesh file after --units (e.g. 0.05)."),
]
UpOption = Annotated[
    str, typer.Option("--up", help="Up axis of a mesh file: z, or y (glTF, many .obj exports).")
]
RepairOption = Annotated[
    bool,
    typer.Option(
        "--repair", help="Close an open or non-manifold mesh file (hole filling, else remeshing)."
    ),
]


def _mesh_options(units: str, scale: float | None, up: str, repair: bool) -> MeshImportOptions:
    from hoisynth.geometry.mesh_import import MeshImportOptions

    return MeshImportOptions(units=units, scale=scale, up=up, repair=repair)  # type: ignore[arg-type]


def _import_objects(names: list[str], options: MeshImportOptions) -> dict[str, ObjectMesh | str]:
    """Each mesh file among ``names`` imported once (with a line on what was done), built-in
    names kept as they are: ``{name: ObjectMesh or name}``."""
    from hoisynth.geometry.mesh import SUPPORTED_SUFFIXES, import_mesh

    objects: dict = {}
    for name in dict.fromkeys(names):
        if Path(name).suffix.lower() not in SUPPORTED_SUFFIXES:
            if not options.is_default:
                raise HoisynthError(
                    f"--units/--scale/--up/--repair apply to mesh files; '{name}' is a built-in "
                    "object (metres, z-up, closed): drop them or pass a mesh file"
                )
            objects[name] = name
            continue
        imported = import_mesh(name, options)
        report = imported.report
        if (report.units_auto and report.units != "m") or report.scale != 1 or report.up != "z":
            typer.echo(f"{Path(name).name}: {report.describe()}", err=True)
        if report.repair:
            typer.echo(f"{Path(name).name}: repaired: {report.repair}", err=True)
        for note in report.notes:
            typer.echo(f"{Path(name).name}: note: {note}", err=True)
        objects[name] = imported.mesh
    return objects


@mesh_app.command("check")
@user_errors
def mesh_check(
    path: Annotated[Path, typer.Argument(help="Mesh file (.obj, .ply, .stl, .glb).")],
    units: UnitsOption = "auto",
    scale: ScaleOption = None,
    up: UpOption = "z",
    repair: RepairOption = False,
) -> None:
    """Load and validate an object mesh: size, units, up axis, watertightness (and repair)."""
    from hoisynth.geometry.mesh import import_mesh

    imported = import_mesh(path, _mesh_options(units, scale, up, repair))
    mesh, report = imported.mesh, imported.report
    ext = ", ".join(f"{e * 100:.1f}" for e in mesh.extents)
    if report.repair:
        typer.echo(f"repaired: {report.repair}")
    typer.echo(
        f"ok: {path.name}: {len(mesh.vertices)} vertices, {len(mesh.faces)} faces, "
        f"extents ({ext}) cm, volume {mesh.volume * 1e6:.1f} cm^3, watertight; "
        f"{report.describe()}"
    )
    for note in report.notes:
        typer.echo(f"note: {note}")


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
    _check_output_file(out)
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
@app.command()
@user_errors
def render(
    sequence: Annotated[Path, typer.Argument(help="HOISequence .npz file.")],
    out: Annotated[Path, typer.Option("--out", "-o", help=".gif, .mp4 or .png (key-frame strip).")],
    views: Annotated[
        str, typer.Option(help="Comma-separated: front, top, side, back, left.")
    ] = "front",
    fps: Annotated[float | None, typer.Option(help="Playback rate (default: real time).")] = None,
    time_coding: Annotated[
        bool, typer.Option(help="PNG: overlay key frames, lighter = earlier.")
    ] = False,
    stride: Annotated[int, typer.Option(help="Render every k-th frame.")] = 1,
    width: Annotated[int, typer.Option(help="Width of each view in pixels.")] = 320,
    height: Annotated[int, typer.Option(help="Height of each view in pixels.")] = 240,
    hand_model: HandModelOption = None,
    mano_dir: ManoDirOption = None,
) -> None:
    """Render a sequence offscreen to a video, GIF or key-frame strip (no GPU, no display)."""
    _check_output_file(out)
    from hoisynth.viz.video import render_file

    hand = _sequence_hand_model([sequence], hand_model, mano_dir) if sequence.is_file() else None
    path = render_file(sequence, out, views=views, fps=fps, time_coding=time_coding,
                       stride=stride, width=width, height=height, hand_model=hand)  # fmt: skip
    typer.echo(f"wrote {path}")


@app.command()
@user_errors
def view(
    paths: Annotated[list[Path], typer.Argument(help="HOISequence .npz files to show.")],
    port: Annotated[int, typer.Option(help="Port on 127.0.0.1 (0: any free port).")] = 0,
    overlay: Annotated[
        bool, typer.Option(help="Overlay the sequences instead of side by side.")
    ] = False,
    hand_model: HandModelOption = None,
    mano_dir: ManoDirOption = None,
) -> None:
    """Serve a local 3D viewer page (127.0.0.1 only) for one or several sequences."""
    from hoisynth.viz.web import serve

    hand = _sequence_hand_model([p for p in paths if p.is_file()], hand_model, mano_dir)
    serve(paths, port=port, layout="overlay" if overlay else "side", hand_model=hand,
          on_ready=lambda url: typer.echo(f"viewer at {url} (Ctrl-C to stop)"))  # fmt: skip


@app.command("export-html")
@user_errors
def export_html_cmd(
    paths: Annotated[list[Path], typer.Argument(help="HOISequence .npz file(s).")],
    out: Annotated[Path, typer.Option("--out", "-o", help="HTML file to write.")],
    title: Annotated[str | None, typer.Option(help="Page title.")] = None,
) -> None:
    """Write one self-contained HTML page that plays the sequence(s) offline in any browser."""
    _check_output_file(out)
    from hoisynth.data.sequence import HOISequence
    from hoisynth.viz.web import export_html

    path = export_html([HOISequence.load(p) for p in paths], out, title=title)
    typer.echo(f"wrote {path}")


PhysicsOption = Annotated[
    str | None,
    typer.Option(help="Also simulate on robot hands: comma-separated, e.g. allegro,shadow."),
]
PhysicsTrialsOption = Annotated[int, typer.Option(help="Simulation trials per sequence.")]


@app.command("eval")
@user_errors
def eval_cmd(
    generated: Annotated[Path, typer.Option(help="Folder of generated HOISequence files.")],
    out: Annotated[
        Path, typer.Option("--out", "-o", help="Report path (writes .md, .csv, .json).")
    ],
    reference: Annotated[
        Path | None, typer.Option(help="Folder of reference (ground-truth) sequences.")
    ] = None,
    hand_model: HandModelOption = None,
    mano_dir: ManoDirOption = None,
    protocol: ProtocolOption = None,
    shell_voxels: ShellVoxelsOption = False,
    evaluator: EvaluatorOption = None,
    physics: PhysicsOption = None,
    physics_trials: PhysicsTrialsOption = 10,
) -> None:
    """Physical, motion and text-controllability metrics of a folder of sequences (with
    --evaluator: the motion-text evaluator's columns too; with --physics: robot SR/HT)."""
    _check_output_file(out)
    from hoisynth.eval import evaluate_folder
    from hoisynth.eval.protocols import check_shell_voxels, parse_protocols
    from hoisynth.eval.report import EvalConfig
    from hoisynth.sim.evaluate import add_physics_columns, parse_robots

    robots = parse_robots(physics)
    protocols = parse_protocols(protocol)
    check_shell_voxels(protocols, shell_voxels)
    report = evaluate_folder(
        generated,
        reference,
        hand_model=_check_hand_name(hand_model),
        config=EvalConfig(protocols=protocols, shell_voxels=shell_voxels),
        mano_dir=mano_dir,
        evaluator=None if evaluator in (None, "none") else evaluator,
    )
    for row, folder in (("reference", reference), ("generated", generated)):
        if robots and folder is not None and row in report.rows:
            add_physics_columns(report, row, folder, robots, physics_trials, progress=True)
    report.save(out)
    typer.echo(report.to_markdown())


@app.command()
@user_errors
def benchmark(
    data: Annotated[Path, typer.Option(help="Dataset folder (synthetic or prepared GRAB).")],
    out: Annotated[Path, typer.Option("--out", "-o", help="Report path (.md/.csv/.json, plots).")],
    model: Annotated[
        list[str] | None,
        typer.Option(
            help="Row NAME=PATH[,guided][,raw][,sampler=S][,steps=K]; repeat it (default: default=default)."
        ),
    ] = None,
    checkpoint: Annotated[
        list[str] | None,
        typer.Option(help="A model folder (or 'default') as a row named after it; repeatable."),
    ] = None,
    split: Annotated[str, typer.Option(help="Dataset split of the items.")] = "test",
    items: Annotated[int | None, typer.Option(help="At most this many items (seeded).")] = None,
    repetitions: Annotated[int, typer.Option(help="Generations per model for intervals.")] = 1,
    samples_per_item: Annotated[int, typer.Option(help="Samples per item (>= 2 gives SD).")] = 1,
    reference_items: Annotated[
        int, typer.Option(help="Ground-truth training motions for FID/KID.")
    ] = 500,
    recognizer: Annotated[
        str, typer.Option(help="Action recognizer: 'default' or a path.")
    ] = "default",
    evaluator: EvaluatorOption = "default",
    bootstrap: Annotated[
        int, typer.Option(help="Bootstrap resamples of the FID-MT / KID-MT intervals.")
    ] = 200,
    frame_stride: Annotated[int, typer.Option(help="Physical metrics every Nth frame.")] = 1,
    workers: Annotated[int, typer.Option(help="Processes for the per-sequence metrics.")] = 1,
    seed: Annotated[int, typer.Option(help="Random seed.")] = 0,
    hand_model: HandModelOption = None,
    mano_dir: ManoDirOption = None,
    protocol: ProtocolOption = None,
    shell_voxels: ShellVoxelsOption = False,
    physics: PhysicsOption = None,
    physics_trials: PhysicsTrialsOption = 10,
    reversed_ground_truth: Annotated[
        bool,
        typer.Option(help="Also score the time-reversed ground truth (embedding columns)."),
    ] = False,
    markdown: Annotated[
        Path | None,
        typer.Option(
            help="Also write the tables into this .md document, between its '<!-- hoisynth "
            "benchmark: begin ... -->' and 'end' lines (a new file: the tables alone)."
        ),
    ] = None,
) -> None:
    """Paper-style table: ground truth and models (AR, FID, KID, DIV, MM, physics, motion)."""
    _check_output_file(out)
    if markdown is not None:
        from hoisynth.eval.benchmark import check_markdown_target

        check_markdown_target(markdown)  # before any work
    from hoisynth.eval.protocols import check_shell_voxels, parse_protocols
    from hoisynth.sim.evaluate import parse_robots, physics_columns

    robots = tuple(parse_robots(physics))

    protocols = parse_protocols(protocol)
    check_shell_voxels(protocols, shell_voxels)
    import shlex
    import sys

    from hoisynth.eval.benchmark import (
        BenchmarkConfig,
        BenchmarkModel,
        run_benchmark,
        save_benchmark,
    )
    from hoisynth.eval.physical import PhysicalConfig
    from hoisynth.eval.report import EvalConfig

    models = [BenchmarkModel.parse(m) for m in model or []]
    models += [BenchmarkModel(Path(c).name or str(c), str(c)) for c in checkpoint or []]
    if not models:
        models = [BenchmarkModel("default", "default")]
    cfg = BenchmarkConfig(
        split=split,
        max_items=items,
        repetitions=repetitions,
        samples_per_item=samples_per_item,
        reference_items=reference_items,
        recognizer=recognizer,
        evaluator=None if evaluator in (None, "none") else evaluator,
        bootstrap=bootstrap,
        eval=EvalConfig(
            physical=PhysicalConfig(frame_stride=frame_stride),
            protocols=protocols,
            shell_voxels=shell_voxels,
        ),
        seed=seed,
        workers=workers,
        hand_model=_check_hand_name(hand_model),
        mano_dir=None if mano_dir is None else str(mano_dir),
        physics=robots,
        physics_trials=physics_trials,
        reversed_ground_truth=reversed_ground_truth,
    )
    report = run_benchmark(data, models, cfg, physics_columns=physics_columns)
    command = "hoisynth " + " ".join(shlex.quote(a) for a in sys.argv[1:])
    paths = save_benchmark(report, out, command)
    if markdown is not None:
        from hoisynth.eval.benchmark import splice_markdown

        paths.append(splice_markdown(markdown, paths[0].read_text(encoding="utf-8")))
    typer.echo(paths[0].read_text())
    typer.echo("wrote " + ", ".join(str(p) for p in paths))


@app.command("text-following")
@user_errors
def text_following(
    data: Annotated[Path, typer.Option(help="Dataset folder (synthetic or prepared GRAB).")],
    out: Annotated[Path, typer.Option("--out", "-o", help="Report path (.md and .json written).")],
    checkpoint: Annotated[str, typer.Option(help="'default' or a model folder.")] = "default",
    split: Annotated[str, typer.Option(help="Dataset split to evaluate on.")] = "test",
    per_hand: Annotated[int, typer.Option(help="Prompts per named hand (right, left, both).")] = 10,
    seed: Annotated[int, typer.Option(help="Random seed.")] = 0,
    steps: Annotated[int | None, typer.Option(help="Sampling steps per stage.")] = None,
    hand_model: HandModelOption = None,
    mano_dir: ManoDirOption = None,
) -> None:
    """Text following on unseen objects: hand accuracy, held-while-moved, penetration."""
    _check_output_file(out)
    import json

    from hoisynth._io import atomic_write_text
    from hoisynth.eval.text_following import evaluate_text_following
    from hoisynth.pipeline import GenerationConfig, HOIPipeline

    pipe = HOIPipeline.from_pretrained(
        checkpoint, hand_model=_check_hand_name(hand_model), mano_dir=mano_dir
    )
    result = evaluate_text_following(
        pipe, data, split, per_hand, seed, GenerationConfig(steps=steps)
    )
    table = result.to_markdown()
    command = f"hoisynth text-following --data {data} --checkpoint {checkpoint} --split {split} --per-hand {per_hand} --seed {seed}"
    atomic_write_text(out.with_suffix(".md"), f"{table}\n\nCommand: `{command}`\n")
    atomic_write_text(out.with_suffix(".json"), json.dumps(result.__dict__, indent=1))
    typer.echo(table)


@recognizer_app.command("train")
@user_errors
def recognizer_train(
    data: Annotated[Path, typer.Option(help="Dataset folder with index.json.")],
    out: Annotated[Path, typer.Option("--out", "-o", help="Output folder (or X.safetensors).")],
    variant: Annotated[str, typer.Option(help="'hands' or 'hands_object'.")] = "hands_object",
    epochs: Annotated[int, typer.Option(help="Training epochs.")] = 20,
    split: Annotated[str, typer.Option(help="Split to train on.")] = "train",
    seed: Annotated[int, typer.Option(help="Random seed.")] = 0,
    mano_dir: ManoDirOption = None,
) -> None:
    """Train the GRU action recognizer on ground-truth motions and report its accuracy."""
    (_check_output_file if out.suffix == ".safetensors" else _check_output_folder)(out)
    from hoisynth.eval.recognition import RecognizerConfig, evaluate_recognizer, train_recognizer
    from hoisynth.hands import HandModelSet

    cfg = RecognizerConfig(variant=variant, epochs=epochs, seed=seed)
    hands = HandModelSet(mano_dir, flat_hand_mean=False)  # each sequence's own model
    result = train_recognizer(data, out, cfg, split=split, hand_model=hands)
    typer.echo(
        f"trained {variant} recognizer in {result.seconds:.0f} s: train accuracy "
        f"{result.train_accuracy:.3f}, validation {result.val_accuracy:.3f}; saved {result.path}"
    )
    try:
        acc = evaluate_recognizer(result.model, data, "test", hand_model=hands)
        typer.echo(f"test accuracy {acc.accuracy:.3f}")
    except HoisynthError:
        typer.echo("no test split to report")


@evaluator_app.command("train")
@user_errors
def evaluator_train(
    data: Annotated[Path, typer.Option(help="Dataset folder with index.json.")],
    out: Annotated[Path, typer.Option("--out", "-o", help="X.safetensors (+ X.json) to write.")],
    epochs: Annotated[int, typer.Option(help="Training epochs.")] = 12,
    split: Annotated[str, typer.Option(help="Split to train on.")] = "train",
    seed: Annotated[int, typer.Option(help="Random seed.")] = 0,
    threads: Annotated[int, typer.Option(help="Torch threads.")] = 1,
    text_table: Annotated[
        Path | None,
        typer.Option(help="An .npz of texts and their MiniLM 'pooled' embeddings to reuse."),
    ] = None,
    mano_dir: ManoDirOption = None,
) -> None:
    """Train the motion-text evaluator (contrastive text alignment + action, direction, hands,
    object-motion and contact heads) on ground-truth motions; all the synthetic action classes."""
    _check_output_file(out)
    from hoisynth.data.texts import ACTION_CLASSES
    from hoisynth.eval.motion_text import MotionTextConfig, train_evaluator
    from hoisynth.hands import HandModelSet

    hands = HandModelSet(mano_dir, flat_hand_mean=False)
    result = train_evaluator(
        data, out, MotionTextConfig(epochs=epochs, seed=seed), split=split, hand_model=hands,
        num_threads=threads, classes=sorted(ACTION_CLASSES), text_table=text_table,
    )  # fmt: skip
    v = result.validation
    typer.echo(f"trained the evaluator in {result.seconds:.0f} s; saved {result.path}")
    if v:
        typer.echo(
            f"validation ({v['num_val']} motions): action {v['action_accuracy']:.3f}, direction "
            f"{v['direction_accuracy']:.3f}, R-precision top-1 {v['r_precision_top1']:.3f}, "
            f"top-3 {v['r_precision_top3']:.3f}"
        )


@evaluator_app.command("eval")
@user_errors
def evaluator_eval(
    data: Annotated[Path, typer.Option(help="Dataset folder with index.json.")],
    evaluator: Annotated[str, typer.Option(help="'default' or an evaluator path.")] = "default",
    split: Annotated[str, typer.Option(help="Split to evaluate.")] = "test",
    reference_items: Annotated[
        int, typer.Option(help="Training motions of the FID reference (0: none).")
    ] = 500,
    seed: Annotated[int, typer.Option(help="Random seed.")] = 0,
    fid_noise: Annotated[
        str,
        typer.Option(
            help="Subset sizes (comma-separated, e.g. 30,80) for the spread of FID-MT over "
            "random ground-truth subsets: the noise of a table with that many items."
        ),
    ] = "",
    bootstrap: Annotated[
        int, typer.Option(help="Bootstrap resamples of each FID-MT / KID-MT interval.")
    ] = 200,
    mano_dir: ManoDirOption = None,
) -> None:
    """Ground truth through the evaluator: AR forward and time-reversed per action (next to the
    recognizer's), direction accuracy, effective dimension, R-precision, the FID floor."""
    from hoisynth.eval.motion_text import evaluate_evaluator, load_evaluator
    from hoisynth.hands import HandModelSet

    try:
        sizes = tuple(int(v) for v in fid_noise.split(",") if v.strip())
    except ValueError:
        raise HoisynthError(
            f"--fid-noise must be comma-separated integers such as 30,80, got {fid_noise!r}"
        ) from None
    hands = HandModelSet(mano_dir, flat_hand_mean=False)
    report = evaluate_evaluator(
        load_evaluator(evaluator), data, split, "train" if reference_items > 0 else None,
        max(reference_items, 1), hand_model=hands, seed=seed, bootstrap=bootstrap,
        noise_sizes=sizes,
    )  # fmt: skip
    typer.echo(report.to_markdown())


@recognizer_app.command("eval")
@user_errors
def recognizer_eval(
    data: Annotated[Path, typer.Option(help="Dataset folder with index.json.")],
    recognizer: Annotated[str, typer.Option(help="'default' or a recognizer path.")] = "default",
    split: Annotated[str, typer.Option(help="Split to evaluate.")] = "test",
    mano_dir: ManoDirOption = None,
) -> None:
    """Top-1 accuracy (overall and per action) of a recognizer on a dataset split."""
    from hoisynth.eval.recognition import DEFAULT_RECOGNIZER, evaluate_recognizer, load_recognizer
    from hoisynth.hands import HandModelSet

    model = load_recognizer(DEFAULT_RECOGNIZER if recognizer == "default" else recognizer)
    hands = HandModelSet(mano_dir, flat_hand_mean=False)  # each sequence's own model
    acc = evaluate_recognizer(model, data, split, hand_model=hands)
    typer.echo(f"{split} accuracy {acc.accuracy:.4f} on {sum(acc.counts.values())} sequences")
    if acc.skipped:
        left_out = ", ".join(f"{n} {a}" for a, n in acc.skipped.items())
        typer.echo(f"  left out (not recognizer classes): {left_out}")
    for name, value in acc.per_class.items():
        typer.echo(f"  {name:<18} {value:.3f}  (n={acc.counts[name]})")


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


# ---------------------------------------------------------------- training
def _dataset_hand_model(data: Path | None) -> str | None:
    """The hand model a dataset folder's index records (None without a readable index)."""
    from hoisynth.data.index import DatasetIndex, DatasetIndexError

    if data is None:
        return None
    try:
        return DatasetIndex.read(data).hand_model
    except DatasetIndexError:
        return None  # training reports the problem with the data folder


@app.command(context_settings={"allow_extra_args": True, "ignore_unknown_options": True})
@user_errors
def train(
    ctx: typer.Context,
    config: Annotated[Path | None, typer.Option(help="TrainConfig JSON file.")] = None,
    preset: Annotated[
        str | None, typer.Option(help="Preset name (see --list-presets), e.g. default.")
    ] = None,
    out: Annotated[Path | None, typer.Option("--out", "-o", help="Run folder.")] = None,
    resume: Annotated[bool, typer.Option(help="Continue the run in --out exactly.")] = False,
    data: Annotated[Path | None, typer.Option(help="Dataset folder (sets data.path).")] = None,
    list_presets: Annotated[bool, typer.Option(help="Print the preset names and exit.")] = False,
    hand_model: HandModelOption = None,
    mano_dir: ManoDirOption = None,
    stop_at: Annotated[
        int | None,
        typer.Option(help="Stop at this step; the schedule still runs to max_steps (resumable)."),
    ] = None,
) -> None:
    """Train a stage model; extra KEY=VALUE arguments override config fields (e.g. lr=3e-4).

    The hand model of the features is the dataset's (its index.json says which); it is
    recorded in the checkpoints and model.json. Runs data-parallel by itself under torchrun
    (gloo on CPU, NCCL on GPU).
    """
    if out is not None:
        _check_output_folder(out)
    from hoisynth.training import train_command
    from hoisynth.training.config import list_presets as presets

    if list_presets:
        typer.echo("\n".join(presets()))
        return
    from hoisynth.training.config import SINGLE_STAGE_PRESETS, TWO_STAGE_PRESETS

    overrides = list(ctx.args)
    if hand_model is not None:
        overrides.append(f"data.hand_model={_check_hand_name(hand_model)}")
    if mano_dir is not None and (hand_model == "mano" or _dataset_hand_model(data) == "mano"):
        overrides.append(f"data.options.mano_dir={mano_dir}")
    if preset in TWO_STAGE_PRESETS or preset in SINGLE_STAGE_PRESETS:
        if stop_at is not None:
            raise HoisynthError(
                f"--stop-at works on one stage; train {preset}'s stages one by one "
                f"(--preset {preset}-full ...) to stop one early"
            )
        from hoisynth.training.two_stage import train_two_stage

        folder = train_two_stage(preset, data, out or Path("runs") / preset, overrides, resume)
        typer.echo(f"trained both stages into {folder} (use it with --checkpoint {folder})")
        return
    if data is not None:
        overrides.append(f"data.path={data}")
    if stop_at is not None and stop_at < 1:
        raise HoisynthError(f"--stop-at must be a positive step, got {stop_at}")
    result = train_command(config, preset, resume, out, overrides, stop_at=stop_at)
    last = f", last loss {result.losses[-1]:.4f}" if result.losses else ""
    typer.echo(
        f"trained to step {result.step}{last}; checkpoint {result.checkpoint} in {result.out_dir}"
    )


# ---------------------------------------------------------------- generation
def _check_output_folder(out: Path) -> None:
    from hoisynth._io import check_output_folder

    check_output_folder(out)


def _check_output_file(out: Path) -> None:
    from hoisynth._io import check_output_file

    check_output_file(out)


def _progress_bar(total: int, desc: str, unit: str = "it") -> tqdm:
    """A progress bar on stderr with rate and ETA; silent for a single item."""
    from tqdm import tqdm

    return tqdm(total=total, desc=desc, unit=unit, disable=total <= 1, file=sys.stderr)


@contextlib.contextmanager
def _warnings_as_lines() -> Iterator[None]:
    """Print library warnings (e.g. a non-English prompt) as one ``warning:`` line each."""
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        yield
    for seen in {str(w.message): w for w in caught}:
        typer.echo(f"warning: {seen}", err=True)


def _read_prompts(path: Path) -> list[tuple[str, str | None]]:
    """Lines of a prompts file: ``TEXT`` or ``OBJECT<TAB>TEXT`` (blank lines and # comments skipped)."""
    if not path.is_file():
        raise HoisynthError(f"prompts file {path} not found")
    rows = []
    for line in path.read_text().splitlines():
        line = line.strip()
        if not line or line.startswith("#"):
            continue
        obj, _, text = line.partition("\t")
        rows.append((text, obj) if text else (obj, None))
    if not rows:
        raise HoisynthError(f"prompts file {path} holds no prompts; write one per line")
    return rows


@app.command()
@user_errors
def generate(
    text: Annotated[
        str | None, typer.Argument(help="What the person does with the object.")
    ] = None,
    object_: Annotated[
        str,
        typer.Option("--object", help="Mesh file (.obj/.ply/.stl/.glb) or built-in object name."),
    ] = "mug_medium",
    units: UnitsOption = "auto",
    scale: ScaleOption = None,
    up: UpOption = "z",
    repair: RepairOption = False,
    out: Annotated[Path, typer.Option("--out", "-o", help="Folder for the samples.")] = Path("out"),
    num_samples: Annotated[int, typer.Option(help="Samples per prompt.")] = 1,
    seed: Annotated[int, typer.Option(help="Random seed (same seed, same motion).")] = 0,
    sampler: Annotated[
        str | None, typer.Option(help="flow, euler, heun, midpoint (flow models); ddpm, ddim.")
    ] = None,
    steps: Annotated[int | None, typer.Option(help="Sampling steps per stage.")] = None,
    guidance_scale: Annotated[
        float | None,
        typer.Option(help="Classifier-free guidance scale (default: the model's, see its card)."),
    ] = None,
    grasp_ref: Annotated[
        str | None,
        typer.Option(
            help="Reference grasp for grasp guidance: a .npz/.json file, or 'synth' to run the "
            "built-in grasp synthesiser on the object (hands named in the text)."
        ),
    ] = None,
    grasp_guidance_scale: Annotated[float, typer.Option(help="Grasp-guidance strength.")] = 2.0,
    join: Annotated[
        str, typer.Option(help="auto, impute (DiffH2O) or inpaint (FlowHOI).")
    ] = "auto",
    frames: Annotated[
        int | None,
        typer.Option(help="Total frames (default: the training median of the action named)."),
    ] = None,
    checkpoint: Annotated[
        str,
        typer.Option(
            "--checkpoint",
            "--model",
            help="'default' or a model folder with grasp/, full/, bps.npz.",
        ),
    ] = "default",
    prompts: Annotated[
        Path | None, typer.Option(help="File of prompts (one per line, or OBJECT<TAB>TEXT).")
    ] = None,
    postprocess: Annotated[
        bool,
        typer.Option(
            "--postprocess/--no-postprocess",
            help="Light clean-up: object static until the grasp, above the table, smoothed.",
        ),
    ] = True,
    refine: Annotated[
        bool,
        typer.Option(
            "--refine/--no-refine",
            help="Contact refinement: hands out of and onto the object (with --postprocess).",
        ),
    ] = True,
    contact_track: Annotated[
        bool,
        typer.Option(
            "--contact-track/--no-contact-track",
            help="Object moves only with the hand(s) holding it, put down on the table, hands "
            "above the table and apart (with --postprocess).",
        ),
    ] = True,
    html: Annotated[bool, typer.Option(help="Also write a viewer page (index.html).")] = True,
    threads: Annotated[
        int | None,
        typer.Option(
            min=1,
            help="CPU threads for torch (default: the idle cores, at most 4; or "
            "$HOISYNTH_THREADS / $OMP_NUM_THREADS).",
        ),
    ] = None,
    hand_model: HandModelOption = None,
    mano_dir: ManoDirOption = None,
    scene: Annotated[
        Path | None,
        typer.Option(help="Scene file (.json/.npz scene, .ply/.obj mesh or points, 3DGS .ply)."),
    ] = None,
    scene_guidance: Annotated[
        str,
        typer.Option(
            help="With --scene: auto (guidance for a model without a scene input, the learned "
            "encoder for a scene model), full, goal (straight path, no SDF) or off."
        ),
    ] = "auto",
) -> None:
    """Generate hand-object motion from text for an object mesh (or a built-in object)."""
    import json
    import time

    from hoisynth._io import atomic_write_text
    from hoisynth.pipeline import GenerationConfig, GraspReference, HOIPipeline, check_prompt
    from hoisynth.threads import set_threads

    if text is None and prompts is None:
        raise HoisynthError(
            'give a prompt, e.g. hoisynth generate "The person lifts the mug." --out DIR'
        )
    # Checked before any work: a wrong --out would otherwise fail after the whole generation.
    _check_output_folder(out)
    jobs = _read_prompts(prompts) if prompts else [(text, None)]
    for prompt, _ in jobs:
        check_prompt(prompt)
    scene_info, guide_preset = None, None
    if scene is not None:  # read the file, decide encoder and/or guidance, check the goals
        from hoisynth.scene.generation import check_scene_generation

        scene_info, guide_preset = check_scene_generation(
            scene, checkpoint, scene_guidance, [p for p, _ in jobs]
        )
    if num_samples < 1:
        raise HoisynthError(f"--num-samples must be at least 1, got {num_samples}")
    num_threads = set_threads(threads)
    # Mesh files are imported (and refused, with the fix) before the model is loaded.
    objects = _import_objects(
        [obj or object_ for _, obj in jobs], _mesh_options(units, scale, up, repair)
    )
    reference = None
    if grasp_ref and grasp_ref != "synth":
        reference = GraspReference.load(grasp_ref)
    t0 = time.perf_counter()
    pipe = HOIPipeline.from_pretrained(
        checkpoint, hand_model=_check_hand_name(hand_model), mano_dir=mano_dir
    )
    load_s = time.perf_counter() - t0
    scene_batch, scene_meta = None, {}
    if scene_info is not None:
        from hoisynth.scene.generation import scene_for_generation

        scene_batch, scene_meta = scene_for_generation(scene, scene_info["points"])
    if guide_preset is not None:
        from hoisynth.scene.format import load_scene

        guided_scene = load_scene(scene)
        scene_meta = {**scene_meta, "scene": guided_scene.to_dict()}
    if grasp_ref == "synth":  # with the model's own hand model (OpenHand or MANO)
        from hoisynth.hands import create
        from hoisynth.text.prompt import parse_prompt

        named = parse_prompt(jobs[0][0]).hands or "right"
        sides = ("right", "left") if named == "both" else (named,)
        hand = create(pipe.hand_model.name, mano_dir, flat_hand_mean=True)
        reference = GraspReference.synthesize(objects[jobs[0][1] or object_], sides, hand)
    config = GenerationConfig(
        sampler=sampler, steps=steps, guidance_scale=guidance_scale, join=join,
        grasp_guidance_scale=grasp_guidance_scale, num_frames=frames,
        postprocess=postprocess, refine_contacts=refine, contact_track=contact_track,
    )  # fmt: skip
    results = []
    with _progress_bar(len(jobs) * num_samples, "generating", unit="sample") as bar:
        for k, (prompt, obj) in enumerate(jobs):
            t1 = time.perf_counter()
            done = bar.n
            if guide_preset is not None:  # the same weights, the scene used while sampling
                from dataclasses import replace as _replace

                from hoisynth.scene.guidance import SceneGuidance

                config = _replace(
                    config, scene_guidance=SceneGuidance(guided_scene, prompt, guide_preset)
                )
            with _warnings_as_lines():
                seqs = pipe.generate(
                    prompt, objects[obj or object_], num_samples, seed + k, config, reference,
                    progress=lambda n, done=done: bar.update(done + n - bar.n),
                    scene=scene_batch,
                )  # fmt: skip
            for seq in seqs:
                seq.metadata.update(scene_meta)
            figures = pipe.summarize(seqs)  # reuses the SDF grid generation built
            results.append((prompt, obj or object_, seqs, figures, time.perf_counter() - t1))
    # Everything is generated and validated before the first file is written.
    summary = {"checkpoint": checkpoint, "model_load_seconds": round(load_s, 3),
               "threads": num_threads, "prompts": []}  # fmt: skip
    written = []
    for k, (prompt, obj, seqs, figures_of, seconds) in enumerate(results):
        entry = {"text": prompt, "object": obj, "seed": seed + k, "sampler": sampler or "default",
                 "steps": steps, "guidance_scale": pipe.resolve_guidance(config),
                 "seconds": round(seconds, 3),
                 "samples": []}  # fmt: skip
        for b, (seq, figures) in enumerate(zip(seqs, figures_of, strict=True)):
            name = f"sample_{k:03d}_{b:02d}.npz" if len(jobs) > 1 else f"sample_{b:02d}.npz"
            seq.save(out / name)
            written.append(out / name)
            entry["samples"].append({"file": name, **figures})
        summary["prompts"].append(entry)
    atomic_write_text(out / "summary.json", json.dumps(summary, indent=2))
    if html:
        try:
            from hoisynth.viz.web.export import export_html
        except ImportError:  # viewer not installed in this build
            export_html = None
        if export_html is not None:
            export_html([seq for *_, seqs, _, _ in results for seq in seqs], out / "index.html",
                        hand_model=pipe.hand_model)  # fmt: skip
    typer.echo(f"wrote {len(written)} samples to {out} ({time.perf_counter() - t0:.1f} s)")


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
    scenes: Annotated[
        bool,
        typer.Option(
            "--scenes/--no-scenes",
            help="Each sequence in a sampled scene (shelves, boxes), collision-checked, with "
            "goal placements (docs/scenes.md).",
        ),
    ] = False,
    grasps_from: Annotated[
        Path | None,
        typer.Option(help="Reuse the grasps of this dataset folder (skips the slow grasp step)."),
    ] = None,
    goal_prob: Annotated[
        float,
        typer.Option(help="With --scenes: chance that a lift-and-place becomes a goal placement."),
    ] = 0.6,
    actions: Annotated[
        str | None, typer.Option(help="Comma-separated action classes to restrict to.")
    ] = None,
    obstacles_in_path: Annotated[
        bool,
        typer.Option(
            "--obstacles-in-path/--no-obstacles-in-path",
            help="With --scenes: every goal placement gets a box between the object and its "
            "goal that the carry must clear (test scenes for collision rates).",
        ),
    ] = False,
    two_hand_min_size: Annotated[
        float,
        typer.Option(help="Objects at least this big (m) may be held with both hands (v2: 0.1)."),
    ] = 0.06,
    two_hand_share: Annotated[
        float,
        typer.Option(help="Share of both-hand sequences for objects held either way (v2: 0.2)."),
    ] = 0.3,
    check_two_hands: Annotated[
        bool,
        typer.Option(
            "--check-two-hands/--no-check-two-hands",
            help="Two-hand grasps chosen so the hands are not inside each other (> 3 mm); "
            "--no-check-two-hands with --two-hand-min-size 0.1 --two-hand-share 0.2 is data v2.",
        ),
    ] = True,
    check_two_hand_paths: Annotated[
        bool,
        typer.Option(
            "--check-two-hand-paths/--no-check-two-hand-paths",
            help="Also check every frame of a two-hand sequence (hands arriving or leaving "
            "together), one hand when they meet; data v3 was made with --no-check-two-hand-paths.",
        ),
    ] = True,
) -> None:
    """Generate the synthetic HOI dataset (the embedded default training data)."""
    _check_output_folder(out)
    from hoisynth.data.synth.generate import SynthConfig, generate_dataset

    if num < 0 or num_test < 0:
        raise HoisynthError("--num and --num-test must be >= 0")
    if not 0.0 <= goal_prob <= 1.0:
        raise HoisynthError(f"--goal-prob must be in [0, 1], got {goal_prob}")
    if not 0.0 <= two_hand_share <= 1.0:
        raise HoisynthError(f"--two-hand-share must be in [0, 1], got {two_hand_share}")
    if obstacles_in_path and not scenes:
        raise HoisynthError("--obstacles-in-path needs --scenes (obstacles stand in scenes)")
    config = SynthConfig(
        num_train=num,
        num_test=num_test,
        seed=seed,
        fps=fps,
        workers=workers,
        objects=[o.strip() for o in objects.split(",")] if objects else None,
        scenes=scenes,
        grasps_from=None if grasps_from is None else str(grasps_from),
        scene_goal_prob=goal_prob,
        scene_obstacle_in_path=obstacles_in_path,
        actions=[a.strip() for a in actions.split(",")] if actions else None,
        two_hand_min_size_m=two_hand_min_size,
        two_hand_share=two_hand_share,
        two_hand_clearance_m=0.003 if check_two_hands else None,
        two_hand_path_check=check_two_hand_paths,
    )
    composer = None
    if scenes:  # the scene layer sits above the data layer: passed in
        from hoisynth.scene.synth import compose_in_scene

        composer = compose_in_scene
    path = generate_dataset(out, config, composer=composer)
    typer.echo(f"wrote {num + num_test} sequences to {path}")


@data_app.command("scene-stats")
@user_errors
def data_scene_stats(
    data: Annotated[Path, typer.Argument(help="Dataset folder (index.json).")],
    max_items: Annotated[int | None, typer.Option(help="Only the first N sequences.")] = None,
) -> None:
    """Scene metrics of a dataset: hand/object-scene penetration, collision rates, goal reaching."""
    from hoisynth.scene.metrics import dataset_scene_report

    for key, value in dataset_scene_report(data, max_items).items():
        typer.echo(f"{key}: {value:.4g}")


@data_app.command("prepare-grab")
@user_errors
def data_prepare_grab(
    grab_dir: Annotated[Path, typer.Option(help="GRAB folder (with grab/s1 ... and tools/).")],
    mano_dir: Annotated[
        Path | None, typer.Option(envvar="HOISYNTH_MANO_DIR", help="Folder with MANO_*.pkl.")
    ],
    out: Annotated[Path, typer.Option("--out", "-o", help="Folder for the HOISequence files.")],
    annotations: Annotated[
        Path | None, typer.Option(help="DiffH2O annotation folder or grab_annotations.csv.")
    ] = None,
    fps: Annotated[float, typer.Option(help="Target frame rate (20 or 30).")] = 30.0,
    mirror: Annotated[bool, typer.Option(help="Add left/right mirrored copies.")] = True,
) -> None:
    """Convert raw GRAB sequences to HOISequence files with DiffH2O texts and splits."""
    _check_output_folder(out)
    from hoisynth.data.grab import prepare_grab

    result = prepare_grab(grab_dir, mano_dir, annotations, out, fps=fps, mirror=mirror)
    for warning in result.warnings:
        typer.echo(f"warning: {warning}", err=True)
    typer.echo(
        f"wrote {len(result.written)} sequences ({len(result.skipped)} already there) to {out}"
    )


@data_app.command("reconstruct")
@user_errors
def data_reconstruct(
    out: Annotated[Path, typer.Option("--out", "-o", help="Empty folder for the dataset.")],
    tracks: Annotated[Path | None, typer.Option(help="Folder of .npz hand-track files.")] = None,
    video: Annotated[
        Path | None,
        typer.Option(help="A video recording folder or a folder of them (video extra)."),
    ] = None,
    object_: Annotated[
        Path | None, typer.Option("--object", help="Object mesh file (unless in the tracks).")
    ] = None,
    hand_model: Annotated[str, typer.Option(help="Hand model: openhand or mano.")] = "openhand",
    mano_dir: ManoDirOption = None,
    landmarker: Annotated[
        Path | None, typer.Option(help="--video: a hand_landmarker.task (default: the extra's).")
    ] = None,
    fit_steps: Annotated[
        int, typer.Option(help="Hand-fit optimiser steps (fewer: faster, less exact).")
    ] = 150,
) -> None:
    """Hand-object sequences from tracked hands or videos (docs/reconstruction.md)."""
    if (tracks is None) == (video is None):
        raise HoisynthError("give exactly one of --tracks DIR (track files) or --video DIR "
                            "(video recordings)")  # fmt: skip
    if fit_steps < 1:
        raise HoisynthError(f"--fit-steps is {fit_steps}; give at least 1 (default 150)")
    _check_output_folder(out)
    from hoisynth import hands
    from hoisynth.geometry.mesh import ObjectMesh
    from hoisynth.reconstruct.fit import FitConfig
    from hoisynth.reconstruct.folder import reconstruct_folder, reconstruct_video_folder
    from hoisynth.reconstruct.pipeline import ReconstructConfig

    config = ReconstructConfig(fit=FitConfig(steps=fit_steps))
    hand = hands.create(hands.check_name(hand_model), mano_dir, flat_hand_mean=True)
    mesh = ObjectMesh.load(object_) if object_ is not None else None
    if tracks is not None:
        total = len(list(tracks.glob("*.npz"))) if tracks.is_dir() else 0
        with _progress_bar(total, "reconstruct", "seq") as bar:
            results = reconstruct_folder(tracks, out, hand, mesh, config,
                                         progress=lambda _r: bar.update(1))  # fmt: skip
    else:
        from hoisynth.reconstruct.video import find_recordings

        total = len(find_recordings(video))
        with _progress_bar(total, "reconstruct video", "rec") as bar:
            results = reconstruct_video_folder(video, out, hand, mesh, config,
                                               model_path=landmarker,
                                               progress=lambda _r: bar.update(1))  # fmt: skip
    for r in results:
        typer.echo(f"{r.name}: " + ("accepted" if r.accepted else f"rejected: {r.reason}"))
    ok = sum(r.accepted for r in results)
    typer.echo(
        f"accepted {ok} of {len(results)}; wrote {out / 'index.json'}, {out / 'report.json'}"
    )


@data_app.command("tracks")
@user_errors
def data_tracks(
    source: Annotated[Path, typer.Argument(help="HOT3D clip (.tar), EgoDex .hdf5, or a folder.")],
    out: Annotated[Path, typer.Option("--out", "-o", help="Folder for the .npz track files.")],
    object_: Annotated[
        Path | None,
        typer.Option("--object", help="EgoDex: the object's mesh; HOT3D: its object_models dir."),
    ] = None,
    object_pose: Annotated[
        str | None,
        typer.Option(help="EgoDex: x,y,z,rx,ry,rz (m, axis-angle) of the object at frame 0."),
    ] = None,
    object_id: Annotated[int | None, typer.Option(help="HOT3D: the object's BOP id.")] = None,
    up: Annotated[str, typer.Option(help="The source world's up axis (auto, y, z, -y, ...).")] = (
        "auto"
    ),
    mano_dir: ManoDirOption = None,
) -> None:
    """Track files from HOT3D clips or EgoDex recordings (docs/reconstruction.md)."""
    import numpy as np
    from scipy.spatial.transform import Rotation

    from hoisynth.reconstruct.adapters import convert_to_tracks

    pose = None
    if object_pose is not None:
        try:
            vals = [float(v) for v in object_pose.split(",")]
        except ValueError:
            vals = []
        if len(vals) != 6:
            raise HoisynthError(f"--object-pose {object_pose!r}: give x,y,z,rx,ry,rz (6 numbers)")
        pose = np.eye(4)
        pose[:3, :3] = Rotation.from_rotvec(vals[3:]).as_matrix()
        pose[:3, 3] = vals[:3]
    written = convert_to_tracks(source, out, object_mesh=object_, object_pose=pose,
                                object_id=object_id, mano_dir=mano_dir, up=up)  # fmt: skip
    typer.echo(f"wrote {len(written)} track files to {out}; next: hoisynth data reconstruct "
               f"--tracks {out} --out DATASET")  # fmt: skip


@data_app.command("stats")
@user_errors
def data_stats(
    directory: Annotated[Path, typer.Argument(help="Dataset folder (with index.json).")],
    max_sequences: Annotated[
        int, typer.Option(help="Sequences to measure quality on (0: labels only, -1: all).")
    ] = 200,
    stride: Annotated[int, typer.Option(help="Measure every k-th frame.")] = 2,
    mano_dir: ManoDirOption = None,
) -> None:
    """Label counts and ground-truth quality (penetration depth, contact while holding)."""
    from hoisynth.data.stats import dataset_stats, format_stats

    stats = dataset_stats(
        directory, max_sequences=None if max_sequences < 0 else max_sequences, stride=stride,
        mano_dir=mano_dir,
    )  # fmt: skip
    typer.echo(format_stats(stats))


def main() -> None:  # pragma: no cover - console entry point alias
    app()


if __name__ == "__main__":  # pragma: no cover
    main()
