"""Reconstruction: hand-object sequences from tracked hands (``hoisynth data reconstruct``).

Steps (FlowHOI Sec. IV-B / Supp. C, on hoisynth's hand models and SDF):

1. :mod:`.tracks` reads a track file (keypoints per side with confidences, in any layout of
   :mod:`.layouts`, the object's poses or only its initial pose, fps, text);
2. :mod:`.fit` fits the hand model to the keypoints over time;
3. :mod:`.transitions` finds grasp and release (wrist-speed minima with a proximity gate);
4. :mod:`.align` aligns object and hand at the grasp (offset, then a 24-D PCA correction);
5. :mod:`.carry` moves the object with the holding hand when only its initial pose is known;
6. :mod:`.pipeline` runs them, filters the result and builds the ``HOISequence``;
   :mod:`.folder` does a whole folder with a report; :mod:`.bench` measures against ground truth.
"""
