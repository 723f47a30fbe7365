"""Scene guidance with a model's own weights: the goal resolver, the path and clearance terms,
the support the post-processing puts the object on, obstacles in the path, the CLI options."""

from __future__ import annotations

import functools
from dataclasses import replace

import numpy as np
import pytest
import torch

from hoisynth.data.features import FeatureConfig
from hoisynth.scene import GoalRegion, Scene, SceneBox
from hoisynth.scene.format import SceneError
from hoisynth.scene.guidance import (
    SceneGuidance,
    SceneGuidanceConfig,
    resolve_goal,
    settle_on_support,
    support_surface,
    timed_path,
)


def _scene() -> Scene:
    table = SceneBox("table", (0, 0.15, -0.02), (0.65, 0.6, 0.02), name="table")
    shelf = SceneBox("shelf", (0.0, 0.45, 0.19), (0.2, 0.08, 0.01), name="shelf_top")
    red = SceneBox("red box", (0.25, 0.3, 0.05), (0.04, 0.04, 0.05), name="box_0")
    blue = SceneBox("blue box", (-0.25, 0.3, 0.05), (0.04, 0.04, 0.05), name="box_1")
    goals = [
        GoalRegion("top_shelf", "on the top shelf", (0.0, 0.45, 0.2), (0.1, 0.02, 0.004), "shelf_top"),
        GoalRegion("left_of_box_0", "to the left of the red box", (0.11, 0.3, 0), (0.02, 0.02, 0.004)),
        GoalRegion("left_of_box_1", "to the left of the blue box", (-0.39, 0.3, 0), (0.02, 0.02, 0.004)),
    ]  # fmt: skip
    return Scene([table, shelf, red, blue], goals)


def test_the_resolver_picks_the_region_the_prompt_names_and_refuses_what_the_scene_lacks():
    scene = _scene()
    assert resolve_goal("He sets it down on the top shelf.", scene).name == "top_shelf"
    assert resolve_goal("The person puts the cup onto the shelf.", scene).name == "top_shelf"
    assert (
        resolve_goal("She places it left of the blue box with her left hand", scene).name
        == "left_of_box_1"
    )
    # a hand is not a place; no place named: no goal
    assert resolve_goal("The person lifts the mug with their left hand.", scene) is None
    with pytest.raises(SceneError, match="several goal regions"):
        resolve_goal("The person puts it to the left of the box.", scene)
    with pytest.raises(SceneError, match="no goal region for") as err:
        resolve_goal("The person puts it to the right of the red box.", scene)
    assert "\n" not in str(err.value) and "'to the left of the red box'" in str(err.value)
    bare = Scene(scene.parts[:1], [])
    with pytest.raises(SceneError, match="no goal region"):
        SceneGuidance(bare, "The person puts the mug on the top shelf.")
    with pytest.raises(SceneError, match="unknown scene guidance"):
        SceneGuidance(scene, "The person lifts the mug.", "fast")


def test_support_is_the_board_under_the_object_and_the_table_elsewhere():
    support = support_surface(_scene())
    z = support(
        np.array([[0.05, 0.45, 0.2], [0.05, 0.45, 0.21], [0.05, 0.45, 0.05], [0.4, 0.0, 0.0]])
    )
    np.testing.assert_allclose(z, [0.2, 0.2, 0.0, 0.0])  # board top 0.2; under it: the table


def test_timed_path_is_still_then_eased_through_the_waypoints():
    way = [np.zeros(3), np.array([0, 0, 0.1]), np.array([0, 0.3, 0.1]), np.array([0, 0.3, 0.0])]
    path = timed_path(way, 51, (0.1, 0.2, 0.4, 0.2, 0.1))
    np.testing.assert_allclose(path[:6], 0.0, atol=1e-12)  # still for the first tenth
    np.testing.assert_allclose(path[-6:], [[0, 0.3, 0.0]] * 6, atol=1e-12)
    assert np.abs(np.diff(path, axis=0)).max() < 0.025  # no jump
    with pytest.raises(SceneError, match="waypoints"):
        timed_path(way, 10, (0.5, 0.5))


class _Stage:
    """What the guidance terms use of a stage: its normalisation."""

    def __init__(self, dim: int) -> None:
        g = torch.Generator().manual_seed(0)
        self.mean = torch.randn(dim, generator=g) * 0.1
        self.std = torch.rand(dim, generator=g) + 0.5

    def normalize(self, x):
        return (x - self.mean) / self.std

    def denormalize(self, x):
        return x * self.std + self.mean


