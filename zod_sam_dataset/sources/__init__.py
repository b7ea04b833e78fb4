"""Readers of raw recordings (ZOD through its devkit, Iseauto) and synthetic tree writers."""
