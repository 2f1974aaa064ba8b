"""Orchestration: run objects, sharded resumable runs (locally or on Dask), resume rules.

Entry points take a run object (:mod:`radioshear.pipeline.runs`):
``simulate_dataset(SimulationRun(...))``, ``run_shear(ShearRun(...))`` and
``run_bench(BenchRun(...))``.
"""

from .runs import BenchRun, ShearRun, SimulationRun
from .simulate import simulate_dataset, simulate_shard

__all__ = ["SimulationRun", "ShearRun", "BenchRun", "simulate_dataset", "simulate_shard"]
