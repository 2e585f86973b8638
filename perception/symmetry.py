"""Object symmetry specs: the data type shared by the simulation, the estimator and the planner.

A category declares one of three kinds of symmetry of its canonical frame:

- ``none``: only the identity maps the object onto itself (a mug with a visible handle).
- ``discrete``: a finite group of rotations (a box with three distinct extents: identity and
  180 deg about x, y and z).
- ``axis``: continuous rotation about a unit axis of the object frame (z for every category
  here), optionally with a 180 deg flip about a perpendicular axis (a can is symmetric under
  the flip; a bottle or a bowl is not).

The maths that uses these specs (OT pairing, symmetric errors, canonical representatives)
lives in ``perception.symmetry_ops``; this module only holds the spec, so that it can be
imported from anywhere without pulling in torch.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Literal

import numpy as np

SymmetryKind = Literal["none", "discrete", "axis"]


def _rot_about(axis: str, angle: float) -> np.ndarray:
    c, s = np.cos(angle), np.sin(angle)
    if axis == "x":
        return np.array([[1, 0, 0], [0, c, -s], [0, s, c]])
    if axis == "y":
        return np.array([[c, 0, s], [0, 1, 0], [-s, 0, c]])
    if axis == "z":
        return np.array([[c, -s, 0], [s, c, 0], [0, 0, 1]])
    raise ValueError(f"unknown axis {axis!r}; expected 'x', 'y' or 'z'")


@dataclass(frozen=True)
class Symmetry:
    """The symmetry of a category's canonical object frame.

    An object pose ``T_cam_obj`` is equivalent to ``T_cam_obj @ [g, 0; 0, 1]`` for every
    ``g`` in the group: the object looks the same, so the estimator cannot (and must not
    try to) tell them apart.
    """

    kind: SymmetryKind = "none"
    """'none', 'discrete' or 'axis'."""
    axis: tuple[float, float, float] = (0.0, 0.0, 1.0)
    """Unit axis of the continuous symmetry, object frame (kind 'axis' only)."""
    flip: bool = False
    """Kind 'axis': also symmetric under 180 deg about an axis perpendicular to ``axis``."""
    flip_axis: tuple[float, float, float] = (1.0, 0.0, 0.0)
    """Kind 'axis' with ``flip``: the perpendicular axis of the 180 deg flip."""
    rotations: tuple[tuple[tuple[float, ...], ...], ...] = field(default_factory=tuple)
    """Kind 'discrete': the group's rotation matrices (3x3 nested tuples), identity included."""

    def __post_init__(self) -> None:
        if self.kind not in ("none", "discrete", "axis"):
            raise ValueError(f"unknown symmetry kind {self.kind!r}")
        if self.kind == "discrete":
            mats = self.rotation_matrices()
            if mats.shape[1:] != (3, 3) or len(mats) < 1:
                raise ValueError("a discrete symmetry needs a list of 3x3 rotation matrices")
            if not np.allclose(mats[0], np.eye(3), atol=1e-9):
                raise ValueError("the first rotation of a discrete symmetry must be the identity")
            orth = np.einsum("gji,gjk->gik", mats, mats)
            if not np.allclose(orth, np.eye(3), atol=1e-6) or not np.allclose(
                np.linalg.det(mats), 1.0, atol=1e-6
            ):
                raise ValueError("every matrix of a discrete symmetry must be a rotation")
        if self.kind == "axis":
            a = np.asarray(self.axis, dtype=float)
            if abs(np.linalg.norm(a) - 1.0) > 1e-6:
                raise ValueError(f"symmetry axis must be a unit vector, got {self.axis}")
            if self.flip and abs(float(a @ np.asarray(self.flip_axis, dtype=float))) > 1e-6:
                raise ValueError("flip_axis must be perpendicular to axis")

    # -- constructors -----------------------------------------------------------------------
    @staticmethod
    def none() -> Symmetry:
        return Symmetry(kind="none")

    @staticmethod
    def continuous(axis: tuple[float, float, float] = (0.0, 0.0, 1.0), *, flip: bool) -> Symmetry:
        return Symmetry(kind="axis", axis=tuple(float(v) for v in axis), flip=flip)

    @staticmethod
    def discrete(rotations: np.ndarray | list) -> Symmetry:
        mats = np.asarray(rotations, dtype=float)
        return Symmetry(
            kind="discrete", rotations=tuple(tuple(map(tuple, m.tolist())) for m in mats)
        )

    @staticmethod
    def box() -> Symmetry:
        """The 4-element group of a box with three distinct extents."""
        return Symmetry.discrete(
            [np.eye(3), _rot_about("x", np.pi), _rot_about("y", np.pi), _rot_about("z", np.pi)]
        )

    @staticmethod
    def dihedral(axis: str, order: int) -> Symmetry:
        """The 2 * ``order`` rotations of a prism whose cross-section about object axis
        ``axis`` ('x', 'y' or 'z') has ``order``-fold symmetry and two alike ends: turns of
        2 pi k / order about it, each also flipped 180 deg about a perpendicular axis (a box
        whose two short sides tie: ``dihedral('x', 4)``, 8 elements)."""
        if axis not in ("x", "y", "z"):
            raise ValueError(f"dihedral axis must be 'x', 'y' or 'z', got {axis!r}")
        if not (isinstance(order, int) and order >= 2):
            raise ValueError(f"dihedral order must be an integer >= 2, got {order!r}")
        perpendicular = "y" if axis != "y" else "z"
        flip = _rot_about(perpendicular, np.pi)
        turns = [_rot_about(axis, 2 * np.pi * k / order) for k in range(order)]
        return Symmetry.discrete(turns + [t @ flip for t in turns])

    @staticmethod
    def cyclic(axis: str, order: int) -> Symmetry:
        """The ``order`` turns of 2 pi k / order about object axis ``axis`` ('x', 'y' or
        'z'), without a flip (a gable-top carton: ``cyclic('x', 2)``)."""
        if axis not in ("x", "y", "z"):
            raise ValueError(f"cyclic axis must be 'x', 'y' or 'z', got {axis!r}")
        if not (isinstance(order, int) and order >= 2):
            raise ValueError(f"cyclic order must be an integer >= 2, got {order!r}")
        return Symmetry.discrete([_rot_about(axis, 2 * np.pi * k / order) for k in range(order)])

    @staticmethod
    def octahedral() -> Symmetry:
        """The 24 rotations of a cube: the signed permutation matrices of determinant +1."""
        mats = [np.eye(3)]
        for perm in ((0, 1, 2), (0, 2, 1), (1, 0, 2), (1, 2, 0), (2, 0, 1), (2, 1, 0)):
            for signs in np.ndindex(2, 2, 2):
                m = np.zeros((3, 3))
                for row, (col, sign) in enumerate(zip(perm, signs)):
                    m[row, col] = -1.0 if sign else 1.0
                if np.linalg.det(m) > 0 and not np.allclose(m, np.eye(3)):
                    mats.append(m)
        return Symmetry.discrete(mats)

    @property
    def order(self) -> float:
        """Number of group elements (inf for a continuous symmetry)."""
        return np.inf if self.kind == "axis" else len(self.rotation_matrices())

    # -- views ------------------------------------------------------------------------------
    def rotation_matrices(self) -> np.ndarray:
        """Kind 'discrete': (G, 3, 3) group elements; 'none': the identity, (1, 3, 3)."""
        if self.kind == "discrete":
            return np.asarray(self.rotations, dtype=float).reshape(-1, 3, 3)
        if self.kind == "none":
            return np.eye(3)[None]
        raise ValueError("a continuous symmetry has no finite list of rotations")

    def sample(self, num: int, rng: np.random.Generator) -> np.ndarray:
        """(num, 3, 3) random group elements (uniform over the group)."""
        if self.kind == "axis":
            angles = rng.uniform(0.0, 2 * np.pi, size=num)
            mats = np.stack([_axis_angle(np.asarray(self.axis), a) for a in angles])
            if self.flip:
                flip = _axis_angle(np.asarray(self.flip_axis), np.pi)
                flipped = rng.random(num) < 0.5
                mats[flipped] = mats[flipped] @ flip
            return mats
        group = self.rotation_matrices()
        return group[rng.integers(0, len(group), size=num)]

    @property
    def is_symmetric(self) -> bool:
        return self.kind != "none"

    def to_dict(self) -> dict:
        out: dict = {"kind": self.kind}
        if self.kind == "axis":
            out.update(axis=list(self.axis), flip=self.flip, flip_axis=list(self.flip_axis))
        if self.kind == "discrete":
            out["rotations"] = self.rotation_matrices().tolist()
        return out

    @staticmethod
    def from_dict(d: dict) -> Symmetry:
        kind = d.get("kind")
        if kind == "none":
            return Symmetry.none()
        if kind == "axis":
            return Symmetry(
                kind="axis",
                axis=tuple(d.get("axis", (0.0, 0.0, 1.0))),
                flip=bool(d.get("flip", False)),
                flip_axis=tuple(d.get("flip_axis", (1.0, 0.0, 0.0))),
            )
        if kind == "discrete":
            return Symmetry.discrete(d["rotations"])
        raise ValueError(f"cannot read a symmetry spec from {d!r}")


