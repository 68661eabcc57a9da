"""Predator-2D3D: FCGF-2D3D plus Predator's overlap attention and overlap / matchability scores."""
