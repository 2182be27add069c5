"""``vpenv render --scene pile|packed``: a clutter pile beside the Panda, and its wrist camera's view.

A round of :class:`vpenv.sim.pile.Pile` (10 objects from the pool, seeded by ``--seed``) is poured
(or packed) on the table with the arm at the table's -x edge. The wrist camera takes the highest
view of the pile that the arm reaches (0.45 m from the pile's centre, or ``--camera``), and the
picture shows, left, an observer's colour view of the table, the pile and the arm holding the
camera there (its frustum in yellow) and, right, the wrist camera's depth image (arm hidden).
"""

from __future__ import annotations

import argparse
from typing import Any

import numpy as np

#: Observer camera of the picture: the arm's base, the pile and the arm raised over it all in view.
OBSERVER: dict[str, Any] = {"position": (0.85, -1.05, 0.95), "target": (-0.12, 0.0, 0.18), "fov_y_deg": 48.0}
#: Object colours in the observer's picture (matplotlib's tab10).
PALETTE = (
    (0.12, 0.47, 0.71),
    (1.0, 0.5, 0.05),
    (0.17, 0.63, 0.17),
    (0.84, 0.15, 0.16),
    (0.58, 0.4, 0.74),
    (0.55, 0.34, 0.29),
    (0.89, 0.47, 0.76),
    (0.5, 0.5, 0.5),
    (0.74, 0.74, 0.13),
    (0.09, 0.75, 0.81),
)
#: Distance of the wrist camera from the pile's centre when ``--camera`` is not given (m).
VIEW_DISTANCE = 0.45


def _wrist_view(reach, centre: np.ndarray, position: np.ndarray | None):
    """``(camera position, reach answer)``: the given position, or the highest reachable view."""
    from vpenv.geometry import fibonacci_hemisphere

    if position is not None:
        return position, reach.view(position, centre, rolls=4)
    positions = centre + VIEW_DISTANCE * fibonacci_hemisphere(64, np.deg2rad(30.0))
    for candidate in positions[np.argsort(-positions[:, 2])]:
        answer = reach.view(candidate, centre, rolls=4)
        if answer.reachable:
            return candidate, answer
    return positions[0], reach.view(positions[0], centre, rolls=4)


def _figure(colour: np.ndarray, depth, title: str, out) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, axes = plt.subplots(1, 2, figsize=(13, 5.0), gridspec_kw={"width_ratios": [1.25, 1.0]})
    axes[0].imshow(colour)
    axes[0].set_title("observer: table, pile, Panda holding the wrist camera (frustum yellow)")
    cmap = plt.get_cmap("viridis").with_extremes(bad="0.85")
    shown = axes[1].imshow(np.ma.masked_invalid(depth.depth), cmap=cmap)
    axes[1].set_title("wrist camera depth (m), arm hidden; grey = no reading")
    fig.colorbar(shown, ax=axes[1], fraction=0.046, pad=0.04)
    for ax in axes:
        ax.set_xticks([])
        ax.set_yticks([])
    fig.suptitle(title, fontsize=10)
    fig.tight_layout()
    out.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(out, dpi=110)
    plt.close(fig)


def run_pile(args: argparse.Namespace) -> int:
    from vpenv.envs.rendering import YELLOW, ObserverCamera, draw_segments, frustum_segments
    from vpenv.robot import PandaArm, Reachability
    from vpenv.sim import CameraIntrinsics, DepthCamera, Scene
    from vpenv.sim.pile import Pile, PileParams

    if args.object is not None:
        raise SystemExit("--object names one object; a pile draws its objects from the set (leave --object out)")
    split = None if args.split == "all" else args.split
    params = PileParams(layout=args.scene)
    intrinsics = CameraIntrinsics(width=args.width, height=args.height)
    observer = ObserverCamera(width=args.width, height=args.height, **OBSERVER)
    with Scene() as scene:
        arm = PandaArm(scene, intrinsics=intrinsics)
        try:
            pile = Pile(scene, args.object_set, params, split=split, object_seed=args.seed)
        except ValueError as exc:
            raise SystemExit(str(exc)) from None
        record = pile.pour(args.seed)
        pile.close()  # its physics world; the settled objects stay in the scene
        for i, placed in enumerate(record.objects):  # one colour per object (a render-only change)
            scene.client.changeVisualShape(placed.body_id, -1, rgbaColor=[*PALETTE[i % len(PALETTE)], 1.0])
        centre = np.mean([o.mesh_world.bounds.mean(axis=0) for o in record.objects], axis=0)
        position, answer = _wrist_view(Reachability(arm), centre, args.camera)
        with arm.hidden():
            depth = DepthCamera(intrinsics, noise=args.noise).render(
                scene, position, centre, rng=np.random.default_rng(args.seed)
            )
        if answer.reachable:
            arm.set_joints(answer.joints)
        with scene.table_shown():
            colour = observer.render_scene(scene.client)
        camera_pose = arm.camera_pose(answer.joints) if answer.reachable else depth.pose
        s, e = frustum_segments(camera_pose, intrinsics.fx, intrinsics.fy, intrinsics.width, intrinsics.height, 0.12)
        draw_segments(colour, observer, s, e, YELLOW, thickness=2)
    reach_text = "reached by the arm" if answer.reachable else f"NOT reachable ({answer.reason}); arm at ready"
    title = (
        f"{args.scene} of {len(record.objects)} (seed {args.seed}), settled in {record.settle_time:.2f} s simulated; "
        f"wrist camera at {np.round(position, 2).tolist()}, {reach_text}"
    )
    _figure(colour, depth, title, args.out)
    if args.npz is not None:
        args.npz.parent.mkdir(parents=True, exist_ok=True)
        np.savez_compressed(args.npz, depth=depth.depth, pose=depth.pose, K=intrinsics.matrix, poses=record.poses())
    names = ", ".join(o.model.name for o in record.objects)
    print(f"pile        {args.scene}, seed {args.seed}: {len(record.objects)} objects ({names})")
    print(
        f"physics     pour {record.pour_time:.2f} s + settle {record.settle_time:.2f} s simulated "
        f"({record.seconds:.2f} s wall), deepest contact {1e3 * record.max_penetration:.1f} mm; "
        f"re-dropped {record.redropped or 'none'}, left out {record.removed or 'none'}"
    )
    print(f"wrist view  at {np.round(position, 3).tolist()} looking at {np.round(centre, 3).tolist()}: {reach_text}")
    print(f"depth       {int(np.isfinite(depth.depth).sum())} valid pixels of {args.width * args.height}")
    print(f"saved       {args.out}" + (f" and {args.npz}" if args.npz else ""))
    return 0
