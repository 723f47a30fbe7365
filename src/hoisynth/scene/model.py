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
from dataclasses import replace

import torch
from torch import nn

from hoisynth.models.conditioning import Condition
from hoisynth.models.dit import ContextTokens, DiT, DiTConfig
from hoisynth.scene.encoders import SceneEncoder, SceneEncoding
from hoisynth.scene.features import SceneBatch
from hoisynth.scene.format import SceneError


class SceneDiT(nn.Module):
    """``forward(x (B, T, D), t (B,), cond, scene: SceneBatch | SceneEncoding | None)``."""

    kind = "scene_dit"
    padding_free = True

    def __init__(self, dit_config: DiTConfig, encoder: SceneEncoder) -> None:
        super().__init__()
        self.encoder = encoder
        self.dit = DiT(
            replace(dit_config, context_dim=encoder.token_dim, scene_dim=encoder.global_dim)
        )
        self.config = self.dit.config

    def encode(self, scene: SceneBatch | SceneEncoding | None) -> SceneEncoding | None:
        if scene is None or isinstance(scene, SceneEncoding):
            return scene
        return self.encoder(scene)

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
