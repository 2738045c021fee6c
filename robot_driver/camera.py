"""Simulated depth cameras: profiles, pybullet rendering, a Kinect-like noise model, clouds.

Frames: ``world_T_optical`` is the ROS optical frame of a camera in the world frame (z
forward, x right, y down; metres). Images are row-major (H, W), row 0 at the top. Depth
images hold the optical-frame z in metres, NaN where the sensor returns nothing.

The noise model (numpy only) follows the structure of a structured-light sensor with the
projector displaced from the IR camera by a baseline along the image x axis:
axial Gaussian noise growing with the square of the distance, lateral jitter, disparity
quantisation (1/8 pixel), holes at depth discontinuities, the projector's shadow band behind
occluding edges and random dropout.
"""
from __future__ import annotations

from dataclasses import dataclass
from typing import Dict, Tuple

import numpy as np


@dataclass(frozen=True)
class CameraProfile:
    """Intrinsics (pinhole, vertical field of view) and noise of one depth camera model."""

    name: str
    width: int                     # px
    height: int                    # px
    fov_vertical: float            # rad
    near: float                    # m, closest measurable depth (also the clip plane)
    far: float                     # m, farthest measurable depth
    baseline: float                # m, projector-camera distance along image x
    axial_sigma: float             # m, depth noise at 0.4 m
    axial_sigma_quadratic: float   # m per m^2, growth of the depth noise with (z - 0.4)^2
    lateral_sigma: float           # px, jitter of the sampling position
    disparity_step: float          # px, disparity quantisation (0 = none)
    edge_jump: float               # m, a neighbour this much closer or farther makes a hole
    dropout: float                 # fraction of valid pixels randomly lost
    shadow: bool                   # model the projector's shadow band


CAMERA_PROFILES: Dict[str, CameraProfile] = {
    # Microsoft Kinect (PrimeSense): 640x480, about 57 x 43 degrees, 7.5 cm baseline.
    'kinect': CameraProfile(
        name='kinect', width=640, height=480, fov_vertical=np.deg2rad(43.0), near=0.4,
        far=4.0, baseline=0.075, axial_sigma=0.0012, axial_sigma_quadratic=0.0019,
        lateral_sigma=0.3, disparity_step=0.125, edge_jump=0.02, dropout=0.005, shadow=True),
    # Ensenso N35 (stereo with projector): lower noise, fewer holes, 58 x 52 degrees.
    'ensenso': CameraProfile(
        name='ensenso', width=640, height=512, fov_vertical=np.deg2rad(52.0), near=0.25,
        far=3.0, baseline=0.10, axial_sigma=0.0003, axial_sigma_quadratic=0.0005,
        lateral_sigma=0.1, disparity_step=0.0, edge_jump=0.03, dropout=0.001, shadow=False),
}


def camera_profile(name: str) -> CameraProfile:
    """The named camera profile; ValueError for unknown names."""
    if name not in CAMERA_PROFILES:
        raise ValueError(f'unknown camera profile {name!r}; known: {sorted(CAMERA_PROFILES)}')
    return CAMERA_PROFILES[name]


def intrinsics(width: int, height: int, fov_vertical: float) -> np.ndarray:
    """3x3 pinhole K (ROS convention: pixel centres at integer coordinates), px."""
    focal = height / (2.0 * np.tan(fov_vertical / 2.0))
    return np.array([[focal, 0.0, width / 2.0 - 0.5],
                     [0.0, focal, height / 2.0 - 0.5],
                     [0.0, 0.0, 1.0]])


