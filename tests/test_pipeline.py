"""Two-stage generation: joining the stages, grasp guidance, bad inputs, the CLI."""

from __future__ import annotations

import json

import numpy as np
import pytest
import torch
from typer.testing import CliRunner

from hoisynth.errors import HoisynthError
from hoisynth.pipeline import GenerationConfig, GraspReference, HOIPipeline


@pytest.fixture(scope="module")
def pipe(tiny_model) -> HOIPipeline:
    return HOIPipeline.from_pretrained(tiny_model)


def test_generate_returns_valid_sequences_deterministically(pipe) -> None:
    cfg = GenerationConfig(steps=6, num_frames=80, grasp_frames=30)
    a = pipe.generate(
        "The person lifts the glass with their right hand.", "glass_medium", 2, 0, cfg
    )
    b = pipe.generate(
        "The person lifts the glass with their right hand.", "glass_medium", 2, 0, cfg
    )
    assert len(a) == 2 and all(s.num_frames == 80 for s in a)
    for s in a:
        s.validate()
        assert s.labels["grasp_frame"] == 29
        # Post-processing keeps the object still before the grasp and above the table.
        assert np.allclose(s.object_transl[:30], s.object_transl[0])
    np.testing.assert_array_equal(a[0].hands["right"].transl, b[0].hands["right"].transl)
    c = pipe.generate(
        "The person lifts the glass with their right hand.", "glass_medium", 1, 1, cfg
    )
    assert not np.array_equal(a[0].hands["right"].transl, c[0].hands["right"].transl)


def test_imputation_keeps_the_grasp_prefix(pipe) -> None:
    cfg = GenerationConfig(steps=6, num_frames=80, grasp_frames=30, join="impute")
    res = pipe.generate_features("The person picks up the glass.", "glass_medium", 2, 3, cfg)
    hands = slice(pipe.codec.config.object_dim, pipe.codec.dim)
    torch.testing.assert_close(res.full[:, :30, hands], res.grasp, rtol=0, atol=1e-5)


def test_inpainting_clamps_the_transition_frame_exactly(pipe) -> None:
    cfg = GenerationConfig(steps=6, num_frames=80, grasp_frames=30, join="inpaint")
    res = pipe.generate_features("The person picks up the glass.", "glass_medium", 2, 3, cfg)
    hands = slice(pipe.codec.config.object_dim, pipe.codec.dim)
    torch.testing.assert_close(res.full[:, 29, hands], res.grasp[:, 29], rtol=0, atol=1e-5)
    # Frames before the transition are only softly inpainted: not forced equal.
    assert res.grasp.shape == (2, 30, pipe.codec.dim - pipe.codec.config.object_dim)


def test_grasp_guidance_moves_toward_the_reference(pipe, tiny_dataset) -> None:
    grasps = np.load(tiny_dataset / "grasps.npz")
    k = int(
        np.flatnonzero((grasps["object_name"] == "glass_medium") & (grasps["side"] == "right"))[0]
    )
    ref = GraspReference(
        {
            "right": {
                "global_orient": grasps["global_orient"][k],
                "transl": grasps["transl"][k],
                "hand_pose": grasps["hand_pose"][k],
            }
        }
    )
    sl = pipe.codec.config.slices()
    cols = slice(
        sl["right.transl"].start - pipe.codec.config.object_dim,
        sl["right.transl"].stop - pipe.codec.config.object_dim,
    )
    target = torch.as_tensor(grasps["transl"][k])

    def error(scale: float | None) -> float:
        cfg = GenerationConfig(
            steps=8, num_frames=60, grasp_frames=30, grasp_guidance_scale=scale or 0
        )
        res = pipe.generate_features(
            "The person grasps the glass.", "glass_medium", 4, 5, cfg, ref if scale else None
        )
        return float((res.grasp[:, -1, cols] - target).norm(dim=-1).mean())

    free, guided = error(None), error(3.0)
    assert guided < 0.7 * free, (free, guided)


