"""The registry: every stage and trace source of statemerge, one line each.

The framework never imports this module by name; ``pipeline.toml`` points at it
(``[pipeline] registry = ["statemerge.registry"]``), and the CLI imports the
modules listed there. A user project can list its own registry modules too.
A module listed in STAGES must define stages with ``@stage``; importing it
registers them. COMMANDS lists extra ``pipeline`` subcommands as "module:click_command"
(the CLI adds them; without a pipeline.toml it reads this module's list).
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
    "statemerge.stages.chapter4_two_state",
    "statemerge.stages.chapter4_gaussian_world",
    "statemerge.stages.chapter4_bw_sga",
    "statemerge.stages.chapter4_gaussian_bw",
    "statemerge.stages.chapter4_report",
    "statemerge.stages.arm_sim",
    "statemerge.stages.features",
    "statemerge.stages.arm_mdp",
    "statemerge.stages.arm_plan",
    "statemerge.stages.arm_joint",
    "statemerge.stages.arm_eval",
    "statemerge.stages.arm_baselines",
    "statemerge.stages.arm_dynamics",
    "statemerge.stages.arm_report",
    "statemerge.stages.nomad_sim", "statemerge.stages.nomad_evaluate", "statemerge.stages.nomad_baselines",
    "statemerge.stages.nomad_table", "statemerge.stages.nomad_aliasing",
    "statemerge.stages.uninformed", "statemerge.stages.percept_as_state", "statemerge.stages.ioalergia",
]

COMMANDS = ["statemerge.datasets.inspect:inspect_command"]
