"""MuJoCo scenes of the UR5e tasks, the ink model, the simulated follower and demonstrations.

Offscreen rendering needs `MUJOCO_GL=egl` on a machine without a display; MuJoCo picks its GL
backend at its first import, so the entry points set it (`hasten`, tools/cli/main.py; tests/conftest.py),
never an import of this package.
"""
