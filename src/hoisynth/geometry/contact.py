"""One place for what "in contact", "holds" and "the object needs a hand" mean.

Distances are from a hand vertex to the object's surface (metres, the signed distance's absolute
value); speeds are the object's (metres per second). Every module that decides contact takes its
defaults from here: the DiffH2O grasp boundary (:mod:`hoisynth.data.boundary`), the dataset
statistics and active-hand labels (:mod:`hoisynth.data.stats`, :mod:`hoisynth.data.grab`), the
physical and functional metrics (:mod:`hoisynth.eval`), the contact refinement
(:mod:`hoisynth.refine`) and the generation summaries (:mod:`hoisynth.pipeline.summary`).

Two counts and two speeds differ on purpose:

- A hand is *in contact* with :data:`CONTACT_MIN_VERTICES` (7) touching vertices: DiffH2O's grasp
  boundary (the first touch) and the physical metrics. It *holds* the object with
  :data:`HOLD_MIN_VERTICES` (10): the active-hand labels, the summaries and the refinement ask
  for a firmer contact than the first touch.
- The object is *still* below :data:`STILL_SPEED_M_S` (1 cm/s): what the grasp boundary and the
  metrics measure. The refinement pulls a hand onto the object only where it is off the table or
  faster than :data:`NEEDS_HAND_SPEED_M_S` (5 cm/s): it moves hands, so it acts only where the
  object clearly moves; slower drift without a hand is left alone (and still counted by the
  metrics).
"""

from __future__ import annotations

#: A hand vertex within this distance of the object's surface touches it (the contact delta of
#: DiffH2O and FlowHOI, 5 mm).
CONTACT_DISTANCE_M = 0.005

#: Touching vertices that make a hand in contact with the object (DiffH2O's grasp boundary; the
#: physical metrics' "in contact").
CONTACT_MIN_VERTICES = 7

#: Touching vertices that make a hand hold the object (active-hand labels, contact refinement).
HOLD_MIN_VERTICES = 10

#: The object is still when slower than this (m/s): the grasp boundary and the metrics.
STILL_SPEED_M_S = 0.01

#: The contact refinement's "the object needs a hand" speed (m/s); see the module docstring.
NEEDS_HAND_SPEED_M_S = 0.05

#: The object is off the table when its lowest vertex is higher than this above z = 0 (m).
LIFT_M = 0.005
