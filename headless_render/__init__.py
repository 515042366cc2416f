"""Offscreen EGL rendering of scenes and recorded sessions, and image comparison."""
