"""Sensor sources: live LSL inlets with clock correction, and the session recorder."""
