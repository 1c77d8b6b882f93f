"""Orchestration of the functional grasping pipeline: config, stage graph, cache, store."""
