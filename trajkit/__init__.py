"""trajkit: data pipelines and a model zoo for heterogeneous trajectory datasets.

Data flows one way: readers -> stages -> table -> windows -> models -> metrics.
"""

from trajkit.errors import TrajkitError
from trajkit.schema import TrackTable, read_table, write_table

__all__ = ["TrajkitError", "TrackTable", "read_table", "write_table"]
__version__ = "0.1.0"
