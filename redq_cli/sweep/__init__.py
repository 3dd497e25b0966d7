"""Experiment grids: parsing, planning, backends (local, Ray), live view."""