@functools.cache
def _hand_model():
    from hoisynth.hands import create

    return create("openhand")


def _context(frames: int = 30, grasp_frames: int = 8, num: int = 2):
    import trimesh

    from hoisynth.geometry.mesh import ObjectMesh
    from hoisynth.pipeline.scene_hooks import GuideContext

    mesh = trimesh.creation.box((0.06, 0.06, 0.08))
    mesh.apply_translation((0, 0, 0.04))
    feats = FeatureConfig()
    return GuideContext(
        text="The person picks up the cup with their right hand and puts it on the top shelf.",
        features=feats, stage=_Stage(feats.dim), grasp_frames=grasp_frames, frames=frames,
        window=frames, num_samples=num, object_position=np.array([0.0, 0.04, 0.0]),
        mesh=ObjectMesh.from_trimesh(mesh), fps=20.0, hand_model=_hand_model(),
    )  # fmt: skip


def test_goal_guidance_puts_the_sampled_object_in_the_goal_region():
    """A flow sampler whose network knows nothing of the goal (a constant-velocity field) ends
    with the object in the goal region once the goal term runs, and the holding hand with it."""
    from hoisynth.generative.flow import FlowConfig, FlowMatching
    from hoisynth.generative.sampling import sample

    ctx = _context()
    scene = _scene()
    guide = SceneGuidance(scene, ctx.text, SceneGuidanceConfig(terms=("goal_path",)))
    callback = guide.sampling_callback(ctx)
    dim = ctx.features.dim

    def net(x, t, cond):  # x prediction: always the zero motion (the object stays put)
        return torch.zeros_like(x)

    shape = (ctx.num_samples, ctx.window, dim)
    gen = torch.Generator().manual_seed(0)
    x = sample(FlowMatching(FlowConfig(prediction="x")), net, shape, None, sampler="euler", steps=4,
               generator=gen, callback=callback)  # fmt: skip
    raw = ctx.stage.denormalize(x).numpy()
    sl = ctx.features.slices()
    end = raw[:, ctx.frames - 1, sl["object.position"]] + ctx.object_position
    goal = scene.goal("top_shelf")
    assert goal.contains(end, tol=1e-5).all(), end
    # the right hand (named) keeps its offset to the object at the grasp over the carry
    a = ctx.grasp_frames - 1
    off = raw[:, :, sl["right.transl"]] - raw[:, :, sl["object.position"]]
    mid = (a + ctx.frames) // 2
    np.testing.assert_allclose(off[:, mid], off[:, a], atol=1e-5)
    # without the guide the object stays where it started
    free = sample(FlowMatching(FlowConfig(prediction="x")), net, shape, None, sampler="euler", steps=4,
                  generator=torch.Generator().manual_seed(0))  # fmt: skip
    still = ctx.stage.denormalize(free).numpy()[:, ctx.frames - 1, sl["object.position"]]
    assert not goal.contains(still + ctx.object_position).any()
    assert guide.describe()["plan"]["goal"] == "top_shelf"


def test_hand_clearance_moves_a_hand_out_of_a_box():
    from hoisynth.scene.guidance import _HandClearance

    ctx = _context(frames=4, grasp_frames=2, num=1)
    box = SceneBox("red box", (0.0, 0.3, 0.1), (0.1, 0.1, 0.1), name="box_0")
    table = SceneBox("table", (0, 0.15, -0.02), (0.65, 0.6, 0.02), name="table")
    scene = Scene([table, box])
    term = _HandClearance(scene, ctx, margin=0.01, until=1.0, n_points=64)
    sl = ctx.features.slices()
    raw = torch.zeros(1, 4, ctx.features.dim)
    raw[..., sl["right.rot6d"]] = torch.tensor([1.0, 0, 0, 0, 1, 0])
    raw[..., sl["left.rot6d"]] = torch.tensor([1.0, 0, 0, 0, 1, 0])
    raw[0, :, sl["right.transl"]] = torch.tensor([0.0, 0.22, 0.1])  # inside the box
    raw[0, :, sl["left.transl"]] = torch.tensor([-0.4, -0.2, 0.1])  # far from it
    out = ctx.stage.denormalize(term.push(ctx.stage.normalize(raw)))

    def deepest(x, side):
        t = x[0, :, sl[f"{side}.transl"]] + term.pivot[side] + term.origin
        return scene.sdf((term.local[side][None] + t[:, None]).double(), exclude=("table",)).min()

    assert deepest(raw, "right") < -0.02
    assert deepest(out, "right") > 0.0  # moved out (one projection of the deepest point)
    torch.testing.assert_close(out[0, :, sl["left.transl"]], raw[0, :, sl["left.transl"]])


