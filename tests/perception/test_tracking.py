"""Tracking: the warm start's maths, the solver from a partial time, and the estimator's
``track_batch`` (follows a moved object, notices a lost one, refuses bad input)."""

from __future__ import annotations

import dataclasses
import math
from pathlib import Path

import numpy as np
import pytest
import torch

from perception.estimator import PoseEstimator, Track
from perception.evaluation.metrics import rotation_error
from perception.methods.flow import warm_start, warm_start_log_density
from perception.methods.likelihood import LOG_HAAR
from perception.methods.solver import solve
from perception.so3 import Exp, geodesic_distance, random_rotation
from perception.tracking import TrackConfig, inlier_share

CATEGORIES = ("can", "box", "mug")
SHIPPED = Path(__file__).resolve().parents[2] / "perception" / "assets" / "default.safetensors"


@pytest.mark.parametrize("start", [0.3, 0.7])
def test_warm_start_density_is_a_density_of_its_draws(start):
    g = torch.Generator().manual_seed(0)
    R_prev = random_rotation((1, 2), generator=g, dtype=torch.float64)
    t_prev = torch.tensor([[[0.1, 0.0, -0.2], [0.3, 0.2, 0.0]]], dtype=torch.float64)
    # Rotation part: its ratio to Haar averages to 1 over Haar draws (it integrates to 1).
    R = random_rotation((1, 200_000), generator=g, dtype=torch.float64)
    t = torch.zeros((1, 200_000, 3), dtype=torch.float64)
    one = warm_start_log_density(R, t, R_prev[:, :1], t_prev[:, :1], start=start, sigma=1.0)
    spread = 1.0 - start
    log_t = -0.5 * (start * t_prev[0, 0]).square().sum() / spread**2 - 1.5 * math.log(
        2 * math.pi * spread**2
    )
    ratio = torch.exp(one - log_t - LOG_HAAR)
    assert float(ratio.mean()) == pytest.approx(1.0, abs=0.02)
    # The draws stay within (1 - start) pi of the pose they were pulled to, and their
    # density is finite there (zero beyond it).
    R_s, t_s, log_q = warm_start(
        R_prev, t_prev, num_candidates=500, start=start, sigma=1.0, generator=g
    )
    nearest = geodesic_distance(R_prev[:, None], R_s[:, :, None]).min(dim=-1).values
    assert float(nearest.max()) <= (1.0 - start) * math.pi + 1e-6
    assert torch.isfinite(log_q).all()
    far = R_prev[:, :1] @ Exp(torch.tensor([0.0, 0.0, 0.99 * math.pi], dtype=torch.float64))
    outside = warm_start_log_density(
        far, t_prev[:, :1], R_prev[:, :1], t_prev[:, :1], start=start, sigma=1.0
    )
    assert outside.item() == -math.inf


def test_solver_from_a_partial_time_takes_the_remaining_path():
    # A constant body-frame field v from s = 0.6 to 1 turns R by Exp(0.4 v) exactly.
    R0 = random_rotation((4,), generator=torch.Generator().manual_seed(1), dtype=torch.float64)
    v = torch.tensor([0.3, -0.2, 0.5], dtype=torch.float64)

    def field(R, t, s):
        assert s >= 0.6
        return v.expand(*R.shape[:-2], 3), torch.ones_like(t)

    out = solve(field, R0, torch.zeros(4, 3, dtype=torch.float64), steps=3, start=0.6)
    torch.testing.assert_close(out.R, R0 @ Exp(0.4 * v))
    torch.testing.assert_close(out.t, torch.full((4, 3), 0.4, dtype=torch.float64))
    with pytest.raises(ValueError, match="start"):
        solve(field, R0, torch.zeros(4, 3), steps=3, start=1.0)


def _moved(objs: dict, index: int, angle_deg: float, shift: np.ndarray):
    """The object's points and true pose after turning by ``angle_deg`` about the camera's
    y axis through its centre and moving by ``shift`` (metres)."""
    T = objs["T_cam_obj"][index].astype(np.float64)
    points = objs["points_cam"][index].astype(np.float64)
    a = np.radians(angle_deg)
    R = np.array([[np.cos(a), 0, np.sin(a)], [0, 1, 0], [-np.sin(a), 0, np.cos(a)]])
    centre = T[:3, 3]
    moved = (points - centre) @ R.T + centre + shift
    T_new = T.copy()
    T_new[:3, :3] = R @ T[:3, :3]
    T_new[:3, 3] = centre + shift
    return moved, T_new


