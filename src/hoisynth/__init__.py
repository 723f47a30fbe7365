"""hoisynth: text-driven 3D hand-object interaction motion synthesis.

The package is organised by job, in layers (lowest first; a module imports only its own layer
and the ones below, which ``tests/test_layers.py`` checks; README.md's "Layout" has each folder):

- base            ``errors``, ``_io``, ``_pickle``, ``_version``, ``threads``
- ``geometry``, ``hands``   rotations, meshes, signed distances, BPS, contact thresholds; the
  hand-model interface with two implementations (MANO, OpenHand)
- ``data``        the ``HOISequence`` format, synthetic data, GRAB, features, datasets, captions
- ``text``, ``models``      text encoders and the prompt parser; denoising backbones
- ``generative``  diffusion and flow-matching processes and samplers
- ``training``    the trainer, checkpoints, presets
- ``pipeline``, ``refine``, ``refine_track``   two-stage generation (``HOIPipeline``) and its
  post-processing
- ``eval``, ``viz``         metrics and the benchmark; rendering, plots, web viewer
- ``sim``, ``reconstruct``, ``scene``   robot physics, reconstruction from tracked hands, scenes
- ``cli``         the ``hoisynth`` command, a thin layer over the library
"""

from typing import Any

from hoisynth._version import __version__

__all__ = ["HOIPipeline", "HOISequence", "__version__"]


def __getattr__(name: str) -> Any:
    # Imported lazily so that `import hoisynth` (and `hoisynth --help`) stays fast.
    if name == "HOIPipeline":
        from hoisynth.pipeline import HOIPipeline

        return HOIPipeline
    if name == "HOISequence":
        from hoisynth.data.sequence import HOISequence

        return HOISequence
    raise AttributeError(f"module 'hoisynth' has no attribute {name!r}")
