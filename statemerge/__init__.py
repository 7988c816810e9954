"""statemerge: probabilistic models of robots learned from execution traces by state aggregation.

The importable code lives under this one namespace (``statemerge.pipeline``,
``statemerge.stages``, ``statemerge.datasets``, ``statemerge.schemas``,
``statemerge.algorithms``), mapped onto the repository's top-level folders
``pipeline/``, ``stages/``, ``datasets/``, ``schemas/`` and ``algorithms/``.
"""

__version__ = "0.1.0"