def _error(estimate, T_true) -> tuple[float, float]:
    rot = np.degrees(rotation_error(T_true[:3, :3], estimate.T_cam_obj[:3, :3], estimate.symmetry))
    return float(rot), float(100 * np.linalg.norm(estimate.T_cam_obj[:3, 3] - T_true[:3, 3]))


@pytest.fixture(scope="module")
def shipped():
    return PoseEstimator.from_checkpoint(SHIPPED)


def test_track_follows_moved_objects(shipped, synthetic_objects):
    # Cans and boxes: these analytic mugs have their handles the other way from the shipped
    # model's, and the flow may turn one toward its own mugs.
    objs = synthetic_objects(10, 5)
    keep = [i for i, c in enumerate(objs["category"]) if CATEGORIES[c] != "mug"][:6]
    objs = {k: v[keep] for k, v in objs.items()}
    names = [CATEGORIES[c] for c in objs["category"]]
    g = torch.Generator().manual_seed(0)
    first = shipped.estimate_batch(list(objs["points_cam"]), names, generator=g)
    moved = [_moved(objs, i, 6.0, np.array([0.01, -0.005, 0.0])) for i in range(len(names))]
    tracks = shipped.track_batch([m[0] for m in moved], names, first, generator=g)
    # The objects moved 1.1 cm and turned 6 degrees: the tracked pose follows them, from
    # the first estimate (these analytic mugs' handles point the other way from the
    # shipped model's, which a tracker carries on).
    followed_deg = []
    for t, f, (_, T_new), T_old in zip(tracks, first, moved, objs["T_cam_obj"], strict=True):
        motion = T_new @ np.linalg.inv(T_old)
        followed = np.degrees(
            rotation_error(
                motion[:3, :3] @ f.T_cam_obj[:3, :3], t.estimate.T_cam_obj[:3, :3], f.symmetry
            )
        )
        followed_deg.append(float(followed))
        assert _error(t.estimate, T_new)[1] < 1.5
    # Standing still would be 6 degrees off each.
    assert np.median(followed_deg) < 3.0 and max(followed_deg) < 8.0, followed_deg
    assert not any(t.reinitialised for t in tracks)
    assert all(len(t.estimate.samples_T_cam_obj) == TrackConfig().num_candidates for t in tracks)
    assert all(np.isfinite(t.estimate.log_likelihoods).all() for t in tracks)
    # The reference is the first tracked frame's and carries on unchanged.
    again = shipped.track_batch([m[0] for m in moved], names, tracks, generator=g)
    assert [a.reference_log_likelihood for a in again] == [
        t.reference_log_likelihood for t in tracks
    ]


def test_a_lost_track_starts_again(shipped, synthetic_objects):
    objs = synthetic_objects(2, 7)
    names = [CATEGORIES[c] for c in objs["category"]]
    g = torch.Generator().manual_seed(0)
    first = shipped.estimate_batch(list(objs["points_cam"]), names, generator=g)
    # Object 0 jumped 20 cm. The default warm start (late, one step) cannot carry it that
    # far: its points fall outside the tracked box, and it starts again from noise.
    jumped, T_jumped = _moved(objs, 0, 0.0, np.array([0.2, 0.0, 0.0]))
    clouds = [jumped, objs["points_cam"][1]]
    lost = shipped.track_batch(clouds, names, first, generator=g)
    assert lost[0].reinitialised and lost[0].lost_reason == "points_outside"
    assert not lost[1].reinitialised
    assert _error(lost[0].estimate, T_jumped)[1] < 1.5
    # An earlier start leaves the flow room: relative to the points' centroid, its
    # translation follows the jump and the track holds.
    early = TrackConfig(start=0.6, steps=2)
    tracks = shipped.track_batch(clouds, names, first, config=early, generator=g)
    assert not any(t.reinitialised for t in tracks)
    assert _error(tracks[0].estimate, T_jumped)[1] < 1.5
    # A box that must hold every point exactly (surface points lie on its faces, so some
    # fall out) drops each track, which then starts again from noise.
    strict = TrackConfig(min_inlier_share=1.0, box_margin_m=0.0)
    again = shipped.track_batch(clouds, names, tracks, config=strict, generator=g)
    assert all(t.reinitialised and t.lost_reason == "points_outside" for t in again)
    assert all(len(t.estimate.samples_T_cam_obj) == strict.reinit_candidates for t in again)
    assert all(math.isnan(t.reference_log_likelihood) for t in again)
    assert _error(again[0].estimate, T_jumped)[1] < 1.5
    # A likelihood collapse against the reference drops the track too.
    high = dataclasses.replace(tracks[1], reference_log_likelihood=1e9)
    (collapsed,) = shipped.track_batch(clouds[1:], names[1:], [high], generator=g)
    assert collapsed.reinitialised and collapsed.lost_reason == "likelihood"