def look_at(position, target, up_hint=(1.0, 0.0, 0.0)) -> np.ndarray:
    """4x4 world_T_optical of a camera at ``position`` looking at ``target`` (world, m).

    The image's upward direction follows ``up_hint`` (default world +x: the far side of the
    cell at the top of the image); world +y is used when the view is parallel to the hint.
    """
    position = np.asarray(position, dtype=float).reshape(3)
    forward = np.asarray(target, dtype=float).reshape(3) - position
    norm = np.linalg.norm(forward)
    if not np.isfinite(norm) or norm < 1e-6:
        raise ValueError('camera position and target coincide or are not finite')
    forward /= norm
    up = np.asarray(up_hint, dtype=float)
    if abs(float(up @ forward)) > 0.99:
        up = np.array([0.0, 1.0, 0.0])
    down = -(up - forward * float(up @ forward))
    down /= np.linalg.norm(down)
    right = np.cross(down, forward)
    pose = np.eye(4)
    pose[:3, 0], pose[:3, 1], pose[:3, 2], pose[:3, 3] = right, down, forward, position
    return pose


def opengl_matrices(world_T_optical: np.ndarray, width: int, height: int,
                    fov_vertical: float, near: float, far: float) -> Tuple[list, list]:
    """pybullet view and projection matrices (column-major lists of 16) of a camera."""
    world_T_gl = np.asarray(world_T_optical, dtype=float) @ np.diag([1.0, -1.0, -1.0, 1.0])
    view = np.linalg.inv(world_T_gl)
    aspect = width / height
    f = 1.0 / np.tan(fov_vertical / 2.0)
    projection = np.array([[f / aspect, 0, 0, 0], [0, f, 0, 0],
                           [0, 0, (far + near) / (near - far), 2 * far * near / (near - far)],
                           [0, 0, -1, 0]])
    return view.flatten(order='F').tolist(), projection.flatten(order='F').tolist()


def render(client: int, world_T_optical: np.ndarray, width: int, height: int,
           fov_vertical: float, near: float, far: float, renderer: int
           ) -> Tuple[np.ndarray, np.ndarray]:
    """Render an ideal depth image (H, W) float32 m (NaN beyond ``far``) and the
    segmentation (H, W) int32 of pybullet body ids (-1 for background)."""
    import pybullet
    view, projection = opengl_matrices(world_T_optical, width, height, fov_vertical, near, far)
    _, _, _, depth_buffer, segmentation = pybullet.getCameraImage(
        width, height, view, projection, renderer=renderer, physicsClientId=client)
    zbuf = np.asarray(depth_buffer, dtype=np.float32).reshape(height, width)
    depth = far * near / (far - (far - near) * zbuf)
    depth[zbuf >= 1.0 - 1e-7] = np.nan
    body_ids = np.asarray(segmentation, dtype=np.int32).reshape(height, width)
    body_ids = np.where(body_ids < 0, -1, body_ids & ((1 << 24) - 1)).astype(np.int32)
    return depth.astype(np.float32), body_ids


def _jitter_offsets(rng: np.random.Generator, sigma: float, shape) -> np.ndarray:
    """Integer pixel offsets distributed as round(N(0, sigma)) (int32 array of ``shape``)."""
    if sigma <= 0.5:
        # round(N) is in {-1, 0, 1} but for ~1e-6 of the draws: one uniform per pixel
        from math import erf, sqrt
        p_one = 0.5 * (1.0 - erf(0.5 / (sigma * sqrt(2.0))))
        u = rng.random(size=shape, dtype=np.float32)
        return (u > 1.0 - p_one).astype(np.int32) - (u < p_one).astype(np.int32)
    return np.rint(rng.normal(0.0, sigma, size=shape)).astype(np.int32)


