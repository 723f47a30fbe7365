"""Success rate (SR) and holding time (HT) of simulated trials, FlowHOI-style.

FlowHOI (supplement E) gives success in two wordings and HT once:

- Eq. S11: a trial succeeds "if the object is lifted above the ground plane by at least 5 cm
  while maintaining contact with the hand";
- Sec. E: "if the object remains within 5 cm of its target position while maintaining finger
  contact throughout the trajectory";
- HT = sum_n s_n tau_n / sum_n s_n, tau_n "the duration during which the object is stably held",
  i.e. averaged over *successful* trials only.

The paper does not say which wording its table uses, what counts as contact, what "stably" means,
or how the trials differ. Our operational definitions (per frame t; reference = the sequence's
object track; all lengths in sequence metres, i.e. divided by the world scale):

- ``lift_t`` = COM z - reference COM z at frame 0 (the COM, not the object origin, which sits on
  the object's bottom: a rolling object would otherwise "lift");
- ``contact_t``: some robot-hand geom touches the object;
- ``held_t`` = contact_t, no object-table contact, and lift_t > 5 mm;
- ``tracked_t`` = |COM_sim - COM_ref| <= ``track`` (5 cm);
- holding window W: frames where the reference COM is more than 1 cm above its start;
- **SR_lift** (Eq. S11): the largest held lift reaches min(5 cm, 0.8 x the reference's largest
  lift), with contact in at least 90 % of W;
- **SR_track** (Sec. E): tracked_t for every t in W, with the same contact rule ("throughout" is
  relaxed to 90 % of W: single-frame contact flicker is not a drop);
- **SR** (strict): both at once;
- **tau** = seconds of W with held_t and tracked_t; **HT_success** = mean tau over strict
  successes (the paper's, biased by the success count: a method with one lucky success can show a
  long HT), **HT_share** = mean over all trials of tau / |W| (not biased by the success count);
- **drop time**: seconds from the start of W to the first frame after a 0.25 s grace period at
  which the object is neither held nor tracked (None when it never is);
- **knocked**: before W starts (the approach), the simulated COM strays more than ``knock``
  (5 cm) from the reference, or the object ever leaves the table (z below -5 cm). After a
  release the object may rest elsewhere; that is not counted.

A sequence without a window (the reference object never lifts) has nan SR and is left out of
means; a sequence whose hands never come near the object fails every trial.
"""

from __future__ import annotations

from dataclasses import asdict, dataclass

import numpy as np

from hoisynth.sim.rollout import TrialRecord

__all__ = ["MetricConfig", "SequenceMetrics", "TrialMetrics", "aggregate", "trial_metrics"]


@dataclass
class MetricConfig:
    """Thresholds in sequence metres (scaled by the world scale internally)."""

    lift: float = 0.05
    track: float = 0.05
    window: float = 0.01
    held_lift: float = 0.005
    contact_share: float = 0.9
    lift_ratio: float = 0.8
    knock: float = 0.05
    grace_s: float = 0.25


@dataclass
class TrialMetrics:
    """One trial. Lengths in sequence metres, times in seconds."""

    success: bool
    success_lift: bool
    success_track: bool
    hold_s: float
    window_s: float
    hold_share: float
    max_held_lift: float
    track_error_mean: float
    track_error_max: float
    contact_share: float
    drop_time_s: float | None
    knocked: bool
    unstable: bool
    friction_scale: float
    mass_scale: float


def trial_metrics(
    rec: TrialRecord, ref_com: np.ndarray, fps: float, scale: float, cfg: MetricConfig
) -> TrialMetrics:
    """Metrics of one trial; ``ref_com`` (T, 3) is the reference COM in the same scaled world."""
    com = rec.com / scale
    ref = ref_com / scale
    lift = com[:, 2] - ref[0, 2]
    ref_lift = ref[:, 2] - ref[0, 2]
    win = ref_lift > cfg.window
    contact = rec.hand_contact.any(axis=1)
    held = contact & ~rec.table_contact & (lift > cfg.held_lift)
    err = np.linalg.norm(com - ref, axis=1)
    tracked = err <= cfg.track
    n_win = int(win.sum())
    before = np.arange(len(com)) < (int(np.argmax(win)) if win.any() else len(com))
    knocked = bool((err[before] > cfg.knock).any() or (com[:, 2] < -0.05).any())
    if n_win == 0:
        nan = float("nan")
        return TrialMetrics(False, False, False, 0.0, 0.0, nan, 0.0, nan, nan, nan, None,
                            knocked, rec.unstable, rec.friction_scale, rec.mass_scale)  # fmt: skip
    share = float(contact[win].mean())
    max_held = float(lift[held].max()) if held.any() else 0.0
    need = min(cfg.lift, cfg.lift_ratio * float(ref_lift.max()))
    ok_contact = share >= cfg.contact_share and not rec.unstable
    s_lift = bool(max_held >= need and ok_contact)
    s_track = bool(tracked[win].all() and ok_contact)
    good = held & tracked & win
    hold = float(good.sum() / fps)
    first = int(np.argmax(win))
    bad = win & ~good
    bad[: first + int(round(cfg.grace_s * fps))] = False
    drop = float((int(np.argmax(bad)) - first) / fps) if bad.any() else None
    return TrialMetrics(
        success=s_lift and s_track,
        success_lift=s_lift,
        success_track=s_track,
        hold_s=hold,
        window_s=n_win / fps,
        hold_share=hold / (n_win / fps),
        max_held_lift=max_held,
        track_error_mean=float(err[win].mean()),
        track_error_max=float(err[win].max()),
        contact_share=share,
        drop_time_s=drop,
        knocked=knocked,
        unstable=rec.unstable,
        friction_scale=rec.friction_scale,
        mass_scale=rec.mass_scale,
    )


@dataclass
class SequenceMetrics:
    """Aggregates over the trials of one sequence (or, via :func:`aggregate`, many)."""

    trials: int
    sr: float
    sr_lift: float
    sr_track: float
    ht_success_s: float
    ht_share: float
    drop_time_s: float
    knocked_rate: float
    unstable_rate: float

    def as_dict(self) -> dict[str, float]:
        return asdict(self)


def aggregate(trials: list[TrialMetrics]) -> SequenceMetrics:
    """SR variants (share of trials), HT over successes (paper) and HT share over all trials.

    Trials without a holding window are left out (nan when none is left). ``ht_success_s`` is 0
    when nothing succeeded (as FlowHOI reports it); ``drop_time_s`` is the mean over trials that
    dropped (nan when none did).
    """
    valid = [t for t in trials if t.window_s > 0]
    if not valid:
        nan = float("nan")
        return SequenceMetrics(len(trials), nan, nan, nan, nan, nan, nan,
                               float(np.mean([t.knocked for t in trials])) if trials else nan,
                               float(np.mean([t.unstable for t in trials])) if trials else nan)  # fmt: skip
    succ = [t.hold_s for t in valid if t.success]
    drops = [t.drop_time_s for t in valid if t.drop_time_s is not None]
    return SequenceMetrics(
        trials=len(valid),
        sr=float(np.mean([t.success for t in valid])),
        sr_lift=float(np.mean([t.success_lift for t in valid])),
        sr_track=float(np.mean([t.success_track for t in valid])),
        ht_success_s=float(np.mean(succ)) if succ else 0.0,
        ht_share=float(np.mean([t.hold_share for t in valid])),
        drop_time_s=float(np.mean(drops)) if drops else float("nan"),
        knocked_rate=float(np.mean([t.knocked for t in valid])),
        unstable_rate=float(np.mean([t.unstable for t in valid])),
    )