def _handless_triangle(transl):
    """A sequence of a small triangle object along ``transl`` (n, 3) with no hand present."""
    from hoisynth.data.sequence import HandTrack, HOISequence

    n = len(transl)
    verts = np.array([[0, 0, 0], [0.02, 0, 0], [0, 0.02, 0.05]], np.float32)
    hand = HandTrack(np.zeros((n, 3), np.float32), np.zeros((n, 45), np.float32),
                     np.zeros((n, 3), np.float32), present=False)  # fmt: skip
    return HOISequence(fps=20.0, object_name="o", object_vertices=verts,
                       object_faces=np.array([[0, 1, 2]]), object_transl=transl,
                       object_orient=np.zeros((n, 3), np.float32),
                       hands={"right": hand, "left": hand})  # fmt: skip


def test_settle_on_support_lowers_a_hovering_object_onto_the_board():
    n = 6
    transl = np.zeros((n, 3), np.float32)
    transl[:, 2] = [0.3, 0.25, 0.204, 0.204, 0.204, 0.204]
    transl[:, 1] = 0.45
    seq = _handless_triangle(transl)
    out = settle_on_support(seq, support_surface(_scene()))
    np.testing.assert_allclose(out.object_transl[2:, 2], 0.2, atol=1e-6)
    np.testing.assert_allclose(out.object_transl[:2], seq.object_transl[:2])
    assert settle_on_support(seq, None) is seq
    sunk = settle_on_support(
        replace(seq, object_transl=transl - [0, 0, 0.007]), support_surface(_scene())
    )
    np.testing.assert_allclose(sunk.object_transl[2:, 2], 0.2, atol=1e-6)  # raised onto it
    far = replace(seq, object_transl=transl + [0, 0, 0.02])  # 2.4 cm above: not resting
    assert settle_on_support(far, support_surface(_scene())) is far


def test_refine_needs_no_hand_for_an_object_resting_on_a_shelf():
    from hoisynth.refine import unsupported_frames

    n = 5
    transl = np.tile(np.array([0.0, 0.45, 0.2], np.float32), (n, 1))
    seq = _handless_triangle(transl)
    assert unsupported_frames(seq).all()  # 20 cm above the table
    assert not unsupported_frames(seq, support=support_surface(_scene())).any()


def test_an_obstacle_in_the_path_stands_between_start_and_goal():
    from hoisynth.scene.sampler import add_obstacle_in_path

    scene = _scene()
    start, goal = np.array([0.0, 0.04, 0.0]), scene.goal("top_shelf").center
    out = add_obstacle_in_path(scene, start, goal, np.random.default_rng(0), 0.04)
    box = out.part("path_box")
    d = (goal - start)[:2]
    along = float(np.dot(box.center[:2] - start[:2], d) / np.dot(d, d))
    rel = box.center[:2] - start[:2]
    across = abs(float(d[0] * rel[1] - d[1] * rel[0])) / float(np.linalg.norm(d))
    assert 0.35 <= along <= 0.65 and across < 1e-9 and box.center[2] == box.half_size[2]
    assert Scene(scene.parts[1:]).sdf(box.corners()).min() >= 0.03  # clear of the others
    assert (
        add_obstacle_in_path(scene, start, start + [0.05, 0, 0], np.random.default_rng(0)) is None
    )


def test_cli_scene_guidance_options_are_checked_before_the_model_loads(tmp_path):
    from typer.testing import CliRunner

    from hoisynth.cli import app

    path = _scene().save(tmp_path / "scene.json")
    out = tmp_path / "out"
    base = ["generate", "--scene", str(path), "--out", str(out)]
    r = CliRunner().invoke(app, [*base, "The person lifts the mug.", "--scene-guidance", "off"])
    assert r.exit_code == 2 and "has no scene input" in r.output
    r = CliRunner().invoke(app, [*base, "The person lifts the mug.", "--scene-guidance", "fast"])
    assert r.exit_code == 2 and "unknown --scene-guidance" in r.output
    r = CliRunner().invoke(app, [*base, "The person puts it to the right of the red box."])
    assert r.exit_code == 2 and "no goal region for" in r.output
    assert not out.exists()
    r = CliRunner().invoke(
        app, ["data", "synth", "--out", str(tmp_path / "d"), "--obstacles-in-path"]
    )
    assert r.exit_code == 2 and "needs --scenes" in r.output


