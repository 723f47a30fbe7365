"""A DiT conditioned on a scene: scene encoder + :class:`~hoisynth.models.dit.DiT`.

``SceneDiT(dit_config, encoder)`` builds the DiT with ``context_dim`` = the encoder's token width
(local tokens join the text tokens in every block's cross-attention) and ``scene_dim`` = its
global width (the global token joins the AdaLN vector), FlowHOI Sec. IV-C. The encoder is trained
with the denoiser. With the ``none`` encoder both widths are 0 and the DiT is the plain one.

Generative processes call ``net(x, t, cond)``; :meth:`SceneDiT.bind` returns such a callable with
the scene fixed. A batch that is a multiple of the scene batch (CFG stacks the conditional and the
unconditional halves) gets the scenes repeated; rows with ``cond.drop`` see the learned nulls of
the scene streams, exactly like the text.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import asdict, replace
from typing import Any

import torch
from torch import nn

from hoisynth.errors import CheckpointError
from hoisynth.models.conditioning import Condition
from hoisynth.models.dit import ContextTokens, DiT, DiTConfig
from hoisynth.models.registry import register_backbone_kind
from hoisynth.scene.encoders import (
    SceneEncoder,
    SceneEncoderConfig,
    SceneEncoding,
    build_scene_encoder,
)
from hoisynth.scene.features import SceneBatch
from hoisynth.scene.format import SceneError


class SceneDiT(nn.Module):
    """``forward(x (B, T, D), t (B,), cond, scene: SceneBatch | SceneEncoding | None)``."""

    kind = "scene_dit"
    padding_free = True

    def __init__(self, dit_config: DiTConfig, encoder: SceneEncoder, tokens: bool = True) -> None:
        super().__init__()
        self.encoder = encoder
        self.tokens = bool(tokens)
        self.dit = DiT(
            replace(
                dit_config,
                context_dim=encoder.token_dim if self.tokens else 0,
                scene_dim=encoder.global_dim,
            )
        )
        self.config = self.dit.config

    @property
    def has_scene_input(self) -> bool:
        """Whether the scene can change the output (False for the ``none`` encoder)."""
        return self.encoder.token_dim > 0 or self.encoder.global_dim > 0

    def backbone_spec(self) -> dict[str, Any]:
        """What rebuilds this network (see the module docstring)."""
        config = {
            k: list(v) if isinstance(v, tuple) else v for k, v in asdict(self.dit.config).items()
        }
        return {
            "kind": self.kind,
            "config": config,
            "encoder": self.encoder.config.to_dict(),
            "tokens": self.tokens,
        }

    @classmethod
    def from_spec(cls, spec: dict[str, Any]) -> SceneDiT:
        config = {k: v for k, v in spec["config"].items() if k not in ("context_dim", "scene_dim")}
        encoder = build_scene_encoder(SceneEncoderConfig(**spec.get("encoder", {})))
        return cls(DiTConfig(**config), encoder, tokens=bool(spec.get("tokens", True)))

    def load_init_weights(self, state: dict[str, torch.Tensor], ckpt: object = None) -> None:
        """Start from a scene-less DiT's weights (``init_from``): every DiT weight is loaded,
        the scene projection and its null start at 0 (so the output is that model's until
        training moves them), the encoder keeps its random start. A scene DiT's own weights
        (keys ``dit.*`` / ``encoder.*``) load as they are."""
        if any(k.startswith("dit.") for k in state):
            self.load_state_dict(state)
            return
        own = self.dit.state_dict()
        new = [k for k in own if k not in state]
        bad = [k for k in new if not k.startswith(("scene_vector.", "context_tokens."))]
        unknown = [k for k in state if k not in own]
        wrong = [k for k in state if k in own and own[k].shape != state[k].shape]
        if bad or unknown or wrong:
            what = (bad or unknown or wrong)[0]
            raise CheckpointError(
                f"init_from weights in {ckpt} do not fit this scene DiT (parameter {what!r}); "
                "start from a DiT with the same sizes (backbone_overrides)"
            )
        merged = {**own, **state}
        self.dit.load_state_dict(merged)
        if self.dit.scene_vector is not None:
            with torch.no_grad():
                self.dit.scene_vector.proj.weight.zero_()
                self.dit.scene_vector.proj.bias.zero_()
                self.dit.scene_vector.null.zero_()

    def encode(self, scene: SceneBatch | SceneEncoding | None) -> SceneEncoding | None:
        if scene is None or isinstance(scene, SceneEncoding):
            return scene
        enc = self.encoder(scene)
        return enc if self.tokens else SceneEncoding(None, None, enc.vector)

    def forward(
        self,
        x: torch.Tensor,
        t: torch.Tensor,
        cond: Condition | None = None,
        scene: SceneBatch | SceneEncoding | None = None,
    ) -> torch.Tensor:
        enc = self.encode(scene)
        context = None
        if enc is not None and (enc.tokens is not None or enc.vector is not None):
            b = x.shape[0]
            ref = enc.tokens if enc.tokens is not None else enc.vector
            if b != ref.shape[0]:
                if b % ref.shape[0]:
                    raise SceneError(
                        f"{b} motions for {ref.shape[0]} scenes; give one scene per motion "
                        "(or one scene for all)"
                    )
                k = b // ref.shape[0]
                rep = lambda v: None if v is None else v.repeat(k, *([1] * (v.dim() - 1)))  # noqa: E731
                enc = SceneEncoding(rep(enc.tokens), rep(enc.mask), rep(enc.vector))
            context = ContextTokens(enc.tokens, enc.mask, enc.vector)
        return self.dit(x, t, cond, context)

    def bind(
        self, scene: SceneBatch | SceneEncoding | None
    ) -> Callable[[torch.Tensor, torch.Tensor, Condition | None], torch.Tensor]:
        """A ``net(x, t, cond)`` callable with the scene encoded once (for samplers)."""
        enc = self.encode(scene)

        def net(x: torch.Tensor, t: torch.Tensor, cond: Condition | None = None) -> torch.Tensor:
            return self.forward(x, t, cond, enc)

        net.config = self.config  # type: ignore[attr-defined]
        net.padding_free = True  # type: ignore[attr-defined]
        return net


register_backbone_kind(SceneDiT.kind, SceneDiT.from_spec)
