"""Multi-sensor skeleton fusion: real-time and offline particle filters (thesis §2.3)."""
