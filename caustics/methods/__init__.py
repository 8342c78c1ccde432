"""Real-time caustics methods, one module each, registered by ``--method`` name."""
from .base import REGISTRY, DEFAULT_MEMORY_BUDGET, GLMethod, MethodParams  # noqa: F401
from . import two_pass  # noqa: F401  (registers "two-pass")
from . import naive_gather, scatter, mesh_warp, two_pass_compute, two_pass_fused  # noqa: F401  (register their names)
from . import two_pass_footprint  # noqa: F401  (registers "two-pass-footprint", "two-pass-footprint-compute")

METHOD_NAMES = tuple(REGISTRY)
