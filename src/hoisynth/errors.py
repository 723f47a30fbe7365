"""Errors that users can act on.

Every error raised for bad input is a :class:`HoisynthError` whose message is one line that
names the problem and the fix. The CLI prints it and exits with status 2, without a traceback.
"""


class HoisynthError(Exception):
    """Base class for user-facing errors (bad input, missing files, wrong checkpoints)."""


class MeshError(HoisynthError):
    """An object mesh is unusable (broken, not watertight, wrong units, too large)."""


class MissingAssetError(HoisynthError):
    """A licensed asset (MANO, GRAB) that the user must provide was not found."""


class SequenceFormatError(HoisynthError):
    """A ``HOISequence`` file or array has the wrong keys, shapes or values."""


class ModelConfigError(HoisynthError):
    """A network or text-encoder name, setting or input does not fit (preset, dims)."""


class GenerativeConfigError(HoisynthError):
    """A generative-process setting (schedule, sampler, steps, guidance, shapes) is invalid."""


class BasisFileError(HoisynthError):
    """A BPS basis file is missing, unreadable or has the wrong arrays."""


class AnnotationError(HoisynthError):
    """Text annotations or text labels are malformed, unknown or inconsistent."""


class CheckpointError(HoisynthError):
    """A training checkpoint is missing, incomplete, corrupt or does not fit the requested model."""


class TrainingConfigError(HoisynthError):
    """A training setting, preset name, override or data source is invalid."""


class ViewerError(HoisynthError):
    """Bad input to the web viewer or HTML export (no sequences, bad port, bad output path)."""


class EvaluationError(HoisynthError):
    """Evaluation inputs do not fit (missing object mesh, mismatched samples, bad settings)."""
