"""Pose metrics of the NOCS / Omni6DPose protocol: exact box IoU, symmetry-aware errors, tables.

Inputs are in metres and radians (poses ``T_cam_obj`` (4, 4), sizes ``(3,)`` bounding-box
extents of the canonical frame); the summaries report percent, degrees and centimetres.

Each object is scored once (ground-truth masks: no detection step), so every threshold
metric is the percentage of objects that pass it. As in the NOCS evaluation code, a
threshold passes inclusively: ``iou >= 0.5``, ``rotation <= 5 deg and translation <= 2 cm``.

Self-contained in numpy/scipy so that evaluation never depends on the estimator's code.
"""

from __future__ import annotations

import itertools
from collections.abc import Mapping, Sequence
from dataclasses import asdict, dataclass

import numpy as np
from scipy.spatial import ConvexHull, QhullError

from perception.symmetry import Symmetry

_IOU_THRESHOLDS = {"iou25": 0.25, "iou50": 0.50, "iou75": 0.75}
_POSE_THRESHOLDS = {  # (degrees, centimetres)
    "5deg2cm": (5.0, 2.0),
    "5deg5cm": (5.0, 5.0),
    "10deg2cm": (10.0, 2.0),
    "10deg5cm": (10.0, 5.0),
}
METRIC_KEYS = (
    *_IOU_THRESHOLDS,
    *_POSE_THRESHOLDS,
    "rot_err_deg",
    "trans_err_cm",
    "size_err_cm",
    "size_err_pct",
)
"""Keys of a summary's metric dicts, in table order."""

_LABELS = {
    "iou25": "IoU25",
    "iou50": "IoU50",
    "iou75": "IoU75",
    "rot_err_deg": "rot. error (deg)",
    "trans_err_cm": "trans. error (cm)",
    "size_err_cm": "size error (cm)",
    "size_err_pct": "size error (%)",
}

_SIGNS = np.array(list(itertools.product((-1.0, 1.0), repeat=3)))  # (8, 3) unit-box corners
_EDGES = np.array(
    [(i, j) for i, j in itertools.combinations(range(8), 2) if np.sum(_SIGNS[i] != _SIGNS[j]) == 1]
)  # (12, 2): corner pairs that differ along one axis


# -- exact box IoU ------------------------------------------------------------------------------
def box_corners(T_cam_obj: np.ndarray, size: np.ndarray) -> np.ndarray:
    """(8, 3) camera-frame corners of the box of extents ``size`` (3,) posed by ``T_cam_obj``."""
    T = np.asarray(T_cam_obj, dtype=np.float64)
    half = 0.5 * np.asarray(size, dtype=np.float64)
    return (_SIGNS * half) @ T[:3, :3].T + T[:3, 3]


