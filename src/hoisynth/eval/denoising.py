"""How well a flow stage's clean estimate uses its input, per noise level (``hoisynth bench
denoising``).

A flow sampler's last steps return the network's clean estimate ``x1_hat(x_tau, tau)`` at
``tau`` close to 1, where the input ``x_tau = (1 - tau) x0 + tau x1`` is already nearly the
answer: the identity estimate ``x_tau / tau`` has error ``((1 - tau) / tau)^2`` per normalised
feature. A network that is worse than that there erases the details the input carries (fast
oscillations, exact contacts) and sampling cannot bring them back. This measures both errors on
real sequences (ground truth noised with seeded Gaussian noise, the sequence's own first
detailed text and object, no guidance), per feature group, so a training recipe can be judged
where it matters.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass, field

import numpy as np
import torch

from hoisynth.errors import EvaluationError

DEFAULT_TAUS: tuple[float, ...] = (0.5, 0.7, 0.8, 0.9, 0.95, 0.98)


@dataclass(frozen=True)
class DenoisingRow:
    """Mean squared error (normalised features, real frames) at one noise level.

    Attributes:
        tau: flow time (1 = clean data).
        network_mse: of the network's clean estimate.
        identity_mse: of ``x_tau / tau`` (what the input alone gives).
        groups: per feature group (``object.position``, ``right.pose`` ...): ``(network,
            identity)``.
        sequences: how many sequences were averaged.
    """

    tau: float
    network_mse: float
    identity_mse: float
    groups: dict[str, tuple[float, float]] = field(default_factory=dict)
    sequences: int = 0

    @property
    def ratio(self) -> float:
        """network / identity error (> 1: the network's estimate is worse than its input)."""
        return self.network_mse / max(self.identity_mse, 1e-12)


def denoising_errors(
    pipe: object,
    sequences: Sequence[object],
    taus: Sequence[float] = DEFAULT_TAUS,
    seed: int = 0,
) -> list[DenoisingRow]:
    """Per ``tau``: the interaction (full) stage's clean-estimate error and the identity's on
    ``sequences`` (``HOISequence`` with texts and an object mesh), one noise draw per sequence
    and level (``seed``). The pipeline's full stage must be a flow model with x- or
    v-prediction (both give a clean estimate)."""
    from hoisynth.eval.physical import object_mesh_of

    stage = pipe.full  # type: ignore[attr-defined]
    if getattr(stage, "kind", "flow") != "flow":
        raise EvaluationError(
            "bench denoising measures flow models; this model's interaction stage is "
            f"{stage.kind!r}"
        )
    if not sequences:
        raise EvaluationError("no sequences to measure; give a data folder with a test split")
    bad = [t for t in taus if not 0.0 < float(t) < 1.0]
    if bad:
        raise EvaluationError(f"noise levels must be in (0, 1), got {bad}")
    codec = pipe.codec  # type: ignore[attr-defined]
    slices = codec.config.slices()
    window = int(stage.config.data.num_frames)
    net_sum = {t: {k: 0.0 for k in slices} for t in taus}
    id_sum = {t: {k: 0.0 for k in slices} for t in taus}
    total_net = dict.fromkeys(taus, 0.0)
    total_id = dict.fromkeys(taus, 0.0)
    gen = torch.Generator().manual_seed(int(seed))
    for seq in sequences:
        mesh = object_mesh_of(seq)
        feats = torch.as_tensor(codec.encode(seq, mesh), dtype=torch.float32)[:window]
        texts = getattr(seq, "texts", {}) or {}
        text = (texts.get("detailed") or texts.get("simple") or ["a person uses the object"])[0]
        cond = pipe.condition(text, mesh, 1, feats.shape[0], stage)  # type: ignore[attr-defined]
        x1 = stage.normalize(feats[None])
        for t in taus:
            noise = torch.randn(x1.shape, generator=gen)
            tt = torch.tensor([float(t)])
            x_tau = stage.process.path(noise, x1, tt)
            with torch.no_grad():
                x1_hat, _ = stage.process.split_prediction(stage.net(x_tau, tt, cond), x_tau, t)
            err_net = (x1_hat - x1) ** 2
            err_id = (x_tau / float(t) - x1) ** 2
            total_net[t] += float(err_net.mean())
            total_id[t] += float(err_id.mean())
            for key, sl in slices.items():
                net_sum[t][key] += float(err_net[..., sl].mean())
                id_sum[t][key] += float(err_id[..., sl].mean())
    n = len(sequences)
    return [
        DenoisingRow(
            tau=float(t),
            network_mse=total_net[t] / n,
            identity_mse=total_id[t] / n,
            groups={k: (net_sum[t][k] / n, id_sum[t][k] / n) for k in slices},
            sequences=n,
        )
        for t in taus
    ]


def format_denoising_table(rows: Sequence[DenoisingRow], groups: bool = False) -> str:
    """A markdown table: tau, network MSE, identity MSE, their ratio (and, with ``groups``,
    the ratio per feature group)."""
    if not rows:
        return "(no rows)"
    names = list(rows[0].groups) if groups else []
    head = ["tau", "network MSE", "identity MSE", "network / identity", *names]
    lines = ["| " + " | ".join(head) + " |", "|" + "---|" * len(head)]
    for r in rows:
        cells = [f"{r.tau:.2f}", f"{r.network_mse:.4f}", f"{r.identity_mse:.4f}", f"{r.ratio:.2f}"]
        cells += [f"{a / max(b, 1e-12):.2f}" for a, b in (r.groups[k] for k in names)]
        lines.append("| " + " | ".join(cells) + " |")
    return "\n".join(lines)


def mean_ratio_above(rows: Sequence[DenoisingRow], tau: float = 0.85) -> float:
    """Geometric mean of network / identity over the levels ``>= tau`` (NaN when none)."""
    sel = [r.ratio for r in rows if r.tau >= tau]
    return float(np.exp(np.mean(np.log(sel)))) if sel else float("nan")
