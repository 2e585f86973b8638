"""Grasp planning: canonical templates through a pose distribution, scored and checked by IK.

Never imports PyBullet: execution lives with the simulation in ``envs``.
"""
