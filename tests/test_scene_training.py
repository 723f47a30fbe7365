"""Scene fine-tuning: step 0 is the shipped model, a few trainer steps make the pipeline's output
follow the scene, the checkpoint spec rebuilds the network, scene-less models refuse a scene."""

from __future__ import annotations

import numpy as np
import pytest
import torch
from safetensors.torch import load_file

from hoisynth.models.registry import backbone_spec, build_backbone_from_spec
from hoisynth.pipeline import GenerationConfig, HOIPipeline
from hoisynth.pipeline.core import DEFAULT_MODEL_DIR
from hoisynth.pipeline.inputs import PipelineError
from hoisynth.pipeline.stages import StageModel
from hoisynth.scene import Scene, SceneBox
from hoisynth.scene.features import collate_scene_inputs, prepare_scene_input
from hoisynth.scene.training import SceneStageDataset, build_scene_network
from hoisynth.training.trainer import Trainer
from test_scene_model import TEXT

PROMPT = "The person lifts the mug with the right hand and puts it down."


def _scene(x: float) -> Scene:
    table = SceneBox("table", (0, 0.15, -0.02), (0.65, 0.6, 0.02), name="table")
    box = SceneBox("red box", (x, 0.3, 0.06), (0.05, 0.05, 0.06), name="box_0")
    return Scene([table, box])


def _inputs() -> list:
    return [
        prepare_scene_input(_scene(x), num_points=64, n_surface=1500, text_encoder=TEXT)
        for x in (-0.3, 0.3)
    ]


@pytest.fixture(scope="module")
def shipped() -> HOIPipeline:
    return HOIPipeline.from_pretrained("default")


def test_scene_fine_tune_starts_as_the_shipped_model_then_follows_the_scene(shipped, tmp_path):
    full = shipped.full
    net = build_scene_network(full.config, "pointnet")
    net.load_init_weights(load_file(str(DEFAULT_MODEL_DIR / "full" / "ema.safetensors")))
    scene_pipe = HOIPipeline(
        shipped.grasp, StageModel(net, full.process, full.config), shipped.bps, shipped.hand_model
    )
    scene_pipe.lengths_by_action = shipped.lengths_by_action
    scene_pipe.default_guidance_scale = shipped.default_guidance_scale
    scenes = _inputs()
    one = [collate_scene_inputs([s]) for s in scenes]
    cfg = GenerationConfig(steps=2, postprocess=False)

    def sample(pipe: HOIPipeline, scene=None) -> torch.Tensor:
        return pipe.generate_features(PROMPT, "mug_medium", 1, 0, cfg, scene=scene).full

    plain = sample(shipped)
    assert torch.equal(sample(scene_pipe, one[0]), plain)  # the scene projection starts at 0
    with pytest.raises(PipelineError, match="no scene input"):
        sample(shipped, one[0])

    # A few steps of the real trainer on two scenes whose motions differ.
    rng = np.random.default_rng(0)
    items = []
    emb = shipped.text_encoder.encode([PROMPT])
    code = shipped.encode_inputs(PROMPT, shipped_mesh())[1]
    for k in range(4):
        x = torch.as_tensor(rng.normal(size=(24, full.mean.numel())), dtype=torch.float32)
        x[:, :3] = 1.5 if k % 2 == 0 else -1.5  # the object goes where its scene says
        items.append(
            {
                "x": x,
                "text_tokens": emb.tokens[0],
                "text_mask": emb.mask[0],
                "text_pooled": emb.pooled[0],
                "object_code": code[0],
                "extra": torch.zeros(full.config.data.extra_dim),
                "index": torch.tensor(k),
                "scene": scenes[k % 2],
            }
        )
    config = full.config.with_overrides(
        {"max_steps": 8, "batch_size": 4, "lr": 2e-3, "warmup_steps": 0, "cond_drop_prob": 0.0,
         "device": "cpu", "progress": False, "tensorboard": False, "ckpt_every": 1000,
         "out_dir": str(tmp_path / "run"), "init_from": None}
    )  # fmt: skip
    trainer = Trainer(config, items, collate_fn=SceneStageDataset.collate, network=net)
    result = trainer.fit(save_final=True)
    assert result.step == 8 and result.checkpoint is not None
    net.eval()
    a, b = sample(scene_pipe, one[0]), sample(scene_pipe, one[1])
    # The output depends on the scene now. Unused, the two samples are the same computation
    # and differ by exactly 0; 8 steps move a zero-started projection only a little (6.7e-5 in
    # a fresh clone on 2 threads), so the bar sits far below that and far above 0.
    assert (a - b).abs().max() > 1e-7

    # The checkpoint's spec rebuilds the same network (what the pipeline loads).
    rebuilt = build_backbone_from_spec(backbone_spec(net))
    rebuilt.load_state_dict(net.state_dict())
    rebuilt.eval()
    scene_pipe.full = StageModel(rebuilt, full.process, full.config)
    assert torch.equal(sample(scene_pipe, one[0]), a)


def shipped_mesh():
    from hoisynth.pipeline.inputs import placed_object

    return placed_object("mug_medium")


def test_data_synth_actions_and_goal_share_options():
    from hoisynth.data.synth.generate import SynthConfig, draw_specs
    from hoisynth.errors import HoisynthError
    from hoisynth.scene.synth import SceneSynthConfig

    specs = draw_specs(SynthConfig(num_train=12, num_test=0, actions=["move", "shake"]))
    assert {s.action for s in specs} <= {"move", "shake"} and len(specs) == 12
    assert [s.action for s in draw_specs(SynthConfig(num_train=6, num_test=0))] == [
        s.action for s in draw_specs(SynthConfig(num_train=6, num_test=0, actions=None))
    ]
    with pytest.raises(HoisynthError, match="unknown actions"):
        draw_specs(SynthConfig(num_train=1, num_test=0, actions=["juggle"]))
    assert SynthConfig().scene_goal_prob == SceneSynthConfig().goal_prob
