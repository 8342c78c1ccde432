"""Validation harness for real-time water caustics."""
__version__ = "0.1.0"
