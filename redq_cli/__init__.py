"""redq-cli: REDQ, SAC and DroQ for Gymnasium Box2D tasks, with exact resume and paper-ready outputs."""

__version__ = "0.1.0"
