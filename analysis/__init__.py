"""asefilm.analysis: MDAnalysis analysis classes on saved H5MD trajectories.

``open_trajectory(path)`` opens an asefilm H5MD file as an MDAnalysis Universe;
the analysis classes take that Universe (or an AtomGroup of it)::

    from asefilm.analysis import open_trajectory, StressState, NematicOrder
    u = open_trajectory("run.h5")
    stress = StressState(u).run()
    order = NematicOrder(u).run(backend="multiprocessing", n_workers=2)

Conventions: stress positive in tension; p = -tr(sigma)/3; tau = sigma + p I;
tau_eq = sqrt(2 tau:tau/3) (paper), von Mises = 1.5 tau_eq; principal stresses
sigma1 >= sigma2 >= sigma3; units um, s, Pa.
"""
import importlib

_LAZY = {
    "open_trajectory": "asefilm.analysis.trajectory",
    "CylindricalBins": "asefilm.analysis.base",
    "StressState": "asefilm.analysis.stress",
    "NematicOrder": "asefilm.analysis.nematic",
    "BipolarOrder": "asefilm.analysis.bipolar",
    "BoundaryLayer": "asefilm.analysis.bipolar",
    "Density": "asefilm.analysis.density",
    "RotationSpeed": "asefilm.analysis.density",
    "Kymograph": "asefilm.analysis.kymograph",
    "Morphology": "asefilm.analysis.morphology",
    "lagged_correlation": "asefilm.analysis.correlation",
    "LaggedCorrelation": "asefilm.analysis.correlation",
    "write_synthetic": "asefilm.analysis.synthetic",
    "universe_from_frames": "asefilm.analysis.synthetic",
}


def __getattr__(name):
    if name in _LAZY:
        return getattr(importlib.import_module(_LAZY[name]), name)
    raise AttributeError(f"module 'asefilm.analysis' has no attribute {name!r}")


__all__ = list(_LAZY)
