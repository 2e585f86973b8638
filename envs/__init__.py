"""The PyBullet world: object categories, tabletop scene, Panda, camera, data generator.

Kept light on import (no PyBullet at package import time).
"""
