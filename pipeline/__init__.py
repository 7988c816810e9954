"""statemerge.pipeline: the staged, cacheable pipeline framework.

Stages declare typed inputs, params and outputs around a pure function
(:func:`stage`); the framework does the I/O, validation, content-addressed
caching, manifests, DAG resolution and parallel execution. This package never
imports stages, trace sources, schemas or algorithms (``make lint`` checks it with import-linter).
"""

from statemerge.pipeline.errors import (
    ConfigError,
    InputError,
    ParamError,
    SchemaError,
    StageFailed,
    StatemergeError,
    StoreError,
    UsageError,
)
from statemerge.pipeline.params import Param
from statemerge.pipeline.schema import TableSchema
from statemerge.pipeline.stage import (
    FILE,
    MCAP,
    REGISTRY,
    Figure,
    Input,
    Item,
    Json,
    Mcap,
    StageDef,
    Table,
    Text,
    stage,
)

__all__ = [
    "stage", "Param", "Input", "Item", "Table", "Mcap", "Figure", "Json", "Text", "MCAP", "FILE", "TableSchema",
    "StageDef", "REGISTRY", "StatemergeError", "UsageError", "ConfigError", "ParamError", "InputError",
    "SchemaError", "StoreError", "StageFailed",
]
