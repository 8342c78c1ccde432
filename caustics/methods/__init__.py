"""Real-time caustics methods, one module each, and the interface a method of one's own implements.

``caustics/methods/README.md`` walks through a minimal method; :mod:`.base` is the
interface (:class:`GLMethod`, :func:`resolve_method`), :mod:`.options` its typed
options and the defaults every render shares.
"""
from .base import (ENTRY_POINT_GROUP, REGISTRY, GLMethod, MethodParams, method_names, register,  # noqa: F401
                   resolve_method, shader_source)
from .options import DEFAULTS, MethodOptions, NoOptions, Range, RenderOptions  # noqa: F401
from . import two_pass  # noqa: F401  (registers "two-pass")
from . import naive_gather, scatter, mesh_warp, two_pass_compute, two_pass_fused  # noqa: F401  (register their names)
from . import two_pass_footprint  # noqa: F401  (registers "two-pass-footprint", "two-pass-footprint-compute", "two-pass-footprint-fused")

METHOD_NAMES = tuple(REGISTRY)   # this package's methods (installed packages' too: method_names())
