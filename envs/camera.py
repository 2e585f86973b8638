"""A pinhole RGB-D camera: intrinsics, viewpoints, rendering, depth noise and deprojection.

The camera frame is OpenCV's (x right, y down, z forward); pixel (u, v) is column u, row v,
with integer coordinates at pixel centres. PyBullet's view matrix is OpenGL's (y up, z
backwards); ``_view_matrix`` is the one place that converts.
"""

from __future__ import annotations

import math
from dataclasses import asdict, dataclass

import numpy as np
import pybullet as p

from geometry.rigid import apply, invert, make_T


@dataclass(frozen=True)
class CameraIntrinsics:
    """Image size and field of view; fx, fy, cx, cy follow from them."""

    width: int = 320
    """Image width, pixels."""
    height: int = 240
    """Image height, pixels."""
    fov_y: float = math.radians(45.0)
    """Vertical field of view, rad."""
    near: float = 0.05
    """Near clipping plane, metres."""
    far: float = 3.0
    """Far clipping plane, metres; nothing hit closer than this reads as no depth."""

    def __post_init__(self) -> None:
        if self.width < 8 or self.height < 8:
            raise ValueError(f"image must be at least 8x8 pixels, got {self.width}x{self.height}")
        if not 0.0 < self.fov_y < math.pi:
            raise ValueError(f"fov_y must be in (0, pi) rad, got {self.fov_y}")
        if not 0.0 < self.near < self.far:
            raise ValueError(f"need 0 < near < far, got near={self.near}, far={self.far}")

    @property
    def fy(self) -> float:
        return 0.5 * self.height / math.tan(0.5 * self.fov_y)

    @property
    def fx(self) -> float:
        # computeProjectionMatrixFOV keeps pixels square: fx = P[0,0] W / 2 = fy.
        return self.fy

    # The tiny renderer samples pixels at their corners, and flipping its bottom-up rows to
    # top-down ones shifts by one row: measured against a known plane, these two principal
    # point values put every deprojected pixel on it to within a micrometre.
    @property
    def cx(self) -> float:
        return 0.5 * self.width

    @property
    def cy(self) -> float:
        return 0.5 * self.height - 1.0

    @property
    def K(self) -> np.ndarray:
        """(3, 3) OpenCV camera matrix."""
        return np.array([[self.fx, 0.0, self.cx], [0.0, self.fy, self.cy], [0.0, 0.0, 1.0]])

    def to_dict(self) -> dict:
        """JSON-ready description (shard manifests store it)."""
        return dict(
            width=self.width,
            height=self.height,
            fov_y=self.fov_y,
            near=self.near,
            far=self.far,
            fx=self.fx,
            fy=self.fy,
            cx=self.cx,
            cy=self.cy,
        )


def look_at(eye: np.ndarray, target: np.ndarray, roll: float = 0.0) -> np.ndarray:
    """(4, 4) ``T_world_cam`` of a camera at ``eye`` looking at ``target`` (world, metres),
    image up towards world +z, then rolled by ``roll`` rad about the optical axis."""
    eye, target = np.asarray(eye, dtype=float), np.asarray(target, dtype=float)
    forward = target - eye
    if np.linalg.norm(forward) < 1e-9:
        raise ValueError("camera eye and target coincide")
    forward /= np.linalg.norm(forward)
    right = np.cross(forward, [0.0, 0.0, 1.0])
    if np.linalg.norm(right) < 1e-6:
        raise ValueError("camera looks straight up or down; image up is undefined")
    right /= np.linalg.norm(right)
    down = np.cross(forward, right)
    c, s = math.cos(roll), math.sin(roll)
    R_world_cam = np.column_stack([c * right + s * down, -s * right + c * down, forward])
    return make_T(R_world_cam, eye)


