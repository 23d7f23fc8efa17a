"""asefilm.analysis: MDAnalysis analysis classes on saved H5MD trajectories."""
