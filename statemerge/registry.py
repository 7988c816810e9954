"""The registry: every stage and trace source of statemerge, one line each.

The framework never imports this module by name; ``pipeline.toml`` points at it
(``[pipeline] registry = ["statemerge.registry"]``), and the CLI imports the
modules listed there. A user project can list its own registry modules too.
A module listed in STAGES must define stages with ``@stage``; importing it
registers them.
"""

STAGES = [
    "statemerge.stages.ingest",
]