def test_inlier_share_counts_points_in_the_box():
    T = np.eye(4)
    T[:3, 3] = [0.0, 0.0, 0.5]
    points = np.array([[0.0, 0.0, 0.5], [0.04, 0.0, 0.5], [0.2, 0.0, 0.5], [0.0, 0.0, 0.56]])
    share = inlier_share(points, T, np.array([0.1, 0.1, 0.1]), margin=0.0)
    assert share == 0.5
    assert inlier_share(points, T, np.array([0.1, 0.1, 0.1]), margin=0.02) == 0.75


def test_in_camera_undoes_transformed(shipped, synthetic_objects):
    objs = synthetic_objects(1, 3)
    est = shipped.estimate(objs["points_cam"][0], CATEGORIES[objs["category"][0]])
    T_world_cam = np.eye(4)
    T_world_cam[:3, :3] = Exp(torch.tensor([0.2, -0.4, 1.0])).double().numpy()
    T_world_cam[:3, 3] = [0.5, 0.1, 0.9]
    back = est.transformed(T_world_cam).in_camera(T_world_cam)
    np.testing.assert_allclose(back.T_cam_obj, est.T_cam_obj, atol=1e-9)
    np.testing.assert_allclose(back.samples_T_cam_obj, est.samples_T_cam_obj, atol=1e-9)
    with pytest.raises(ValueError, match="world-frame"):
        est.in_camera(T_world_cam)


def test_track_bad_input(shipped, synthetic_objects, tiny_estimator):
    objs = synthetic_objects(1, 3)
    name = CATEGORIES[objs["category"][0]]
    points = objs["points_cam"][0]
    est = shipped.estimate(points, name)
    other = "can" if name != "can" else "box"
    with pytest.raises(ValueError, match="previous estimate is of a"):
        shipped.track(points, other, est)
    with pytest.raises(ValueError, match="world frame"):
        shipped.track(points, name, est.transformed(np.eye(4)))
    with pytest.raises(ValueError, match="PoseEstimate or a Track"):
        shipped.track(points, name, est.T_cam_obj)
    with pytest.raises(ValueError, match="2 previous"):
        shipped.track_batch([points], [name], [est, est])
    with pytest.raises(ValueError, match="TrackConfig"):
        shipped.track(points, name, est, config={"start": 0.5})
    with pytest.raises(ValueError, match="start must be in"):
        TrackConfig(start=1.0)
    with pytest.raises(ValueError, match="steps"):
        TrackConfig(steps=0)
    assert isinstance(shipped.track(points, name, est), Track)
    # A method without a warm start says so.
    euclid = PoseEstimator(
        tiny_estimator.model, dataclasses.replace(tiny_estimator.meta, method="euclid_fm")
    )
    tiny_est = tiny_estimator.estimate(points, name, num_candidates=4, steps=2)
    with pytest.raises(ValueError, match="no warm start"):
        euclid.track(points, name, tiny_est)


