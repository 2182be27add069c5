"""The env's ``rgb_array`` picture: the scene from a fixed observer camera with overlays.

PyBullet's TinyRenderer draws the table and object in colour (headless, no GUI); the wrist
camera's frustum, the target grasp and the detections are then drawn on top by projecting 3-D
line segments into the observer image with numpy (green: true grasp, red: false, blue: target).
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import TYPE_CHECKING

import numpy as np
from numpy.typing import NDArray

from vpenv import geometry
from vpenv.grasp.hand import HandGeometry
from vpenv.sim.quiet import BulletClient, pybullet

if TYPE_CHECKING:
    from matplotlib.figure import Figure
    from matplotlib.image import AxesImage

GREEN = (40, 200, 60)
RED = (230, 40, 40)
BLUE = (40, 90, 255)
YELLOW = (250, 210, 30)
GREY = (90, 90, 90)


@dataclass(frozen=True)
class ObserverCamera:
    """A pinhole camera for pictures: position, look-at target, resolution, vertical FOV."""

    position: tuple[float, float, float] = (0.45, -0.38, 0.42)
    target: tuple[float, float, float] = (0.0, 0.0, 0.06)
    width: int = 320
    height: int = 240
    fov_y_deg: float = 50.0
    near: float = 0.02
    far: float = 3.0

    def __post_init__(self) -> None:
        if self.width < 1 or self.height < 1:
            raise ValueError(f"render size must be positive, got {self.width}x{self.height}")

    @property
    def pose(self) -> NDArray[np.float64]:
        """Camera-to-world pose (OpenCV frame)."""
        return geometry.look_at(self.position, self.target)

    @property
    def focal(self) -> float:
        return (self.height / 2.0) / np.tan(np.deg2rad(self.fov_y_deg) / 2.0)

    def project(self, points: NDArray[np.float64]) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
        """Pixel coordinates ``(N, 2)`` (column, row) and depth ``(N,)`` of world points."""
        pose = self.pose
        cam = (np.asarray(points, dtype=np.float64).reshape(-1, 3) - pose[:3, 3]) @ pose[:3, :3]
        z = cam[:, 2]
        with np.errstate(divide="ignore", invalid="ignore"):
            u = self.focal * cam[:, 0] / z + (self.width - 1) / 2.0
            v = self.focal * cam[:, 1] / z + (self.height - 1) / 2.0
        return np.stack([u, v], axis=1), z

    def render_scene(self, client: BulletClient) -> NDArray[np.uint8]:
        """``(H, W, 3)`` uint8 colour image of the PyBullet world (TinyRenderer)."""
        view = client.computeViewMatrix(list(self.position), list(self.target), [0.0, 0.0, 1.0])
        proj = client.computeProjectionMatrixFOV(self.fov_y_deg, self.width / self.height, self.near, self.far)
        _, _, rgba, _, _ = client.getCameraImage(
            self.width,
            self.height,
            viewMatrix=view,
            projectionMatrix=proj,
            renderer=pybullet.ER_TINY_RENDERER,
            flags=pybullet.ER_NO_SEGMENTATION_MASK,
        )
        return np.asarray(rgba, dtype=np.uint8).reshape(self.height, self.width, 4)[..., :3].copy()


def draw_segments(
    image: NDArray[np.uint8],
    camera: ObserverCamera,
    starts: NDArray,
    ends: NDArray,
    color: tuple[int, int, int],
    thickness: int = 1,
) -> None:
    """Draw 3-D segments ``starts[i] -> ends[i]`` (world) into ``image`` in place.

    Segments with an end behind the camera are skipped; pixels outside the image are clipped.
    """
    starts = np.asarray(starts, dtype=np.float64).reshape(-1, 3)
    ends = np.asarray(ends, dtype=np.float64).reshape(-1, 3)
    if len(starts) == 0:
        return
    (uv0, z0), (uv1, z1) = camera.project(starts), camera.project(ends)
    ok = (z0 > camera.near) & (z1 > camera.near) & np.all(np.isfinite(uv0), 1) & np.all(np.isfinite(uv1), 1)
    uv0, uv1 = uv0[ok], uv1[ok]
    if len(uv0) == 0:
        return
    lengths = np.ceil(np.max(np.abs(uv1 - uv0), axis=1)).astype(int) + 1
    lengths = np.minimum(lengths, 4 * (camera.width + camera.height))
    seg = np.repeat(np.arange(len(uv0)), lengths)
    offsets = np.arange(lengths.sum()) - np.repeat(np.cumsum(lengths) - lengths, lengths)
    t = offsets / np.maximum(lengths[seg] - 1, 1)
    pts = uv0[seg] + (uv1[seg] - uv0[seg]) * t[:, None]
    cols, rows = np.round(pts[:, 0]).astype(int), np.round(pts[:, 1]).astype(int)
    h, w = image.shape[:2]
    for dr in range(thickness):
        for dc in range(thickness):
            r, c = rows + dr, cols + dc
            inside = (r >= 0) & (r < h) & (c >= 0) & (c < w)
            image[r[inside], c[inside]] = color


def hand_segments(poses: NDArray[np.float64], hand: HandGeometry) -> tuple[NDArray, NDArray]:
    """World segments of a simple hand outline (palm, two fingers, approach stub) per pose."""
    poses = np.asarray(poses, dtype=np.float64).reshape(-1, 4, 4)
    y = hand.outer_diameter / 2.0 - hand.finger_width / 2.0
    d = hand.hand_depth
    local_starts = np.array([[0, -y, 0], [0, -y, 0], [0, y, 0], [-0.4 * d, 0, 0]], dtype=np.float64)
    local_ends = np.array([[0, y, 0], [d, -y, 0], [d, y, 0], [0, 0, 0]], dtype=np.float64)
    rot, pos = poses[:, :3, :3], poses[:, :3, 3]
    starts = np.einsum("nij,sj->nsi", rot, local_starts) + pos[:, None]
    ends = np.einsum("nij,sj->nsi", rot, local_ends) + pos[:, None]
    return starts.reshape(-1, 3), ends.reshape(-1, 3)


def frustum_segments(
    camera_pose: NDArray[np.float64], fx: float, fy: float, width: int, height: int, depth: float = 0.08
) -> tuple[NDArray, NDArray]:
    """World segments of a camera frustum (apex to the four corners at ``depth``, and the rim)."""
    hx, hy = width / 2.0 / fx * depth, height / 2.0 / fy * depth
    corners_cam = np.array([[-hx, -hy, depth], [hx, -hy, depth], [hx, hy, depth], [-hx, hy, depth]])
    corners = geometry.transform_points(camera_pose, corners_cam)
    apex = np.repeat(camera_pose[:3, 3][None], 4, axis=0)
    rim_end = np.roll(corners, -1, axis=0)
    return np.vstack([apex, corners]), np.vstack([corners, rim_end])


def draw_points(
    image: NDArray[np.uint8], camera: ObserverCamera, points: NDArray, color: tuple[int, int, int], radius: int = 1
) -> None:
    """Draw small squares at world ``points`` (for candidate view positions)."""
    uv, z = camera.project(points)
    ok = (z > camera.near) & np.all(np.isfinite(uv), axis=1)
    h, w = image.shape[:2]
    for dr in range(-radius, radius + 1):
        for dc in range(-radius, radius + 1):
            r = np.round(uv[ok, 1]).astype(int) + dr
            c = np.round(uv[ok, 0]).astype(int) + dc
            inside = (r >= 0) & (r < h) & (c >= 0) & (c < w)
            image[r[inside], c[inside]] = color


def draw_episode(
    observer: ObserverCamera,
    scene,
    hand: HandGeometry,
    intrinsics,
    target_pose: NDArray[np.float64] | None,
    view_positions: NDArray[np.float64] | None,
    last=None,
) -> NDArray[np.uint8]:
    """The env's ``rgb_array`` picture: the scene (table shown), the feasible candidate cameras
    (grey), the last view's frustum (yellow) and detections (green true, red false), the target
    (blue). ``last`` is the last :class:`~vpenv.envs.outcome.ViewOutcome` or ``None``."""
    with scene.table_shown():
        image = observer.render_scene(scene.client)
    if target_pose is None:
        return image
    centre = geometry.grasp_centre(target_pose, hand.hand_depth)
    assert view_positions is not None  # given with a target
    draw_points(image, observer, view_positions, GREY, radius=1)
    if last is not None:
        pose = geometry.look_at(last.camera_position, centre)
        s, e = frustum_segments(pose, intrinsics.fx, intrinsics.fy, intrinsics.width, intrinsics.height)
        draw_segments(image, observer, s, e, YELLOW)
        cands = last.candidates
        if len(cands):
            labels = np.zeros(len(cands), bool) if cands.labels is None else cands.labels
            for mask, color in ((~labels, RED), (labels, GREEN)):
                if mask.any():
                    s, e = hand_segments(cands.poses[mask], hand)
                    draw_segments(image, observer, s, e, color)
    s, e = hand_segments(np.asarray(target_pose)[None], hand)
    draw_segments(image, observer, s, e, BLUE, thickness=2)
    return image


class HumanWindow:
    """The ``human`` render mode: a matplotlib window updated in place."""

    def __init__(self, title: str) -> None:
        self.title = title
        self._figure: Figure | None = None
        self._axes_image: AxesImage | None = None

    def show(self, image: NDArray[np.uint8]) -> None:
        import warnings

        import matplotlib.pyplot as plt

        if self._figure is None or not plt.fignum_exists(self._figure.number):
            self._figure = plt.figure(self.title)
            self._axes_image = self._figure.gca().imshow(image)
            self._figure.gca().set_axis_off()
        else:
            assert self._axes_image is not None  # made with the figure
            self._axes_image.set_data(image)
        with warnings.catch_warnings():
            warnings.filterwarnings("ignore", message=".*non-interactive.*")
            plt.pause(0.001)

    def close(self) -> None:
        figure, self._figure = self._figure, None
        if figure is not None:
            import matplotlib.pyplot as plt

            plt.close(figure)