def test_grasp_reference_files(tmp_path) -> None:
    ref = GraspReference(
        {
            "left": {
                "global_orient": np.zeros(3),
                "transl": np.ones(3) * 0.1,
                "hand_pose": np.zeros(45),
            }
        }
    )
    ref.save(tmp_path / "g.npz")
    back = GraspReference.load(tmp_path / "g.npz")
    np.testing.assert_array_equal(back.hands["left"]["transl"], ref.hands["left"]["transl"])
    (tmp_path / "bad.json").write_text(json.dumps({"right": {"global_orient": [0, 0]}}))
    with pytest.raises(HoisynthError, match="right global_orient"):
        GraspReference.load(tmp_path / "bad.json")
    with pytest.raises(HoisynthError, match="not found"):
        GraspReference.load(tmp_path / "none.npz")


def test_bad_inputs_fail_clearly(pipe, tmp_path) -> None:
    cfg = GenerationConfig(steps=2, num_frames=60, grasp_frames=30)
    with pytest.raises(HoisynthError, match="prompt is empty"):
        pipe.generate("   ", "glass_medium", config=cfg)
    with pytest.raises(HoisynthError, match="characters"):
        pipe.generate("lift " * 400, "glass_medium", config=cfg)
    with pytest.raises(HoisynthError, match="unknown"):
        pipe.generate("The person lifts it.", "no_such_object", config=cfg)
    with pytest.raises(HoisynthError, match="does not exist|not found|missing"):
        pipe.generate("The person lifts it.", str(tmp_path / "missing.obj"), config=cfg)
    with pytest.raises(HoisynthError, match="sampler"):
        pipe.generate(
            "The person lifts it.", "glass_medium", config=GenerationConfig(sampler="ddpm")
        )
    with pytest.raises(HoisynthError, match="model folder"):
        HOIPipeline.from_pretrained(tmp_path)


def test_a_bad_join_or_sampler_is_refused_before_any_sampling(pipe, monkeypatch) -> None:
    def no_sampling(*args: object, **kwargs: object) -> None:
        raise AssertionError("sampled before the request was checked")

    monkeypatch.setattr(pipe, "_sample_stage", no_sampling)
    text = "The person lifts the glass."
    with pytest.raises(HoisynthError, match="unknown join 'blend'; use auto, impute or inpaint"):
        pipe.generate_features(text, "glass_medium", config=GenerationConfig(join="blend"))
    with pytest.raises(HoisynthError, match="does not fit this flow model; use euler, midpoint"):
        pipe.generate_features(text, "glass_medium", config=GenerationConfig(sampler="ddim"))
    with pytest.raises(HoisynthError, match="steps must be >= 1"):
        pipe.generate_features(text, "glass_medium", config=GenerationConfig(steps=0))


def test_one_generation_parses_its_prompt_once(pipe) -> None:
    """The lengths, the holding hands, the prompt code and the contact track all read one
    Prompt value (text.prompt.parse_prompt, cached): a second parse of the text is a hit."""
    from hoisynth.text.prompt import parse_prompt

    text = "Using both hands, the person lifts the glass and puts it back down."
    parse_prompt.cache_clear()
    cfg = GenerationConfig(steps=3, num_frames=60, grasp_frames=30)
    pipe.generate(text, "glass_medium", 1, 0, cfg)
    info = parse_prompt.cache_info()
    assert info.misses == 1 and info.hits >= 2


def test_metadata_records_the_sampler_and_steps_actually_run(pipe) -> None:
    from hoisynth.generative.sampling import SAMPLERS

    text = "The person lifts the glass."
    base = dict(num_frames=60, grasp_frames=30, refine_contacts=False)
    default = pipe.generate(text, "glass_medium", 1, 0, GenerationConfig(**base))[0]
    # A flow model's defaults: the first flow solver of the registry, 20 steps.
    assert default.metadata["sampler"] == SAMPLERS["flow"][0] == "euler"
    assert default.metadata["steps"] == default.metadata["grasp_steps"] == 20
    assert default.metadata["join"] == "inpaint"
    cfg = GenerationConfig(sampler="flow", steps=3, **base)
    short = pipe.generate(text, "glass_medium", 1, 0, cfg)[0]
    assert (short.metadata["sampler"], short.metadata["steps"]) == ("euler", 3)
    # The recorded settings reproduce the sample when passed back explicitly.
    again = GenerationConfig(sampler=short.metadata["sampler"], steps=3, **base)
    replay = pipe.generate(text, "glass_medium", 1, 0, again)[0]
    np.testing.assert_array_equal(short.hands["right"].transl, replay.hands["right"].transl)
    assert not np.array_equal(short.hands["right"].transl, default.hands["right"].transl)


