"""Synthetic ZOD Frames trees with exact truth: world, rendering, LiDAR, annotations and file writing.

The public entry points live in :mod:`zod_sam_dataset.sources.synthetic_zod`.
"""
