"""The run folder: metrics.json, trajectory.npz, plots, events and the video replay."""
