"""Condition monitoring: the extended Kalman filter (`filter`), the files of `jaxacc monitor`
(`files`) and virtual-rig scenarios to test it on (`scenarios`). docs/monitor.md."""

from .files import run_files as run_files
from .files import run_stream as run_stream
from .filter import FilterDivergence as FilterDivergence
from .filter import Monitor as Monitor
from .filter import Tuning as Tuning
