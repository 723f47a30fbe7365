"""Train both stages of a two-stage preset into one model folder.

``hoisynth train --preset default --data DIR --out OUT`` trains the grasping stage into
``OUT/grasp`` and the interaction/manipulation stage into ``OUT/full``, copies the dataset's BPS
basis to ``OUT/bps.npz`` and writes ``OUT/model.json``; :class:`hoisynth.HOIPipeline` loads
the folder (``--checkpoint OUT``). ``export_model`` makes the slim copy that ships in the
package (EMA weights and configs only).
"""

from __future__ import annotations

import json
import shutil
from pathlib import Path

import numpy as np

from hoisynth._io import atomic_write_text
from hoisynth.errors import HoisynthError
from hoisynth.training.config import SINGLE_STAGE_PRESETS, TWO_STAGE_PRESETS


def train_two_stage(
    preset: str,
    data: str | Path,
    out: str | Path,
    overrides: list[str] | tuple[str, ...] = (),
    resume: bool = False,
) -> Path:
    """Train the two stages of ``preset`` on the dataset folder ``data`` into ``out``."""
    from hoisynth.training.trainer import CHECKPOINT_SUBDIR, train_command

    single = preset in SINGLE_STAGE_PRESETS
    if preset not in TWO_STAGE_PRESETS and not single:
        raise HoisynthError(
            f"{preset!r} is not a model preset; use one of "
            f"{sorted([*TWO_STAGE_PRESETS, *SINGLE_STAGE_PRESETS])}"
        )
    if data is None:
        raise HoisynthError("a model preset needs --data DIR (a dataset folder)")
    out = Path(out)
    stage_presets = (SINGLE_STAGE_PRESETS[preset],) if single else TWO_STAGE_PRESETS[preset]
    stages = ("full",) if single else ("grasp", "full")
    for stage, name in zip(stages, stage_presets, strict=True):
        stage_overrides = [o for o in overrides if not o.startswith(("grasp.", "full."))]
        stage_overrides += [o.split(".", 1)[1] for o in overrides if o.startswith(f"{stage}.")]
        stage_overrides.append(f"data.path={data}")
        stage_resume = resume and (out / stage / CHECKPOINT_SUBDIR).is_dir()
        # A resumed stage continues with the config saved in its checkpoint (its own max_steps,
        # lr, schedule), not the preset's: a stage trained with other settings (e.g. a
        # fine-tune of 600 steps) must not be trained on to the preset's length.
        preset_or_saved = None if stage_resume else name
        train_command(None, preset_or_saved, stage_resume, out / stage, stage_overrides)
    from hoisynth.geometry.bps import BPSBasis

    with np.load(Path(data) / "features" / "bps.npz", allow_pickle=False) as z:
        BPSBasis(np.asarray(z["basis"], np.float64), float(z["radius"]), 0).save(out / "bps.npz")
    from hoisynth.data.stats import action_lengths
    from hoisynth.training.checkpoint import resolve_checkpoint

    full_config = json.loads((resolve_checkpoint(out / "full") / "config.json").read_text())
    hand = full_config["train_config"]["data"].get("hand_model") or "openhand"
    meta = {
        "preset": preset,
        "stages": stage_presets,
        "data": str(data),
        "single_stage": single,
        "hand_model": hand,
    }
    try:  # each action's usual duration, the default length of a prompt naming it
        meta["lengths_by_action"] = action_lengths(data)
    except HoisynthError:  # a data source without index.json: the overall medians apply
        pass
    atomic_write_text(out / "model.json", json.dumps(meta, indent=2))
    return out


def write_model_folder(
    dest: str | Path,
    stages: dict[str, Path],
    bps: Path | None = None,
    meta: dict | None = None,
) -> Path:
    """Write a model folder atomically (a temporary folder renamed over ``dest``): per stage
    name the EMA weights + config of its checkpoint folder, the BPS basis and ``model.json``."""
    dest = Path(dest)
    tmp = dest.with_name(dest.name + ".tmp-export")
    shutil.rmtree(tmp, ignore_errors=True)
    for stage, ckpt in stages.items():
        (tmp / stage).mkdir(parents=True)
        for name in ("config.json", "ema.safetensors"):
            shutil.copy2(ckpt / name, tmp / stage / name)
    if bps is not None and bps.is_file():
        shutil.copy2(bps, tmp / "bps.npz")
    if meta is not None:
        atomic_write_text(tmp / "model.json", json.dumps(meta, indent=2))
    if dest.exists():
        shutil.rmtree(dest)
    tmp.rename(dest)
    return dest


def export_model(run: str | Path, dest: str | Path) -> Path:
    """Copy the latest checkpoint of each stage (EMA weights + config only) into ``dest``."""
    from hoisynth.training.checkpoint import resolve_checkpoint

    run = Path(run)
    stages = {
        stage: resolve_checkpoint(run / stage)
        for stage in ("grasp", "full")
        if stage != "grasp" or (run / stage).exists()  # a single-stage model has no grasp
    }
    meta = None
    if (run / "model.json").is_file():
        meta = json.loads((run / "model.json").read_text())
        if "lengths_by_action" not in meta and meta.get("data"):  # runs from before it existed
            from hoisynth.data.stats import action_lengths

            try:
                meta["lengths_by_action"] = action_lengths(meta["data"])
            except HoisynthError:
                pass
    return write_model_folder(dest, stages, run / "bps.npz", meta)
