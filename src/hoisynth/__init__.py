"""hoisynth: text-driven 3D hand-object interaction motion synthesis.

The package is organised by job:

- ``geometry``  rotations, object meshes, signed distances, BPS encoding
- ``hands``     one hand-model interface with two implementations (MANO, OpenHand)
- ``data``      the ``HOISequence`` format, datasets and features
- ``viz``       offscreen rendering and plots
- ``cli``       the ``hoisynth`` command, a thin layer over the library
"""

__version__ = "0.1.0"

__all__ = ["__version__"]
