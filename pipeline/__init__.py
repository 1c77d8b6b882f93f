"""Orchestration of the functional grasping pipeline: config, stage graph, cache, store."""

import logging

# PyOpenGL logs at INFO that its optional C accelerator is missing. With MUJOCO_GL=egl in the
# environment (usual on headless machines) MuJoCo imports it with the stages, before any module of
# ours renders, and under Hydra's logging that line would open every run's output.
logging.getLogger("OpenGL.acceleratesupport").setLevel(logging.WARNING)