TIE_TOLERANCE = 0.07
"""Two box extents whose log ratio is under this (about 7%) tie: the estimated size then
decides the larger group (``symmetry_from_size``). Generated boxes meant to be distinct
differ by at least 1 cm (over 15% at the sizes where it matters), and the estimated sizes
err by a few percent."""


def symmetry_from_size(
    symmetry: Symmetry, size: np.ndarray, tolerance: float = TIE_TOLERANCE
) -> Symmetry:
    """The group of an object of a box-like category given its (estimated) extents.

    A category with the 4-element box group (``Symmetry.box``) has objects whose sides tie:
    the two short ones (a square-section carton: ``dihedral('x', 4)``), the two long ones (a
    square tile: ``dihedral('z', 4)``) or all three (a cube: ``octahedral``). Any other
    symmetry is returned unchanged. ``size``: (3,) extents x >= y >= z of the canonical
    frame, metres. An estimate's may not be sorted (a cube's three sides come in any
    order): three within the tolerance of each other still tie; otherwise an unsorted one
    reads no tie.
    """
    if symmetry != Symmetry.box():
        return symmetry
    x, y, z = (float(v) for v in np.asarray(size, dtype=float).reshape(3))
    if min(x, y, z) <= 0:
        return symmetry
    if np.log(max(x, y, z) / min(x, y, z)) < tolerance:
        return Symmetry.octahedral()  # all three tie, in whatever order they came
    if not (x >= y >= z):
        return symmetry
    short, long = np.log(y / z) < tolerance, np.log(x / y) < tolerance
    if short:
        return Symmetry.dihedral("x", 4)
    if long:
        return Symmetry.dihedral("z", 4)
    return symmetry


def _axis_angle(axis: np.ndarray, angle: float) -> np.ndarray:
    """Rodrigues' formula: (3, 3) rotation by ``angle`` rad about the unit ``axis``."""
    x, y, z = axis / np.linalg.norm(axis)
    K = np.array([[0, -z, y], [z, 0, -x], [-y, x, 0]])
    return np.eye(3) + np.sin(angle) * K + (1 - np.cos(angle)) * (K @ K)
