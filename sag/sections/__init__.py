"""Configuration sections: one frozen dataclass per role, read by :mod:`sag.config`."""