def test_scene_eval_model_specs():
    from hoisynth.scene.evaluate import split_model_spec

    assert split_model_spec("default") == ("default", None)
    assert split_model_spec("default@full") == ("default", "full")
    assert split_model_spec("runs/m@goal") == ("runs/m", "goal")
    with pytest.raises(ValueError, match="unknown scene guidance preset"):
        split_model_spec("default@fast")


def test_the_viewer_payload_carries_the_scene_boxes_but_the_table():
    from hoisynth.data.sequence import HandTrack, HOISequence
    from hoisynth.viz.web.payload import build_payload, decode_payload

    n = 3
    verts = np.array([[0, 0, 0], [0.02, 0, 0], [0, 0.02, 0.05]], np.float32)
    hand = HandTrack(np.zeros((n, 3), np.float32), np.zeros((n, 45), np.float32),
                     np.zeros((n, 3), np.float32), present=False)  # fmt: skip
    scene = _scene()
    seq = HOISequence(fps=20.0, object_name="o", object_vertices=verts,
                      object_faces=np.array([[0, 1, 2]]), object_transl=np.zeros((n, 3), np.float32),
                      object_orient=np.zeros((n, 3), np.float32), hands={"right": hand, "left": hand},
                      metadata={"scene": scene.to_dict()})  # fmt: skip
    (dec,) = decode_payload(build_payload(seq))
    assert dec.scene_vertices.shape == (36 * 3, 3) and dec.scene_faces.shape == (12 * 3, 3)
    boxes = Scene(scene.parts[1:])  # every vertex on a box's surface, none on the table's
    np.testing.assert_allclose(boxes.sdf(dec.scene_vertices.astype(np.float64)), 0.0, atol=1e-6)
    tri = dec.scene_vertices[dec.scene_faces]  # outward: the normal points away from its box
    normal = np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0])
    outside = tri.mean(axis=1) + 1e-3 * normal / np.linalg.norm(normal, axis=1, keepdims=True)
    assert (boxes.sdf(outside.astype(np.float64)) > 0).all()
    (bare,) = decode_payload(build_payload(replace(seq, metadata={})))
    assert bare.scene_vertices is None


def test_the_renderer_draws_the_scene_parts_with_the_table():
    from hoisynth.data.sequence import HandTrack, HOISequence
    from hoisynth.viz.scene import SCENE_RGB, build_scene, frame_meshes

    n = 2
    verts = np.array([[0, 0, 0], [0.02, 0, 0], [0, 0.02, 0.05]], np.float32)
    hand = HandTrack(np.zeros((n, 3), np.float32), np.zeros((n, 45), np.float32),
                     np.zeros((n, 3), np.float32), present=False)  # fmt: skip
    seq = HOISequence(fps=20.0, object_name="o", object_vertices=verts,
                      object_faces=np.array([[0, 1, 2]]), object_transl=np.zeros((n, 3), np.float32),
                      object_orient=np.zeros((n, 3), np.float32), hands={"right": hand, "left": hand},
                      metadata={"scene": _scene().to_dict()})  # fmt: skip
    frames = build_scene(seq)
    colours = [m[2] for m in frame_meshes(frames, 0)]
    assert SCENE_RGB in colours
    assert SCENE_RGB not in [m[2] for m in frame_meshes(frames, 0, table=False)]
    assert build_scene(replace(seq, metadata={})).scene_parts is None


def _grasp_prefix(ctx, hand_z: float):
    """A grasp-stage output whose right hand holds the object from behind (-y), its lowest
    vertex ``hand_z`` metres above the object's base, the left hand far away."""
    from hoisynth.scene.guidance import posed_hand_vertices

    sl = ctx.features.slices()
    pre = torch.zeros(ctx.num_samples, ctx.grasp_frames, ctx.features.dim)
    for s in ("right", "left"):
        pre[..., sl[f"{s}.rot6d"]] = torch.tensor([1.0, 0, 0, 0, 1, 0])
    pre[..., sl["object.rot6d"]] = torch.tensor([1.0, 0, 0, 0, 1, 0])
    pre[..., sl["left.transl"]] = torch.tensor([-0.4, -0.3, 0.1])
    pre[..., sl["right.transl"]] = torch.tensor([0.0, -0.09, 0.0])
    v = posed_hand_vertices(ctx.hand_model, pre[0, -1:], sl, "right", ctx.object_position)
    pre[..., sl["right.transl"]] += torch.tensor([0.0, 0.0, hand_z - float(v[..., 2].min())])
    return pre


