"""The registry: every stage and trace source of statemerge, one line each.

The framework never imports this module by name; ``pipeline.toml`` points at it
(``[pipeline] registry = ["statemerge.registry"]``), and the CLI imports the
modules listed there. A user project can list its own registry modules too.
A module listed in STAGES must define stages with ``@stage``; importing it
registers them.
"""

STAGES = [
    "statemerge.stages.benchmark_world",
    "statemerge.stages.evaluate_planners",
    "statemerge.stages.benchmark_baselines",
    "statemerge.stages.benchmark_tables",
    "statemerge.stages.ingest",
    "statemerge.stages.wallfollow_sim",
    "statemerge.stages.period_search",
    "statemerge.stages.ring_hmm",
    "statemerge.stages.localize",
    "statemerge.stages.perimeter_report",
    "statemerge.stages.smtc", "statemerge.stages.bfmm", "statemerge.stages.estimate", "statemerge.stages.oracle",
    "statemerge.stages.baum_welch", "statemerge.stages.sga",
    "statemerge.stages.quantize",
    "statemerge.stages.uninformed", "statemerge.stages.percept_as_state", "statemerge.stages.ioalergia",
]
