"""Orchestration: sharded, resumable simulation runs, locally or on Dask."""

from .simulate import simulate_dataset, simulate_shard

__all__ = ["simulate_dataset", "simulate_shard"]
