"""Skeleton model, sensor sources, fusion, headset orientation and analysis.

Pure numpy/scipy: nothing in this package opens a window or calls OpenGL.
"""