def test_cli_generate_writes_samples_and_leaves_no_partial_output(tiny_model, tmp_path) -> None:
    from hoisynth.cli import app

    runner = CliRunner()
    out = tmp_path / "out"
    args = [
        "generate",
        "The person lifts the glass with their left hand.",
        "--object",
        "glass_medium",
        "--checkpoint",
        str(tiny_model),
        "--steps",
        "4",
        "--frames",
        "60",
        "--num-samples",
        "2",
        "--out",
        str(out),
        "--no-html",
    ]
    result = runner.invoke(app, args)
    assert result.exit_code == 0, result.output
    summary = json.loads((out / "summary.json").read_text())
    assert [s["file"] for s in summary["prompts"][0]["samples"]] == [
        "sample_00.npz",
        "sample_01.npz",
    ]
    assert {
        "mean_penetration_mm",
        "near_surface_vertex_ratio",
        "active_hands",
        "holding_frame_fraction",
    } <= set(summary["prompts"][0]["samples"][0])
    broken = tmp_path / "broken.obj"
    broken.write_text("v 0 0 0\nv 1 0 0\nf 1 2 3\n")
    for bad in (
        ["--object", str(broken)],
        ["--object", "nope_object"],
        ["--checkpoint", str(tmp_path)],
    ):
        target = tmp_path / f"bad{len(list(tmp_path.iterdir()))}"
        r = runner.invoke(
            app,
            [
                "generate",
                "The person lifts it.",
                "--steps",
                "2",
                "--out",
                str(target),
                "--checkpoint",
                str(tiny_model),
                *bad,
            ],
        )
        assert r.exit_code == 2, r.output
        assert "error:" in r.output and len(r.output.strip().splitlines()) == 1
        assert not target.exists() or not any(target.iterdir())
    r = runner.invoke(
        app, ["generate", "", "--out", str(tmp_path / "e"), "--checkpoint", str(tiny_model)]
    )
    assert r.exit_code == 2 and "empty" in r.output


def test_grasp_reference_from_the_synthesiser_guides_generation(pipe, tiny_model, tmp_path) -> None:
    from hoisynth.geometry.mesh import ObjectMesh

    ref = GraspReference.synthesize("glass_medium", ("left",), steps=60)
    ref.validate()
    assert set(ref.hands) == {"left"}
    # The grasp sits on the object (resting at the origin): the posed hand touches its surface.
    out = pipe.hand_model(
        torch.as_tensor(ref.hands["left"]["global_orient"][None], dtype=torch.float32),
        pipe.hand_model.encode_hand_pose(
            torch.as_tensor(ref.hands["left"]["hand_pose"][None], dtype=torch.float32), "left"
        ),
        torch.as_tensor(ref.hands["left"]["transl"][None], dtype=torch.float32),
        side="left",
    )
    from hoisynth.data.objects import builtin_object
    from hoisynth.pipeline import rest_on_table

    mesh = rest_on_table(ObjectMesh.from_trimesh(builtin_object("glass_medium").mesh))
    sd = mesh.signed_distance(out.vertices[0].detach().double().numpy())
    assert sd.min() > -0.004 and (abs(sd) < 0.005).sum() >= 10
    from hoisynth.cli import app

    r = CliRunner().invoke(
        app,
        [
            "generate",
            "The person lifts the glass with their left hand.",
            "--object",
            "glass_medium",
            "--grasp-ref",
            "synth",
            "--steps",
            "3",
            "--frames",
            "60",
            "--checkpoint",
            str(tiny_model),
            "--out",
            str(tmp_path / "g"),
            "--no-html",
        ],
    )
    assert r.exit_code == 0, r.output
    assert json.loads((tmp_path / "g" / "summary.json").read_text())["prompts"][0]["samples"]


