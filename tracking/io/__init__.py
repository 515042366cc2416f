"""Recording and exchange formats: XDF, TRC, C3D, CSV."""
