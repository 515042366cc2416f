"""The rehabvr application: CLI, configuration, main loop, windows and operator UI."""
