"""Cable-driven robot: protocol, link (client), simulator and effector model."""
