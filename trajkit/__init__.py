"""trajkit: data pipelines and a model zoo for heterogeneous trajectory datasets.

Data flows one way: readers -> stages -> table -> windows -> models -> metrics.
"""

from trajkit.core.errors import TrajkitError
from trajkit.table.schema import TrackTable, read_table, write_table

__all__ = ["TrajkitError", "TrackTable", "read_table", "write_table"]
__version__ = "0.1.0"
