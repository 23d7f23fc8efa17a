"""asefilm.analysis: MDAnalysis analysis classes on saved H5MD trajectories.

``open_trajectory(path)`` opens an asefilm H5MD file as an MDAnalysis Universe.
"""
import importlib

_LAZY = {
    "open_trajectory": "asefilm.analysis.trajectory",
}


def __getattr__(name):
    if name in _LAZY:
        return getattr(importlib.import_module(_LAZY[name]), name)
    raise AttributeError(f"module 'asefilm.analysis' has no attribute {name!r}")


__all__ = list(_LAZY)