def test_grasp_reference_from_sequence_is_the_grasp_in_the_object_frame(tiny_dataset) -> None:
    """The reference posed with the object at rest (identity, base at the origin) puts the hand
    joints where the sequence has them relative to its (rotated, moved) object on frame 0."""
    import json

    from scipy.spatial.transform import Rotation

    from hoisynth.data.sequence import HOISequence
    from hoisynth.hands.openhand import OpenHand
    from hoisynth.pipeline import GraspReference

    index = json.loads((tiny_dataset / "index.json").read_text())["sequences"]
    seq = HOISequence.load(tiny_dataset / index[0]["file"])
    rot = Rotation.from_rotvec([0.0, 0.0, 0.7])  # make sure the object is turned
    seq.object_orient[:] = (rot * Rotation.from_rotvec(seq.object_orient[0])).as_rotvec()
    hand = OpenHand(flat_hand_mean=True)
    g = int(seq.labels["grasp_frame"])
    ref = GraspReference.from_sequence(seq, sides=("right", "left"), hand_model=hand)
    world = seq.hand_outputs(hand, frames=[g])
    r0 = Rotation.from_rotvec(seq.object_orient[0])
    for side, params in ref.hands.items():
        expected = r0.inv().apply(world[side].joints[0].double().numpy() - seq.object_transl[0])
        out = hand.forward(
            torch.as_tensor(params["global_orient"], dtype=torch.float32)[None],
            torch.as_tensor(params["hand_pose"], dtype=torch.float32)[None],
            torch.as_tensor(params["transl"], dtype=torch.float32)[None],
            scale=float(seq.hands[side].scale),
            side=side,
        )
        assert np.abs(out.joints[0].double().numpy() - expected).max() < 1e-4


def test_sampling_only_the_real_frames_gives_the_padded_windows_result(pipe, monkeypatch) -> None:
    import hoisynth.pipeline.core as pipeline_core

    assert getattr(pipe.full.net, "padding_free", False)  # a DiT: attention masks the padding
    cfg = GenerationConfig(steps=4, num_frames=60, grasp_frames=20)
    text = "The person lifts the glass with their left hand."
    short = pipe.generate_features(text, "glass_medium", 2, 7, cfg)
    monkeypatch.setattr(pipeline_core, "sampled_window", lambda stage, length, real: length)
    padded = pipe.generate_features(text, "glass_medium", 2, 7, cfg)
    torch.testing.assert_close(short.grasp, padded.grasp, rtol=0, atol=1e-4)
    torch.testing.assert_close(short.full, padded.full, rtol=0, atol=1e-4)


def test_a_prompt_gets_the_usual_length_of_the_action_it_names(pipe, tiny_dataset) -> None:
    import statistics

    from hoisynth.data.stats import action_lengths

    lengths = action_lengths(tiny_dataset)
    records = json.loads((tiny_dataset / "index.json").read_text())["sequences"]
    for action, typical in lengths.items():
        mine = [r for r in records if r["split"] == "train" and r["action"] == action]
        assert typical["count"] == len(mine)
        assert typical["frames"] == int(statistics.median(r["frames"] for r in mine))
        assert typical["grasp_frames"] == int(statistics.median(r["grasp_frame"] + 1 for r in mine))

    saved = pipe.lengths_by_action
    try:
        pipe.lengths_by_action = {"pour": {"frames": 70, "grasp_frames": 25}}
        cfg = GenerationConfig(steps=2)
        poured = pipe.generate_features(
            "The person pours from the glass.", "glass_medium", 1, 0, cfg
        )
        assert poured.full.shape[1] == 70 and poured.grasp_frames == 25
        other = pipe.generate_features("The person lifts the glass.", "glass_medium", 1, 0, cfg)
        assert other.full.shape[1] == pipe.full.info["median_frames"]
        fixed = GenerationConfig(steps=2, num_frames=64, grasp_frames=20)  # the config wins
        assert (
            pipe.generate_features("The person pours.", "glass_medium", 1, 0, fixed).full.shape[1]
            == 64
        )
    finally:
        pipe.lengths_by_action = saved