def test_a_static_object_tracked_over_30_frames_stays_below_per_frame_error(
    shipped, synthetic_objects
):
    # A can seen 30 times with fresh sensor noise and sampling each frame: the tracker
    # carries its estimate, per-frame estimation at the same budget starts from noise.
    objs = synthetic_objects(6, 2)
    index = next(i for i, c in enumerate(objs["category"]) if CATEGORIES[c] == "can")
    T_true = objs["T_cam_obj"][index].astype(np.float64)
    surface = objs["points_cam"][index].astype(np.float64)
    rng = np.random.default_rng(0)
    g = torch.Generator().manual_seed(0)
    config = TrackConfig()

    def frame():
        drawn = surface[rng.integers(0, len(surface), len(surface))]
        return drawn + rng.normal(0.0, 0.0015, drawn.shape)

    previous = shipped.estimate(frame(), "can", generator=g)
    tracked, per_frame = [], []
    for _ in range(30):
        points = frame()
        previous = shipped.track(points, "can", previous, config=config, generator=g)
        scratch = shipped.estimate(
            points, "can", num_candidates=config.num_candidates, steps=config.steps, generator=g
        )
        tracked.append(_error(previous.estimate, T_true)[0])
        per_frame.append(_error(scratch, T_true)[0])
    assert not previous.reinitialised
    assert np.mean(tracked) < np.mean(per_frame), (np.mean(tracked), np.mean(per_frame))
    assert max(tracked) < 8.0, tracked


def test_a_90_degree_jump_is_lost_and_recovered(shipped, synthetic_objects):
    # A box turned 90 degrees about the camera's axis between two frames (in the image
    # plane, so the same side stays in view): beyond the warm start's reach, its points
    # leave the tracked box; the track starts again from noise and finds the new pose.
    objs = synthetic_objects(6, 5)
    index = next(i for i, c in enumerate(objs["category"]) if CATEGORIES[c] == "box")
    T = objs["T_cam_obj"][index].astype(np.float64)
    points = objs["points_cam"][index].astype(np.float64)
    g = torch.Generator().manual_seed(0)
    first = shipped.estimate(points, "box", generator=g)
    turn = np.array([[0.0, -1.0, 0.0], [1.0, 0.0, 0.0], [0.0, 0.0, 1.0]])
    centre = T[:3, 3]
    turned = (points - centre) @ turn.T + centre
    T_turned = T.copy()
    T_turned[:3, :3] = turn @ T[:3, :3]
    track = shipped.track(turned, "box", first, generator=g)
    assert track.reinitialised and track.lost_reason == "points_outside"
    rot, trans = _error(track.estimate, T_turned)
    assert rot < 5.0 and trans < 1.5, (rot, trans)


def test_warm_start_draws_follow_the_training_paths_law():
    # The warm start draws R_j Exp((1 - s) w), w Haar in exponential coordinates; the path
    # construction R0 Exp(s Log(R0^T R_j)) from a Haar R0 has the same law: their angles to
    # the anchor agree in distribution (quantiles), and so do their axes' spread.
    from perception.methods.flow import sample_path

    g = torch.Generator().manual_seed(3)
    R_prev = random_rotation((1, 1), generator=g, dtype=torch.float64)
    t_prev = torch.zeros((1, 1, 3), dtype=torch.float64)
    n, start = 40_000, 0.6
    R_s, _, _ = warm_start(R_prev, t_prev, num_candidates=n, start=start, sigma=1.0, generator=g)
    R0 = random_rotation((1, n), generator=g, dtype=torch.float64)
    path = sample_path(
        R0,
        torch.zeros((1, n, 3), dtype=torch.float64),
        R_prev.expand(1, n, 3, 3),
        t_prev.expand(1, n, 3),
        torch.full((1, n), start, dtype=torch.float64),
    )
    a = geodesic_distance(R_prev, R_s).flatten().numpy()
    b = geodesic_distance(R_prev, path.R_s).flatten().numpy()
    quantiles = np.linspace(0.05, 0.95, 10)
    np.testing.assert_allclose(np.quantile(a, quantiles), np.quantile(b, quantiles), atol=0.02)
    # Directions of the offsets from the anchor: uniform either way (mean near zero).
    from perception.so3 import Log

    for R in (R_s, path.R_s):
        axes = Log(R_prev.transpose(-1, -2) @ R).flatten(0, 1)
        axes = axes / torch.linalg.vector_norm(axes, dim=-1, keepdim=True)
        assert float(torch.linalg.vector_norm(axes.mean(0))) < 0.02
