"""hoisynth: text-driven 3D hand-object interaction motion synthesis.

The package is organised by job:

- ``geometry``    rotations, object meshes, signed distances, BPS encoding
- ``hands``       one hand-model interface with two implementations (MANO, OpenHand)
- ``data``        the ``HOISequence`` format, synthetic data, GRAB, features, datasets
- ``text``        text encoders
- ``models``      denoising backbones
- ``generative``  diffusion and flow-matching processes and samplers
- ``training``    the trainer, checkpoints, presets
- ``pipeline``    two-stage generation (``HOIPipeline``)
- ``eval``        metrics
- ``viz``         offscreen rendering, plots, web viewer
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