def _halfspaces(T: np.ndarray, size: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """The box as ``normals @ x <= offsets``: normals (6, 3), offsets (6,)."""
    R, c = T[:3, :3], T[:3, 3]
    normals = np.concatenate([R.T, -R.T])
    offsets = normals @ c + np.concatenate([size, size]) / 2
    return normals, offsets


def _edge_plane_points(corners: np.ndarray, normals: np.ndarray, offsets: np.ndarray) -> np.ndarray:
    """(K, 3) points where the 12 box edges cross the 6 planes, within the edges' extent."""
    p0 = corners[_EDGES[:, 0]]
    d = corners[_EDGES[:, 1]] - p0
    denom = d @ normals.T  # (12, 6)
    num = offsets[None] - p0 @ normals.T
    with np.errstate(divide="ignore", invalid="ignore"):
        u = num / denom
    ok = (np.abs(denom) > 1e-300) & (u >= 0.0) & (u <= 1.0)
    ei, pi = np.nonzero(ok)
    return p0[ei] + u[ei, pi, None] * d[ei]


def _rigid(T: np.ndarray) -> np.ndarray:
    """(4, 4) float64 copy of ``T`` with its rotation projected onto SO(3) (SVD), so that
    a pose stored in float32 describes an exact box."""
    T = np.array(T, dtype=np.float64)
    U, _, Vt = np.linalg.svd(T[:3, :3])
    if np.linalg.det(U @ Vt) < 0:
        U[:, -1] *= -1
    T[:3, :3] = U @ Vt
    return T


def box_intersection_volume(
    T_a: np.ndarray, size_a: np.ndarray, T_b: np.ndarray, size_b: np.ndarray
) -> float:
    """Exact volume (m^3) of the intersection of two oriented boxes.

    Every vertex of the intersection polytope is a box corner inside the other box or an
    edge of one box crossing a face of the other, so the polytope is the convex hull of
    those candidates. Disjoint, touching (face, edge or corner contact) and otherwise flat
    intersections have zero volume.
    """
    T_a, T_b = _rigid(T_a), _rigid(T_b)
    size_a, size_b = np.asarray(size_a, np.float64), np.asarray(size_b, np.float64)
    for s in (size_a, size_b):
        if s.shape != (3,) or not np.all(np.isfinite(s)) or np.any(s <= 0):
            raise ValueError(f"box extents must be three positive numbers, got {s}")
    ca, cb = box_corners(T_a, size_a), box_corners(T_b, size_b)
    na, oa = _halfspaces(T_a, size_a)
    nb, ob = _halfspaces(T_b, size_b)
    cand = np.concatenate([ca, cb, _edge_plane_points(ca, nb, ob), _edge_plane_points(cb, na, oa)])
    # Candidates lie on faces by construction: the tolerance absorbs round-off only (poses
    # that went through float32 are off by ~1e-7 relative, so 1e-9 would reject them).
    tol = 1e-6 * max(size_a.max(), size_b.max())
    inside = np.all(cand @ na.T <= oa + tol, axis=1) & np.all(cand @ nb.T <= ob + tol, axis=1)
    pts = cand[inside]
    if len(pts) < 4:
        return 0.0
    sv = np.linalg.svd(pts - pts.mean(axis=0), compute_uv=False)
    if sv[2] <= tol * np.sqrt(len(pts)):
        return 0.0
    try:
        return float(ConvexHull(pts).volume)
    except QhullError:
        return 0.0


def box_iou(T_a: np.ndarray, size_a: np.ndarray, T_b: np.ndarray, size_b: np.ndarray) -> float:
    """Exact 3D IoU in [0, 1] of two oriented boxes (poses (4, 4), extents (3,) metres)."""
    inter = box_intersection_volume(T_a, size_a, T_b, size_b)
    union = float(np.prod(size_a)) + float(np.prod(size_b)) - inter
    # Round-off in the hull volume can push identical boxes a hair past 1.
    return min(1.0, inter / union)


def _axis_rotation(axis: np.ndarray, angle: float) -> np.ndarray:
    K = _hat(axis)
    return np.eye(3) + np.sin(angle) * K + (1.0 - np.cos(angle)) * (K @ K)


def _hat(v: np.ndarray) -> np.ndarray:
    x, y, z = v
    return np.array([[0.0, -z, y], [z, 0.0, -x], [-y, x, 0.0]])


def _symmetry_alignments(
    R_true: np.ndarray, R_pred: np.ndarray, symmetry: Symmetry, num_angles: int
) -> np.ndarray:
    """(G, 3, 3) object-frame rotations g: ``R_pred @ g`` are the predictions IoU may use."""
    if symmetry.kind != "axis":
        return symmetry.rotation_matrices()
    axis = np.asarray(symmetry.axis, dtype=np.float64)
    K = _hat(axis)
    bases = [np.eye(3)]
    if symmetry.flip:
        bases.append(_axis_rotation(np.asarray(symmetry.flip_axis, np.float64), np.pi))
    out = []
    for base in bases:
        # The closed-form angle that brings R_pred @ base nearest to R_true makes a perfect
        # prediction score exactly 1, whatever its phase about the axis relative to the grid.
        M = R_true.T @ R_pred @ base
        best = np.arctan2(np.trace(M @ K), -np.trace(M @ K @ K))
        angles = np.append(np.arange(num_angles) * (2 * np.pi / num_angles), best)
        out.extend(base @ _axis_rotation(axis, a) for a in angles)
    return np.stack(out)


def symmetric_box_iou(
    T_true: np.ndarray,
    size_true: np.ndarray,
    T_pred: np.ndarray,
    size_pred: np.ndarray,
    symmetry: Symmetry,
    *,
    num_angles: int = 36,
) -> float:
    """Box IoU after aligning the prediction with the object's symmetry (NOCS protocol).

    A symmetric object's box is not unique: NOCS rotates the predicted box about the
    symmetry axis and keeps the best IoU. Here: kind ``none`` is the plain IoU; ``discrete``
    the max over ``T_pred @ g`` for g in the group; ``axis`` the max over ``num_angles``
    evenly spaced rotations of the prediction about its axis plus the rotation that best
    aligns it with the truth, each also composed with the flip if declared.
    """
    T_true, T_pred = np.asarray(T_true, np.float64), np.asarray(T_pred, np.float64)
    gs = _symmetry_alignments(T_true[:3, :3], T_pred[:3, :3], symmetry, num_angles)
    best = 0.0
    for g in gs:
        T = T_pred.copy()
        T[:3, :3] = T_pred[:3, :3] @ g
        best = max(best, box_iou(T_true, size_true, T, size_pred))
    return best


# -- pose errors --------------------------------------------------------------------------------
def geodesic_angle(R_a: np.ndarray, R_b: np.ndarray) -> float:
    """Angle (rad, in [0, pi]) of ``R_a^T R_b``; atan2 keeps it accurate near 0 and pi."""
    M = np.asarray(R_a, np.float64).T @ np.asarray(R_b, np.float64)
    sin = 0.5 * np.linalg.norm([M[2, 1] - M[1, 2], M[0, 2] - M[2, 0], M[1, 0] - M[0, 1]])
    cos = 0.5 * (np.trace(M) - 1.0)
    return float(np.arctan2(sin, cos))


def rotation_error(R_true: np.ndarray, R_pred: np.ndarray, symmetry: Symmetry) -> float:
    """Symmetry-aware rotation error (rad) between (3, 3) rotations, object -> camera.

    ``axis``: the angle between the true and predicted symmetry axes (with the flip, the
    smaller of it and its supplement); ``discrete``: the minimum geodesic angle over the
    group; ``none``: the geodesic angle.
    """
    R_true, R_pred = np.asarray(R_true, np.float64), np.asarray(R_pred, np.float64)
    if symmetry.kind == "axis":
        axis = np.asarray(symmetry.axis, np.float64)
        u, v = R_true @ axis, R_pred @ axis
        angle = float(np.arctan2(np.linalg.norm(np.cross(u, v)), u @ v))
        return min(angle, np.pi - angle) if symmetry.flip else angle
    return min(geodesic_angle(R_true, R_pred @ g) for g in symmetry.rotation_matrices())


def scoring_symmetry(
    symmetry: Symmetry, *, handle_visible: bool = True, nocs_mug_convention: bool = False
) -> Symmetry:
    """The symmetry an object is scored with.

    Under the NOCS mug convention an object whose only asymmetric feature (a mug's handle)
    is hidden is scored as symmetric about z, without flip; otherwise the category's own.
    """
    if nocs_mug_convention and not handle_visible and symmetry.kind == "none":
        return Symmetry.continuous(flip=False)
    return symmetry


# -- per-object scores and summaries ------------------------------------------------------------
@dataclass(frozen=True)
class ObjectScore:
    """One object's errors, in code units."""

    category: str
    iou: float
    """Symmetry-aligned 3D IoU of the predicted and true boxes, in [0, 1]."""
    rotation_error_rad: float
    """Symmetry-aware rotation error, radians."""
    translation_error_m: float
    """Distance between the predicted and true box centres, metres."""
    size_error_m: float
    """Mean absolute error of the three extents (compared axis by axis), metres."""
    size_error_rel: float
    """Mean of |extent error| / true extent over the three extents (0.1 = 10%)."""

    def to_dict(self) -> dict:
        return asdict(self)


def score_object(
    *,
    category: str,
    T_cam_obj_true: np.ndarray,
    size_true: np.ndarray,
    T_cam_obj_pred: np.ndarray,
    size_pred: np.ndarray,
    symmetry: Symmetry,
    handle_visible: bool = True,
    nocs_mug_convention: bool = False,
    num_angles: int = 36,
) -> ObjectScore:
    """Score one prediction: poses (4, 4) object -> camera, extents (3,) metres.

    ``symmetry`` is the category's; ``handle_visible`` and ``nocs_mug_convention`` may
    relax it (see ``scoring_symmetry``). ``num_angles`` is the IoU's grid about the axis.
    """
    T_true = np.asarray(T_cam_obj_true, np.float64)
    T_pred = np.asarray(T_cam_obj_pred, np.float64)
    s_true, s_pred = np.asarray(size_true, np.float64), np.asarray(size_pred, np.float64)
    sym = scoring_symmetry(
        symmetry, handle_visible=handle_visible, nocs_mug_convention=nocs_mug_convention
    )
    err = np.abs(s_pred - s_true)
    return ObjectScore(
        category=category,
        iou=symmetric_box_iou(T_true, s_true, T_pred, s_pred, sym, num_angles=num_angles),
        rotation_error_rad=rotation_error(T_true[:3, :3], T_pred[:3, :3], sym),
        translation_error_m=float(np.linalg.norm(T_pred[:3, 3] - T_true[:3, 3])),
        size_error_m=float(err.mean()),
        size_error_rel=float((err / s_true).mean()),
    )


def per_object(scores: Sequence[ObjectScore], key: str) -> np.ndarray:
    """(N,) per-object values whose mean is the summary metric ``key`` of METRIC_KEYS: 0 or
    100 for a threshold metric, degrees / centimetres / percent for the mean errors."""
    if key in _IOU_THRESHOLDS:
        return 100.0 * (np.array([s.iou for s in scores]) >= _IOU_THRESHOLDS[key])
    rot_deg = np.degrees([s.rotation_error_rad for s in scores])
    trans_cm = 100.0 * np.array([s.translation_error_m for s in scores])
    if key in _POSE_THRESHOLDS:
        deg, cm = _POSE_THRESHOLDS[key]
        return 100.0 * ((rot_deg <= deg) & (trans_cm <= cm))
    if key == "rot_err_deg":
        return rot_deg
    if key == "trans_err_cm":
        return trans_cm
    if key == "size_err_cm":
        return 100.0 * np.array([s.size_error_m for s in scores])
    if key == "size_err_pct":
        return 100.0 * np.array([s.size_error_rel for s in scores])
    raise ValueError(f"unknown metric {key!r}; known: {METRIC_KEYS}")


def _summarise(scores: Sequence[ObjectScore]) -> dict[str, float]:
    return {k: float(np.mean(per_object(scores, k))) for k in METRIC_KEYS}


def aggregate(scores: Sequence[ObjectScore]) -> dict:
    """JSON-ready summary of per-object scores.

    Returns ``{"num_objects": N, "mean": {metric: value}, "per_category": {name: {metric:
    value, "num_objects": n}}}`` with the metrics of ``METRIC_KEYS`` (percent, degrees,
    centimetres); ``mean`` is the unweighted mean over categories, as in NOCS.
    """
    if not scores:
        raise ValueError("cannot summarise an empty list of scores")
    by_cat: dict[str, list[ObjectScore]] = {}
    for s in scores:
        by_cat.setdefault(s.category, []).append(s)
    per_category = {
        name: {**_summarise(group), "num_objects": len(group)}
        for name, group in sorted(by_cat.items())
    }
    mean = {k: float(np.mean([c[k] for c in per_category.values()])) for k in METRIC_KEYS}
    return {"num_objects": len(scores), "mean": mean, "per_category": per_category}


def markdown_table(
    columns: Mapping[str, Mapping[str, float]],
    *,
    metrics: Sequence[str] = METRIC_KEYS,
    digits: int = 1,
) -> str:
    """A markdown table with one row per metric and one column per entry of ``columns``.

    ``columns`` maps a column title (a method, a category, "mean") to a metric dict such as
    ``aggregate(...)["mean"]``; a metric a column lacks prints as a dash.
    """
    names = list(columns)
    lines = [
        "| metric | " + " | ".join(names) + " |",
        "|---|" + "---:|" * len(names),
    ]
    for key in metrics:
        cells = [f"{columns[n][key]:.{digits}f}" if key in columns[n] else "-" for n in names]
        lines.append(f"| {_LABELS.get(key, key)} | " + " | ".join(cells) + " |")
    return "\n".join(lines) + "\n"


def summary_table(summary: Mapping, *, digits: int = 1) -> str:
    """``markdown_table`` of an ``aggregate`` summary: a column per category, then the mean."""
    columns = {**summary["per_category"], "mean": summary["mean"]}
    return markdown_table(columns, digits=digits)