@dataclass(frozen=True)
class ViewpointSampler:
    """Random viewpoints on a spherical shell around a (jittered) target point."""

    target: tuple[float, float, float] = (0.5, 0.0, 0.05)
    """Point the camera looks at, world frame, metres."""
    distance: tuple[float, float] = (0.5, 0.9)
    """Range of the eye-target distance, metres."""
    elevation: tuple[float, float] = (math.radians(25.0), math.radians(70.0))
    """Range of the elevation above the table plane, rad."""
    azimuth: tuple[float, float] = (math.radians(-110.0), math.radians(110.0))
    """Range of the azimuth about world z, rad; 0 puts the camera on the far (+x) side of
    the target looking back at the robot, so the default range stays off the robot's side."""
    target_jitter: float = 0.06
    """Half-width of the uniform jitter of the target in x and y, metres."""
    roll_jitter: float = math.radians(5.0)
    """Half-width of the uniform roll about the optical axis, rad."""

    def sample(self, rng: np.random.Generator) -> np.ndarray:
        """(4, 4) ``T_world_cam`` drawn with ``rng``."""
        distance = rng.uniform(*self.distance)
        elevation = rng.uniform(*self.elevation)
        azimuth = rng.uniform(*self.azimuth)
        target = np.asarray(self.target, dtype=float).copy()
        target[:2] += rng.uniform(-self.target_jitter, self.target_jitter, size=2)
        direction = np.array(
            [
                math.cos(elevation) * math.cos(azimuth),
                math.cos(elevation) * math.sin(azimuth),
                math.sin(elevation),
            ]
        )
        roll = rng.uniform(-self.roll_jitter, self.roll_jitter)
        return look_at(target + distance * direction, target, roll)


@dataclass
class RGBD:
    """One rendered frame."""

    rgb: np.ndarray
    """(H, W, 3) uint8."""
    depth: np.ndarray
    """(H, W) float32 metric depth along the optical axis, metres; 0 where there is none."""
    seg: np.ndarray
    """(H, W) int32 PyBullet body id per pixel, -1 for background."""
    T_world_cam: np.ndarray
    """(4, 4) camera pose, OpenCV camera frame."""
    intrinsics: CameraIntrinsics

    def points_cam(self, mask: np.ndarray | None = None) -> np.ndarray:
        """(N, 3) camera-frame points (metres) of the valid-depth pixels in ``mask``."""
        return deproject(self.depth, self.intrinsics, mask)

    def points_world(self, mask: np.ndarray | None = None) -> np.ndarray:
        """(N, 3) world-frame points (metres) of the valid-depth pixels in ``mask``."""
        return apply(self.T_world_cam, self.points_cam(mask))


def _view_matrix(T_world_cam: np.ndarray) -> list[float]:
    """PyBullet (OpenGL, column-major) view matrix of an OpenCV-convention camera pose."""
    T_cam_cam_gl = np.diag([1.0, -1.0, -1.0, 1.0])
    view = invert(T_world_cam @ T_cam_cam_gl)
    return view.flatten(order="F").tolist()


def render(
    client: int,
    intrinsics: CameraIntrinsics,
    T_world_cam: np.ndarray,
    *,
    light_direction: tuple[float, float, float] | None = None,
    lighting=None,
) -> RGBD:
    """Render RGB, metric depth and instance segmentation with PyBullet's tiny renderer.

    Args:
        client: PyBullet physics client id.
        intrinsics: image size and field of view.
        T_world_cam: (4, 4) camera pose, OpenCV convention.
        light_direction: direction towards the light (world frame); PyBullet's default if None.
        lighting: an ``envs.appearance.Lighting`` (direction, strength, shadows), which
            takes the place of ``light_direction``.
    """
    T_world_cam = np.asarray(T_world_cam, dtype=float)
    R = T_world_cam[:3, :3]
    if T_world_cam.shape != (4, 4) or not np.allclose(R.T @ R, np.eye(3), atol=1e-6):
        raise ValueError("T_world_cam must be a (4, 4) rigid transform")
    w, h = intrinsics.width, intrinsics.height
    projection = p.computeProjectionMatrixFOV(
        math.degrees(intrinsics.fov_y), w / h, intrinsics.near, intrinsics.far
    )
    kwargs = {} if light_direction is None else {"lightDirection": list(light_direction)}
    if lighting is not None:
        kwargs = lighting.render_kwargs()
    _, _, rgba, zbuffer, seg = p.getCameraImage(
        w,
        h,
        viewMatrix=_view_matrix(T_world_cam),
        projectionMatrix=projection,
        renderer=p.ER_TINY_RENDERER,
        flags=p.ER_SEGMENTATION_MASK_OBJECT_AND_LINKINDEX,
        physicsClientId=client,
        **kwargs,
    )
    rgb = np.asarray(rgba, dtype=np.uint8).reshape(h, w, 4)[..., :3].copy()
    zbuffer = np.asarray(zbuffer, dtype=np.float64).reshape(h, w)
    near, far = intrinsics.near, intrinsics.far
    depth = far * near / (far - (far - near) * zbuffer)
    depth[zbuffer >= 1.0 - 1e-7] = 0.0
    seg = np.asarray(seg, dtype=np.int64).reshape(h, w)
    body = np.where(seg >= 0, seg & ((1 << 24) - 1), -1).astype(np.int32)
    return RGBD(
        rgb=rgb,
        depth=depth.astype(np.float32),
        seg=body,
        T_world_cam=T_world_cam,
        intrinsics=intrinsics,
    )


