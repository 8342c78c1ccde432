"""A caustics method from outside the harness: what a researcher's own package looks like.

``plugin_method.scaled_gather:ScaledGather`` is the ``N x N`` gather with every beam's
light scaled by its option ``gain``; it lives entirely in this package (its module,
its options, its shader in ``shaders/``) and touches nothing in ``caustics``.  The tests
(tests/test_method_plugin.py) render it through the CLI, sweep it and report it.
"""
