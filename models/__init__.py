"""Collision models (paper Sec. III-A), their state-space form and the ``nmrf-model/1`` file."""