def deproject(
    depth: np.ndarray, intrinsics: CameraIntrinsics, mask: np.ndarray | None = None
) -> np.ndarray:
    """(N, 3) camera-frame points (metres) of the pixels with depth > 0 (and in ``mask``),
    in row-major pixel order.

    Args:
        depth: (H, W) metric depth, metres.
        mask: optional (H, W) bool.
    """
    from perception.frames import capture  # the one pinhole deprojection

    return capture.deproject(depth, intrinsics.K, mask)


def project(points_cam: np.ndarray, intrinsics: CameraIntrinsics) -> np.ndarray:
    """(N, 2) pixel coordinates (u, v) of (N, 3) camera-frame points (z > 0)."""
    z = points_cam[:, 2]
    return np.column_stack(
        [
            intrinsics.fx * points_cam[:, 0] / z + intrinsics.cx,
            intrinsics.fy * points_cam[:, 1] / z + intrinsics.cy,
        ]
    )


@dataclass(frozen=True)
class DepthNoise:
    """The simple depth noise model (sensor 'simple'): axial noise growing with depth
    squared, random dropout, more dropout at depth edges; all draws from the caller's RNG.
    ``envs.sensor.DepthSensor`` (an active-stereo camera) is the default model."""

    axial_std: float = 0.0015
    """Standard deviation of the axial noise at 1 m, metres; it grows with depth squared."""
    edge_threshold: float = 0.01
    """A pixel whose depth differs from a 4-neighbour's by more than this is an edge, m."""
    edge_dropout: float = 0.5
    """Probability that an edge pixel returns no depth."""
    dropout: float = 0.002
    """Probability that any other pixel returns no depth."""

    def to_dict(self) -> dict:
        """JSON-ready settings (manifests and fingerprints record them)."""
        return {"model": "simple", **asdict(self)}

    def apply(
        self,
        depth: np.ndarray,
        rng: np.random.Generator,
        *,
        intrinsics: CameraIntrinsics | None = None,
    ) -> np.ndarray:
        """A noisy copy of (H, W) ``depth`` (metres; 0 stays 0, dropped pixels become 0).
        ``intrinsics`` is accepted for the shared interface of the depth models and unused:
        this model does not depend on the camera."""
        out = depth.astype(np.float32).copy()
        valid = out > 0
        noise = rng.standard_normal(out.shape).astype(np.float32)
        out[valid] += self.axial_std * out[valid] ** 2 * noise[valid]
        h, w = depth.shape
        padded = np.pad(depth, 1, mode="edge")
        jump = np.max(
            [
                np.abs(depth - padded[1 + dv : 1 + dv + h, 1 + du : 1 + du + w])
                for dv, du in ((-1, 0), (1, 0), (0, -1), (0, 1))
            ],
            axis=0,
        )
        # Depth edges (silhouettes, background included) lose far more returns than faces.
        drop_probability = np.where(jump > self.edge_threshold, self.edge_dropout, self.dropout)
        dropped = rng.random(out.shape) < drop_probability
        out[dropped] = 0.0
        return out
