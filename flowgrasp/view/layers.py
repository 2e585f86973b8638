"""Draw a :class:`Snapshot` into a viser scene, one toggleable layer per kind of thing.

Each layer is a frame node whose visibility the layer checkbox sets; its contents are
children of that frame. Drawing is incremental: a layer is sent again only when its data
changed, so streaming an execution at tens of snapshots a second sends joint angles and
object poses, not meshes and point clouds.
"""

from __future__ import annotations

import hashlib
from dataclasses import dataclass

import numpy as np
import viser
from viser.extras import ViserUrdf

from flowgrasp.view import glyphs
from flowgrasp.view.masks import InstanceMasks, label_anchor
from flowgrasp.view.panel import instance_label, outcome_text
from flowgrasp.view.robot import load_panda, panda_configuration
from flowgrasp.view.snapshot import ObjectView, Snapshot
from flowgrasp.view.tracked import TrackView
from flowgrasp.view.tracks import TrackGlyphs


@dataclass(frozen=True)
class Layer:
    """A layer of the scene: its node name, checkbox label and whether it starts shown."""

    key: str
    label: str
    visible: bool = True


LAYERS: tuple[Layer, ...] = (
    Layer("table", "Table"),
    Layer("objects", "Objects"),
    Layer("robot", "Robot"),
    Layer("camera", "Camera"),
    Layer("points", "Point cloud"),
    Layer("instances", "Instances"),
    Layer("categories", "Categories"),
    Layer("candidates", "Pose candidates"),
    Layer("fused", "Fused pose"),
    Layer("truth", "Ground truth"),
    Layer("tracks", "Tracks"),
    Layer("grasps", "Grasp candidates"),
    Layer("chosen", "Chosen grasp"),
    Layer("place", "Place target"),
    Layer("slide", "Slide"),
    Layer("outcome", "Outcome"),
)

POINT_SIZE = 0.004
"""Point-cloud splat size, metres."""
OUTCOME_LIFT = 0.15
"""Height of the outcome label above the target, metres."""


def _fingerprint(*parts: object) -> bytes:
    digest = hashlib.blake2b(digest_size=16)
    for part in parts:
        if isinstance(part, np.ndarray):
            digest.update(repr((part.shape, part.dtype.str)).encode())
            digest.update(np.ascontiguousarray(part).tobytes())
        else:
            digest.update(repr(part).encode())
    return digest.digest()


def _node_name(name: str) -> str:
    # Scene-node names are paths: a '/' in an object name would nest nodes.
    return name.replace("/", "_")


