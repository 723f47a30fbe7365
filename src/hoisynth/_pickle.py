"""Reading pickles without executing code: the one restricted unpickler of hoisynth.

Third-party files that hoisynth reads but does not control hold pickles: object arrays inside
GRAB's ``.npz`` files and the official MANO ``.pkl`` files. ``pickle.load`` would run whatever
callables such a file names, so :class:`ArrayUnpickler` resolves only the globals that rebuild
numpy arrays and scalars, and refuses every other one with :class:`pickle.UnpicklingError`.
Readers that need a few more (MANO's chumpy and scipy.sparse values) subclass it and widen
:meth:`ArrayUnpickler.find_class`, never the shared table.
"""

from __future__ import annotations

import pickle
from typing import Any

import numpy as np

try:  # numpy >= 2
    from numpy._core import multiarray as _np_multiarray
    from numpy._core import numeric as _np_numeric
except ImportError:  # pragma: no cover - numpy 1.x
    from numpy.core import multiarray as _np_multiarray  # type: ignore[no-redef]
    from numpy.core import numeric as _np_numeric  # type: ignore[no-redef]


def _array_globals() -> dict[tuple[str, str], Any]:
    allowed: dict[tuple[str, str], Any] = {("numpy", "ndarray"): np.ndarray}
    allowed[("numpy", "dtype")] = np.dtype
    # Pickles name the module numpy had when they were written: numpy.core (1.x), numpy._core (2.x).
    for mod in ("numpy.core.multiarray", "numpy._core.multiarray"):
        allowed[(mod, "_reconstruct")] = _np_multiarray._reconstruct
        allowed[(mod, "scalar")] = _np_multiarray.scalar
    frombuffer = getattr(_np_numeric, "_frombuffer", None)
    if frombuffer is not None:  # protocol-5 pickles of numeric arrays (refuses object dtype)
        for mod in ("numpy.core.numeric", "numpy._core.numeric"):
            allowed[(mod, "_frombuffer")] = frombuffer
    return allowed


#: (module, name) -> object: the globals that rebuild numpy arrays and scalars.
ARRAY_GLOBALS: dict[tuple[str, str], Any] = _array_globals()


class ArrayUnpickler(pickle.Unpickler):
    """Rebuilds numpy arrays, numpy scalars and plain containers; refuses every other global."""

    #: The globals this unpickler resolves (subclasses pass a wider copy).
    allowed: dict[tuple[str, str], Any] = ARRAY_GLOBALS

    def find_class(self, module: str, name: str) -> Any:
        found = self.allowed.get((module, name))
        if found is None:
            raise pickle.UnpicklingError(f"refusing to load global {module}.{name}")
        return found