def test_export_model_keeps_what_sampling_needs(tiny_model, tmp_path) -> None:
    from hoisynth.training.two_stage import export_model

    dest = export_model(tiny_model, tmp_path / "exported")
    assert sorted(p.name for p in (dest / "full").iterdir()) == ["config.json", "ema.safetensors"]
    exported = HOIPipeline.from_pretrained(dest)
    from hoisynth.data.synth.choreography import ACTIONS

    assert exported.lengths_by_action and set(exported.lengths_by_action) <= set(ACTIONS)
    cfg = GenerationConfig(steps=2, refine_contacts=False)
    a = exported.generate_features("The person lifts the glass.", "glass_medium", 1, 0, cfg)
    assert torch.isfinite(a.full).all()
    # A model's card can set its own guidance scale; the config still wins.
    assert exported.resolve_guidance(cfg) == 2.5
    meta = json.loads((dest / "model.json").read_text())
    (dest / "model.json").write_text(json.dumps({**meta, "guidance_scale": 3.5}))
    tuned = HOIPipeline.from_pretrained(dest)
    assert tuned.resolve_guidance(cfg) == 3.5
    assert tuned.resolve_guidance(GenerationConfig(guidance_scale=1.0)) == 1.0
    b = tuned.generate_features("The person lifts the glass.", "glass_medium", 1, 0, cfg)
    assert not torch.allclose(a.full, b.full)


def test_phase_times_add_up_to_the_generation_and_leave_nothing_wrapped(pipe) -> None:
    """bench generate's per-phase breakdown: every phase of one generation is timed once per
    call (exclusive of the phases it calls), the phases and the rest add up to the block, and
    the wrapped functions are the originals again afterwards."""
    import hoisynth.refine as refine
    from hoisynth.pipeline import core
    from hoisynth.pipeline.phases import phase_times

    originals = (core.HOIPipeline._sample_stage, refine.refine_contacts, core.postprocess)
    cfg = GenerationConfig(steps=3, num_frames=60, grasp_frames=30)
    with phase_times() as times:
        seq = pipe.generate("The person lifts the glass.", "glass_medium", 1, 0, cfg)[0]
    assert (core.HOIPipeline._sample_stage, refine.refine_contacts, core.postprocess) == originals
    rows = {name: (wall, cpu, calls) for name, wall, cpu, calls in times.rows()}
    assert rows["sampling.grasp"][2] == 1 and rows["sampling.interaction"][2] == 1
    assert rows["refine"][2] == 2  # the refinement and the track's pull-in refinement
    assert rows["track"][2] == 1 and rows["cleanup"][2] == 1
    # posed by the refinement (its vertices reach the track unless its release step re-posed
    # a hand) and for the transition speed
    assert rows["hand_posing"][2] in (2, 3)
    assert all(wall >= 0.0 and cpu >= 0.0 for wall, cpu, _ in rows.values())
    assert sum(wall for wall, _, _ in rows.values()) == pytest.approx(times.total_wall, rel=1e-6)
    assert "sampling.grasp" in times.format() and seq.metadata["contact_track"]["holds"] is not None
    assert set(times.as_dict()) == {*rows, "total"}


def test_bench_generate_prints_the_phases_and_the_cpu_time(tiny_model) -> None:
    from hoisynth.cli import app

    runner = CliRunner()
    args = ["bench", "generate", "--checkpoint", str(tiny_model), "--repeats", "0", "--steps", "2"]
    out = runner.invoke(app, [*args, "--json"])
    assert out.exit_code == 0, out.output
    figures = json.loads(out.output.strip().splitlines()[-1])
    assert figures["end_to_end_cpu_s"] > 0 and figures["first_sequence_s"] > 0
    phases = figures["phases"]
    assert {"sampling.grasp", "sampling.interaction", "refine", "track", "total"} <= set(phases)
    assert phases["total"]["cpu_s"] >= phases["refine"]["cpu_s"] >= 0
    text = runner.invoke(app, args)
    assert text.exit_code == 0, text.output
    assert "first sequence per phase" in text.output and "load average" in text.output