class SceneLayers:
    """The scene side of the viewer. Not thread-safe: the app calls it under one lock."""

    def __init__(self, server: viser.ViserServer) -> None:
        self._scene = server.scene
        self.frames = {
            layer.key: self._scene.add_frame(
                f"/{layer.key}", show_axes=False, visible=layer.visible
            )
            for layer in LAYERS
        }
        self._panda = load_panda()
        self._urdf = ViserUrdf(server, self._panda, root_node_name="/robot")
        self._panda_q: np.ndarray | None = None
        self._drawn: dict[str, bytes] = {}
        self._objects: dict[str, tuple[bytes, viser.MeshHandle]] = {}
        self._instances = InstanceMasks(self._scene)
        self._tracks = TrackGlyphs(self._scene)

    def set_visible(self, key: str, visible: bool) -> None:
        self.frames[key].visible = visible

    def draw(
        self, snapshot: Snapshot, *, selected: str | None, tracks: tuple[TrackView, ...] = ()
    ) -> None:
        """Bring the scene up to ``snapshot``, showing the candidates of object ``selected``
        and, for a tracked frame, its ``tracks``."""
        self._draw_table(snapshot)
        self._draw_objects(snapshot.objects)
        self._draw_robot(snapshot)
        self._draw_camera(snapshot)
        self._draw_points(snapshot)
        self._draw_instances(snapshot)
        self._draw_poses(snapshot, selected)
        self._draw_grasps(snapshot)
        self._draw_place(snapshot)
        self._draw_slide(snapshot)
        self._draw_outcome(snapshot)
        self._draw_tracks(tracks)

    def _changed(self, key: str, *parts: object) -> bool:
        fingerprint = _fingerprint(*parts)
        if self._drawn.get(key) == fingerprint:
            return False
        self._drawn[key] = fingerprint
        return True

    def _clear(self, node: str) -> None:
        self._scene.remove_by_name(node)

    def _draw_table(self, snapshot: Snapshot) -> None:
        table = snapshot.table
        if table is None:
            if self._changed("table", None):
                self._clear("/table/box")
            return
        if self._changed("table", table.T_world_table, table.size, table.color):
            wxyz, position = glyphs.wxyz_position(table.T_world_table)
            self._scene.add_box(
                "/table/box",
                color=table.color,
                dimensions=tuple(table.size),
                wxyz=wxyz,
                position=position,
            )

    def _draw_objects(self, objects: tuple[ObjectView, ...]) -> None:
        wanted = {_node_name(o.name): o for o in objects}
        for name in set(self._objects) - set(wanted):
            self._objects.pop(name)[1].remove()
            self._drawn.pop(f"object-pose/{name}", None)
        for name, obj in wanted.items():
            wxyz, position = glyphs.wxyz_position(obj.T_world_obj)
            mesh_key = _fingerprint(obj.mesh_vertices, obj.mesh_faces, obj.color)
            drawn = self._objects.get(name)
            if drawn is None or drawn[0] != mesh_key:
                handle = self._scene.add_mesh_simple(
                    f"/objects/{name}",
                    vertices=obj.mesh_vertices.astype(np.float32),
                    faces=obj.mesh_faces,
                    color=obj.color,
                    wxyz=wxyz,
                    position=position,
                )
                self._objects[name] = (mesh_key, handle)
                self._drawn[f"object-pose/{name}"] = _fingerprint(obj.T_world_obj)
            elif self._changed(f"object-pose/{name}", obj.T_world_obj):
                drawn[1].wxyz, drawn[1].position = wxyz, position

    def _draw_robot(self, snapshot: Snapshot) -> None:
        robot = snapshot.robot
        if self._changed("robot-shown", robot is not None):
            self._urdf.show_visual = robot is not None
        if robot is None:
            return
        if self._changed("robot-base", robot.T_world_base):
            frame = self.frames["robot"]
            frame.wxyz, frame.position = glyphs.wxyz_position(robot.T_world_base)
        q = panda_configuration(self._panda, robot.joint_positions)
        if self._panda_q is None or not np.array_equal(q, self._panda_q):
            self._urdf.update_cfg(q)
            self._panda_q = q

    def _draw_camera(self, snapshot: Snapshot) -> None:
        cam = snapshot.camera
        if not self._changed(
            "camera",
            None if cam is None else (cam.T_world_cam, cam.fx, cam.fy, cam.width, cam.height),
        ):
            return
        if cam is None:
            self._clear("/camera/frustum")
            return
        wxyz, position = glyphs.wxyz_position(cam.T_world_cam)
        # viser's frustum uses the OpenCV camera frame too: no axis flip needed.
        self._scene.add_camera_frustum(
            "/camera/frustum",
            fov=2.0 * np.arctan2(0.5 * cam.height, cam.fy),
            aspect=(cam.width / cam.fx) / (cam.height / cam.fy),
            scale=0.05,
            thickness=0.003,
            color=(40, 40, 40),
            wxyz=wxyz,
            position=position,
        )

    def _draw_points(self, snapshot: Snapshot) -> None:
        cloud = snapshot.point_cloud
        if not self._changed(
            "points", *(() if cloud is None else (cloud.points_world, cloud.colors))
        ):
            return
        if cloud is None or len(cloud.points_world) == 0:
            self._clear("/points/cloud")
            return
        self._scene.add_point_cloud(
            "/points/cloud",
            points=cloud.points_world.astype(np.float32),
            colors=cloud.colors,
            point_size=POINT_SIZE,
            point_shape="circle",
            point_shading="flat",
            precision="float32",
        )

    def _draw_instances(self, snapshot: Snapshot) -> None:
        instances = snapshot.instances
        camera = None if snapshot.camera is None else snapshot.camera.T_world_cam[:3, 3]
        key = [(i.id, i.points_world, i.color, instance_label(i)) for i in instances]
        if self._changed("instances", camera, *(part for parts in key for part in parts)):
            self._instances.draw(instances, camera_world=camera)

    def _draw_poses(self, snapshot: Snapshot, selected: str | None) -> None:
        pose = snapshot.pose_of(selected)
        if pose is None:
            if self._changed("poses", None):
                for node in ("/candidates/boxes", "/fused/box", "/fused/axes", "/truth/box"):
                    self._clear(node)
            return
        if not self._changed(
            "poses",
            pose.object_name,
            pose.samples_T_world_obj,
            pose.log_likelihoods,
            pose.T_world_fused,
            pose.size,
            pose.T_world_true,
        ):
            return
        edges = glyphs.box_edges(pose.size)
        if len(pose.samples_T_world_obj) == 0:
            self._clear("/candidates/boxes")
        else:
            self._scene.add_line_segments(
                "/candidates/boxes",
                points=glyphs.posed_segments(pose.samples_T_world_obj, edges),
                colors=glyphs.segment_colors(glyphs.colormap(pose.log_likelihoods), len(edges)),
                thickness=0.0012,
            )
        fused = glyphs.posed_segments(pose.T_world_fused[None], edges)
        self._scene.add_line_segments(
            "/fused/box", points=fused, colors=glyphs.FUSED_POSE_RGB, thickness=0.003
        )
        wxyz, position = glyphs.wxyz_position(pose.T_world_fused)
        self._scene.add_frame(
            "/fused/axes", axes_length=0.05, axes_radius=0.002, wxyz=wxyz, position=position
        )
        if pose.T_world_true is None:
            self._clear("/truth/box")
        else:
            self._scene.add_line_segments(
                "/truth/box",
                points=glyphs.posed_segments(pose.T_world_true[None], edges),
                colors=glyphs.TRUE_POSE_RGB,
                thickness=0.002,
            )

    def _draw_tracks(self, tracks: tuple[TrackView, ...]) -> None:
        key = [
            (t.label, t.samples_T_world_obj, t.T_world_fused, t.size, t.color, t.T_world_true)
            for t in tracks
        ]
        if self._changed("tracks", *(part for parts in key for part in parts)):
            self._tracks.draw(tracks)

    def _draw_grasps(self, snapshot: Snapshot) -> None:
        grasps = snapshot.grasps
        key = (
            ()
            if grasps is None
            else (grasps.T_world_grasp, grasps.widths, grasps.scores, grasps.chosen)
        )
        if not self._changed("grasps", *key):
            return
        if grasps is None or len(grasps.T_world_grasp) == 0:
            self._clear("/grasps/glyphs")
            self._clear("/chosen/glyph")
            return
        outlines = glyphs.gripper_edges(grasps.widths)
        self._scene.add_line_segments(
            "/grasps/glyphs",
            points=glyphs.posed_segments(grasps.T_world_grasp, outlines),
            colors=glyphs.segment_colors(glyphs.colormap(grasps.scores), outlines.shape[1]),
            thickness=0.0015,
        )
        if grasps.chosen is None:
            self._clear("/chosen/glyph")
            return
        c = grasps.chosen
        self._scene.add_line_segments(
            "/chosen/glyph",
            points=glyphs.posed_segments(grasps.T_world_grasp[c : c + 1], outlines[c : c + 1]),
            colors=glyphs.CHOSEN_GRASP_RGB,
            thickness=0.006,
        )

    def _draw_place(self, snapshot: Snapshot) -> None:
        place = snapshot.place
        key = () if place is None else (place.T_world_target, place.size)
        if not self._changed("place", *key):
            return
        if place is None:
            self._clear("/place/box")
            self._clear("/place/axes")
            return
        edges = glyphs.box_edges(place.size)
        self._scene.add_line_segments(
            "/place/box",
            points=glyphs.posed_segments(place.T_world_target[None], edges),
            colors=glyphs.PLACE_TARGET_RGB,
            thickness=0.004,
        )
        wxyz, position = glyphs.wxyz_position(place.T_world_target)
        self._scene.add_frame(
            "/place/axes", axes_length=0.05, axes_radius=0.002, wxyz=wxyz, position=position
        )

    def _draw_slide(self, snapshot: Snapshot) -> None:
        slide = snapshot.slide
        key = () if slide is None else (slide.contact_world, slide.end_world)
        if not self._changed("slide", *key):
            return
        if slide is None:
            self._clear("/slide/arrow")
            self._clear("/slide/label")
            return
        self._scene.add_line_segments(
            "/slide/arrow",
            points=glyphs.arrow_segments(slide.contact_world, slide.end_world),
            colors=glyphs.SLIDE_RGB,
            thickness=0.006,
        )
        self._scene.add_label(
            "/slide/label",
            text=f"slide {slide.distance:.2f} m",
            position=slide.contact_world + [0.0, 0.0, 0.05],
        )

    def _draw_outcome(self, snapshot: Snapshot) -> None:
        outcome = outcome_text(snapshot.panel)
        anchor = _target_position(snapshot)
        if anchor is not None:
            anchor = anchor + [0.0, 0.0, OUTCOME_LIFT]
        if not self._changed("outcome", outcome, anchor):
            return
        if outcome is None or anchor is None:
            self._clear("/outcome/label")
            return
        self._scene.add_label("/outcome/label", text=outcome, position=anchor)


def _target_position(snapshot: Snapshot) -> np.ndarray | None:
    """(3,) where the target is: its object's true position, else its instance's top."""
    target = next((o for o in snapshot.objects if o.name == snapshot.target), None)
    if target is not None:
        return target.T_world_obj[:3, 3]
    instance = snapshot.instance_of(snapshot.target)
    return None if instance is None else label_anchor(instance)
