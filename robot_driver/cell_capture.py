"""Capture in the simulated cell: the camera views of a capture and the stitched cloud.

:func:`camera_specs` lists the views a capture renders (the primary camera of the profile,
the extra Ensenso views, the optional second Kinect) from the cell settings;
:func:`render_capture` renders them, applies the noise model of each profile and returns
one world-frame cloud with the ground truth of every point (body id, view). The renderer
and the noise models are in :mod:`bin_picking.robot_driver.camera`. World frame: z up,
metres. No rclpy.
"""
from __future__ import annotations

from dataclasses import dataclass, field
from typing import Dict, List, Optional

import numpy as np

from bin_picking.robot_driver import camera as cameras
from bin_picking.robot_driver.cell_settings import CellSettings


@dataclass
class CaptureResult:
    """One capture: the cloud in the world frame plus ground truth for evaluation."""

    points: np.ndarray          # (N, 3) float32, world frame, NaN-free (noise applied)
    point_body_ids: np.ndarray  # (N,) int32 pybullet body id of each point's surface (-1 none)
    body_names: dict            # body id -> 'basket' | 'table' | 'floor' | 'hand' | 'arm' | name
    camera_pose: np.ndarray     # 4x4 world_T_optical of the primary camera
    intrinsics: np.ndarray      # 3x3 K of the primary camera, px
    width: int
    height: int
    depth_image: np.ndarray     # (H, W) float32 m, NaN for holes (primary camera)
    camera_names: List[str] = field(default_factory=list)   # the views stitched
    point_view_index: Optional[np.ndarray] = None            # (N,) int view of each point


@dataclass
class CameraSpec:
    """One rendered view: its name, camera profile, 4x4 world_T_optical pose and image size."""

    name: str
    profile: cameras.CameraProfile
    pose: np.ndarray
    width: int
    height: int


def camera_specs(settings: CellSettings, profile_name: str,
                 primary_pose: Optional[np.ndarray] = None, camera: str = ''
                 ) -> List[CameraSpec]:
    """The views of a capture with the primary camera profile ``profile_name``.

    ``primary_pose`` (4x4 world_T_optical) replaces the settings' camera position and
    target; ``camera`` = '' for all views, or one name: 'primary', 'second' or
    'ensenso_<i>'. ValueError for an unknown name.
    """
    s = settings
    profile = cameras.camera_profile(profile_name)
    width = s.camera_width or profile.width
    height = s.camera_height or profile.height
    if primary_pose is None:
        primary_pose = cameras.look_at(s.camera_position, s.camera_target)
    specs = [CameraSpec('primary', profile, primary_pose, width, height)]
    if profile.name == 'ensenso' and s.ensenso_views > 1:
        poses = cameras.view_poses_around(s.camera_target, s.ensenso_view_distance,
                                          s.ensenso_view_tilt, s.ensenso_views, primary_pose)
        specs += [CameraSpec(f'ensenso_{i}', profile, pose, width, height)
                  for i, pose in enumerate(poses[1:], start=1)]
    if s.second_camera:
        kinect = cameras.camera_profile('kinect')
        specs.append(CameraSpec('second', kinect, cameras.look_at(
            s.second_camera_position, s.second_camera_target), kinect.width, kinect.height))
    if camera:
        chosen = [spec for spec in specs if spec.name == camera]
        if not chosen:
            raise ValueError(f'unknown camera {camera!r}; this cell has '
                             f'{[spec.name for spec in specs]}')
        return chosen
    return specs


def warm_up_renderer(client: int, renderer: int, spec: CameraSpec) -> None:
    """One tiny render of ``spec``: the renderer uploads a new scene's meshes now, not in
    the first capture (about 0.2 s with EGL)."""
    cameras.render(client, spec.pose, 32, 24, spec.profile.fov_vertical,
                   spec.profile.near, spec.profile.far, renderer)


def render_capture(client: int, renderer: int, specs: List[CameraSpec], noise: bool,
                   rng: np.random.Generator, body_names: Dict[int, str]) -> CaptureResult:
    """Render every view of ``specs`` (with each profile's noise model when ``noise``,
    drawn from ``rng``) and stitch them into one world-frame cloud."""
    all_points, all_ids, all_views = [], [], []
    primary = None
    for view_index, spec in enumerate(specs):
        k = cameras.intrinsics(spec.width, spec.height, spec.profile.fov_vertical)
        depth, segmentation = cameras.render(
            client, spec.pose, spec.width, spec.height, spec.profile.fov_vertical,
            spec.profile.near * 0.5, spec.profile.far * 1.2, renderer)
        if noise:
            measured = cameras.apply_noise(depth, spec.profile, k[1, 1], rng)
        else:
            measured = np.where((depth >= spec.profile.near) & (depth <= spec.profile.far),
                                depth, np.nan).astype(np.float32)
        points, index = cameras.depth_to_points(measured, k, spec.pose)
        all_points.append(points)
        all_ids.append(segmentation.reshape(-1)[index].astype(np.int32))
        all_views.append(np.full(len(points), view_index, dtype=np.int32))
        if primary is None:
            primary = (spec, k, measured)
    spec, k, measured = primary
    return CaptureResult(
        points=np.concatenate(all_points), point_body_ids=np.concatenate(all_ids),
        body_names=dict(body_names), camera_pose=spec.pose.copy(), intrinsics=k,
        width=spec.width, height=spec.height, depth_image=measured,
        camera_names=[sp.name for sp in specs],
        point_view_index=np.concatenate(all_views))
