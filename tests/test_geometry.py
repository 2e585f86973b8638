"""``geometry.rigid``: the one home of the rigid transforms, below every other package."""

from __future__ import annotations

import ast
import os
import re
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from geometry.rigid import apply, invert, make_T, rot_x, rot_y, rot_z

ROOT = Path(__file__).resolve().parent.parent
PROJECT_PACKAGES = ("perception", "grasping", "envs", "flowgrasp")
SKIPPED_DIRS = {"cache", "data", "runs", "test-artifacts", "__pycache__", "node_modules"}


def _random_rotations(rng: np.random.Generator, n: int) -> np.ndarray:
    """(n, 3, 3) proper rotations from the QR of Gaussian matrices (not from rot_x/y/z)."""
    q, r = np.linalg.qr(rng.normal(size=(n, 3, 3)))
    q = q * np.sign(np.diagonal(r, axis1=-2, axis2=-1))[:, None, :]
    q[np.linalg.det(q) < 0, :, 0] *= -1.0
    return q


def _random_transforms(rng: np.random.Generator, n: int) -> np.ndarray:
    """(n, 4, 4) rigid transforms, translations up to a metre."""
    T = np.tile(np.eye(4), (n, 1, 1))
    T[:, :3, :3] = _random_rotations(rng, n)
    T[:, :3, 3] = rng.uniform(-1.0, 1.0, size=(n, 3))
    return T


def test_invert_undoes_a_rigid_transform() -> None:
    rng = np.random.default_rng(0)
    Ts = _random_transforms(rng, 64)
    for T in Ts:
        T_inv = invert(T)
        assert T_inv.shape == (4, 4)
        assert np.allclose(T_inv @ T, np.eye(4), atol=1e-12)
        assert np.allclose(T @ T_inv, np.eye(4), atol=1e-12)
        assert np.allclose(T_inv, np.linalg.inv(T), atol=1e-12)
    # Leading batch dimensions: the same as one at a time, bit for bit.
    batched = invert(Ts.reshape(8, 8, 4, 4))
    assert batched.shape == (8, 8, 4, 4)
    assert np.array_equal(batched.reshape(64, 4, 4), np.stack([invert(T) for T in Ts]))
    assert np.array_equal(batched[..., 3, :], np.broadcast_to([0.0, 0.0, 0.0, 1.0], (8, 8, 4)))


def test_apply_is_homogeneous_multiplication() -> None:
    rng = np.random.default_rng(1)
    T = _random_transforms(rng, 1)[0]
    points = rng.normal(size=(50, 3))
    homogeneous = np.concatenate([points, np.ones((50, 1))], axis=1) @ T.T
    assert np.allclose(apply(T, points), homogeneous[:, :3], atol=1e-12)
    # (..., 3) points keep their leading shape; a round trip through the inverse is identity.
    grid = points[:48].reshape(4, 12, 3)
    assert np.allclose(apply(T, grid), apply(T, grid.reshape(-1, 3)).reshape(4, 12, 3))
    assert np.allclose(apply(invert(T), apply(T, points)), points, atol=1e-12)
    # T_a_c = T_a_b @ T_b_c: applying the product is applying one after the other.
    T_b_c = _random_transforms(rng, 1)[0]
    assert np.allclose(apply(T @ T_b_c, points), apply(T, apply(T_b_c, points)), atol=1e-12)


def test_make_T_lays_out_rotation_and_translation_and_broadcasts() -> None:
    rng = np.random.default_rng(2)
    R = _random_rotations(rng, 5)
    t = rng.normal(size=(5, 3))
    T = make_T(R[0], t[0])
    assert T.shape == (4, 4) and T.dtype == np.float64
    assert np.array_equal(T[:3, :3], R[0]) and np.array_equal(T[:3, 3], t[0])
    assert np.array_equal(T[3], [0.0, 0.0, 0.0, 1.0])
    # Lists and integers in, float64 out.
    T_int = make_T(np.eye(3, dtype=int), [1, 2, 3])
    assert T_int.dtype == np.float64 and np.array_equal(T_int[:3, 3], [1.0, 2.0, 3.0])
    # One rotation with many translations, and a batch of both.
    assert make_T(R[0], t).shape == (5, 4, 4)
    assert np.array_equal(make_T(R[0], t)[:, :3, 3], t)
    batched = make_T(R, t)
    assert batched.shape == (5, 4, 4)
    assert all(np.array_equal(batched[i], make_T(R[i], t[i])) for i in range(5))


