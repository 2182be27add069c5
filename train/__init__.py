"""Training entry points (detector, SB3 viewpoint policy) and their YAML configs in ``configs/``."""
