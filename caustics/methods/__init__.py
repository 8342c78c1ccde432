"""Real-time caustics methods, one module each, registered by ``--method`` name."""
from .base import REGISTRY, DEFAULT_MEMORY_BUDGET, GLMethod, MethodParams  # noqa: F401
from . import two_pass  # noqa: F401  (registers "two-pass")

METHOD_NAMES = tuple(REGISTRY)