@pytest.mark.parametrize(
    ("rot", "axis", "turned_from", "turned_to"),
    [(rot_x, 0, 1, 2), (rot_y, 1, 2, 0), (rot_z, 2, 0, 1)],
)
def test_axis_rotations_are_right_handed(rot, axis, turned_from, turned_to) -> None:
    """A quarter turn takes y to z about x, z to x about y, x to y about z."""
    rng = np.random.default_rng(3)
    e = np.eye(3)
    for angle in rng.uniform(-np.pi, np.pi, size=16):
        R = rot(angle)
        assert R.shape == (3, 3)
        assert np.allclose(R.T @ R, e, atol=1e-12)
        assert np.isclose(np.linalg.det(R), 1.0)
        assert np.allclose(R @ e[axis], e[axis])  # the axis stays put
        assert np.isclose(np.trace(R), 1.0 + 2.0 * np.cos(angle))
        assert np.allclose(rot(angle) @ rot(0.3), rot(angle + 0.3), atol=1e-12)
    assert np.allclose(rot(np.pi / 2) @ e[turned_from], e[turned_to], atol=1e-12)
    assert np.allclose(rot(-np.pi / 2) @ e[turned_to], e[turned_from], atol=1e-12)
    assert np.allclose(rot(0.7).T, rot(-0.7), atol=1e-12)


def _project_python_files() -> list[Path]:
    files = []
    for folder, dirs, names in os.walk(ROOT):
        dirs[:] = [d for d in dirs if not d.startswith(".") and d not in SKIPPED_DIRS]
        files.extend(Path(folder) / name for name in names if name.endswith(".py"))
    return files


def test_rigid_transforms_are_defined_once() -> None:
    home = ROOT / "geometry" / "rigid.py"
    files = _project_python_files()
    assert home in files and len(files) > 50  # the walk found the project's sources
    pattern = re.compile(r"^\s*def (make_T|invert|rot_x|rot_y|rot_z)\(", re.MULTILINE)
    elsewhere = {
        f"{path.relative_to(ROOT)}: def {name}"
        for path in files
        if path != home
        for name in pattern.findall(path.read_text(encoding="utf-8"))
    }
    assert not elsewhere, f"rigid transforms belong in geometry/rigid.py: {sorted(elsewhere)}"


def test_geometry_imports_no_project_package() -> None:
    for path in (ROOT / "geometry").glob("*.py"):
        for node in ast.walk(ast.parse(path.read_text(encoding="utf-8"))):
            if isinstance(node, ast.Import):
                modules = [alias.name for alias in node.names]
            elif isinstance(node, ast.ImportFrom) and node.level == 0:
                modules = [node.module]
            else:
                continue
            for module in modules:
                assert module.split(".")[0] in {"__future__", "numpy"}, f"{path.name}: {module}"
    code = (
        "import sys, geometry, geometry.rigid; "
        f"loaded = sorted({{m.split('.')[0] for m in sys.modules}} & {set(PROJECT_PACKAGES)!r}); "
        "assert not loaded, loaded"
    )
    run = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, cwd=ROOT)
    assert run.returncode == 0, run.stderr


def test_rotations_batch_over_angles_as_one_at_a_time():
    from geometry.rigid import rot_x, rot_y, rot_z

    angles = np.random.default_rng(0).uniform(-np.pi, np.pi, (4, 3))
    for rot in (rot_x, rot_y, rot_z):
        batch = rot(angles)
        assert batch.shape == (4, 3, 3, 3) and rot(0.3).shape == (3, 3)
        for idx in np.ndindex(4, 3):
            np.testing.assert_array_equal(batch[idx], rot(float(angles[idx])))
        R = rot(angles)
        np.testing.assert_allclose(
            R @ np.swapaxes(R, -1, -2), np.broadcast_to(np.eye(3), R.shape), atol=1e-12
        )
        np.testing.assert_allclose(np.linalg.det(R), 1.0)