def test_posed_hand_vertices_are_the_hand_models_own():
    from hoisynth.hands import create
    from hoisynth.scene.guidance import posed_hand_vertices

    feats = FeatureConfig()
    sl = feats.slices()
    raw = torch.randn(3, feats.dim, generator=torch.Generator().manual_seed(0)) * 0.3
    origin = np.array([0.1, 0.2, 0.0])
    for hm in (_hand_model(), create("openhand", flat_hand_mean=True)):
        for side in ("right", "left"):
            got = posed_hand_vertices(hm, raw, sl, side, origin, every=5)
            # the sequence path: the PCA pose decoded, the stored pose encoded, forward
            coeffs = raw[:, sl[f"{side}.pose"]].double()
            stored = coeffs @ torch.as_tensor(hm.model_data(side).pca_components[:24]).double()
            if not hm.flat_hand_mean:
                stored = stored + torch.as_tensor(hm.model_data(side).pca_mean).double()
                stored = hm.encode_hand_pose(stored.to(hm.dtype), side)
            from hoisynth.geometry.rotations import rotation_6d_to_axis_angle

            want = hm.forward(
                rotation_6d_to_axis_angle(raw[:, sl[f"{side}.rot6d"]]).to(hm.dtype),
                stored.to(hm.dtype),
                raw[:, sl[f"{side}.transl"]].to(hm.dtype) + torch.as_tensor(origin, dtype=hm.dtype),
                side=side,
            ).vertices[:, ::5]
            torch.testing.assert_close(got, want.float(), atol=1e-5, rtol=0)


def test_the_carry_is_planned_with_the_holding_hand_and_the_hand_goes_back_clear():
    """A right hand that reaches 1 cm below the object's base at the grasp (as grasps on the
    table do; the post-processing lifts it) is carried through the shelf board when the path is
    planned for the object alone; planned with the hand (raised clear of the base), the hand
    stays out of every part over the carry and on its way back after the release."""
    from hoisynth.generative.flow import FlowConfig, FlowMatching
    from hoisynth.generative.sampling import sample
    from hoisynth.scene.guidance import posed_hand_vertices

    scene = _scene()
    base = replace(_context(frames=30, grasp_frames=5, num=1), text=(
        "The person picks up the cup with their right hand and puts it on the top shelf."))  # fmt: skip
    ctx = replace(base, prefix=_grasp_prefix(base, -0.01))
    sl = ctx.features.slices()

    def net(x, t, cond):  # x prediction: always the zero motion
        return torch.zeros_like(x)

    def deepest(hand_geometry: bool):
        cfg = SceneGuidanceConfig(terms=("goal_path",), hand_geometry=hand_geometry)
        guide = SceneGuidance(scene, ctx.text, cfg)
        callback = guide.sampling_callback(ctx)
        shape = (1, ctx.window, ctx.features.dim)
        x = sample(FlowMatching(FlowConfig(prediction="x")), net, shape, None, sampler="euler",
                   steps=2, generator=torch.Generator().manual_seed(0), callback=callback)  # fmt: skip
        raw = ctx.stage.denormalize(x)[0]
        a = ctx.grasp_frames - 1
        v = posed_hand_vertices(ctx.hand_model, raw[a:], sl, "right", ctx.object_position)
        obj = raw[:, sl["object.position"]] + torch.as_tensor(ctx.object_position).float()
        assert scene.goal("top_shelf").contains(obj[-1].numpy(), tol=1e-5)
        d = scene.sdf(v.double().numpy(), exclude=("table",)).min(axis=1)
        return d, guide.describe()["plan"]

    d, plan = deepest(True)
    assert plan["cleared_by"] == "object and hands" and plan["hands_back"]["right"] is not None
    assert d.min() > 0.0, d.min()  # out of every part, the carry and the way back
    d_object_only, plan = deepest(False)
    assert plan["cleared_by"] == "object" and d_object_only.min() < -0.005  # into the board