def apply_noise(depth: np.ndarray, profile: CameraProfile, focal: float,
                rng: np.random.Generator) -> np.ndarray:
    """The depth image (H, W) m as the sensor would return it (NaN = no return).

    Order: lateral jitter (resampling at a jittered neighbour), holes at depth edges,
    projector shadow, disparity quantisation, axial noise, dropout. Pure numpy, O(H W).
    """
    height, width = depth.shape
    ideal = np.where(np.isfinite(depth), depth, np.float32(profile.far * 2)).astype(np.float32)
    if profile.lateral_sigma > 0:
        rows = np.arange(height, dtype=np.int32)[:, None] \
            + _jitter_offsets(rng, profile.lateral_sigma, depth.shape)
        cols = np.arange(width, dtype=np.int32)[None, :] \
            + _jitter_offsets(rng, profile.lateral_sigma, depth.shape)
        np.clip(rows, 0, height - 1, out=rows)
        np.clip(cols, 0, width - 1, out=cols)
        z = np.take(ideal.reshape(-1), rows * width + cols)
    else:
        z = ideal.copy()
    hole = (z < profile.near) | (z > profile.far)
    # depth discontinuities: any 4-neighbour differs by more than edge_jump
    dv = np.abs(np.diff(ideal, axis=0)) > profile.edge_jump
    du = np.abs(np.diff(ideal, axis=1)) > profile.edge_jump
    hole[1:, :] |= dv
    hole[:-1, :] |= dv
    hole[:, 1:] |= du
    hole[:, :-1] |= du
    if profile.shadow and profile.baseline > 0:
        # projector at -x of the camera: pixel u is in shadow when some pixel u - s (s >= 1)
        # is closer by a disparity of at least s px, i.e. d[u-s] + (u-s) >= d[u] + u:
        # a running maximum of d + u along each row decides it exactly
        ramp = focal * profile.baseline / ideal + np.arange(width, dtype=np.float32)
        running = np.maximum.accumulate(ramp, axis=1)
        hole[:, 1:] |= running[:, :-1] >= ramp[:, 1:]
    if profile.disparity_step > 0:
        scale = np.float32(focal * profile.baseline)
        disparity = np.rint(scale / z / profile.disparity_step) * np.float32(
            profile.disparity_step)
        z = scale / np.maximum(disparity, np.float32(1e-6))
    sigma = np.float32(profile.axial_sigma) \
        + np.float32(profile.axial_sigma_quadratic) * (z - np.float32(0.4)) ** 2
    z = z + rng.standard_normal(size=z.shape, dtype=np.float32) * sigma
    if profile.dropout > 0:
        hole |= rng.random(size=z.shape, dtype=np.float32) < profile.dropout
    z[hole] = np.nan
    return z.astype(np.float32, copy=False)


def depth_to_points(depth: np.ndarray, k: np.ndarray, world_T_optical: np.ndarray
                    ) -> Tuple[np.ndarray, np.ndarray]:
    """Back-project a depth image (H, W) m through K (3x3, px) into world points.

    Returns the (N, 3) float32 world points of the finite pixels and their flat pixel
    indices (N,) into the (H, W) image.
    """
    height, width = depth.shape
    flat = depth.reshape(-1)
    index = np.flatnonzero(np.isfinite(flat))
    z = flat[index].astype(np.float32)
    x = ((index % width).astype(np.float32) - np.float32(k[0, 2])) * (z / np.float32(k[0, 0]))
    y = ((index // width).astype(np.float32) - np.float32(k[1, 2])) * (z / np.float32(k[1, 1]))
    # element-wise rather than a (N, 3) @ (3, 3) product: BLAS threads fight the renderer's
    rotation = np.asarray(world_T_optical[:3, :3], dtype=np.float32)
    origin = np.asarray(world_T_optical[:3, 3], dtype=np.float32)
    world = np.empty((len(index), 3), dtype=np.float32)
    for row in range(3):
        world[:, row] = rotation[row, 0] * x + rotation[row, 1] * y + rotation[row, 2] * z \
            + origin[row]
    return world, index


def view_poses_around(target, distance: float, tilt: float, count: int, first_pose: np.ndarray,
                      yaw_offset: float = 0.0) -> list:
    """Camera poses for stitched multi-view capture (LoCoMo's wrist views).

    The first is ``first_pose``; the others look at ``target`` (world, m) from ``distance``
    m, tilted by ``tilt`` rad from the vertical, evenly spread in azimuth.
    """
    poses = [np.asarray(first_pose, dtype=float)]
    target = np.asarray(target, dtype=float)
    for i in range(count - 1):
        azimuth = yaw_offset + 2.0 * np.pi * i / max(1, count - 1)
        offset = distance * np.array([np.sin(tilt) * np.cos(azimuth),
                                      np.sin(tilt) * np.sin(azimuth), np.cos(tilt)])
        poses.append(look_at(target + offset, target))
    return poses
