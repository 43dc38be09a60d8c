"""Helpers shared by the nodes: image <-> numpy, SE(3), pinhole camera, diagnostics, parameters."""
