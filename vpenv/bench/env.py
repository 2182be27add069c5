"""``python -m vpenv.bench env``: ViewpointGrasp-v0 throughput.

Prints, from one run: episodes per second of one env (reset + one step per episode, random
feasible views) and the same with ``gym.make_vec(..., vectorization_mode="async")`` and
``--workers`` spawned workers (one torch thread each; Gymnasium's next-step autoreset, then
same-step; blocks of ``--block`` episodes of the three alternate, so that drift on a shared
machine falls on all alike), the mean per-stage milliseconds from
``info["timings"]``, the ratio of step time to render time (how much of a step is detection
and labelling rather than rendering), and the gaussian noise model's cost on top of a render.

Before timing, every env preloads its objects (:meth:`ViewpointGraspEnv.preload`: mesh ground
truth, stable poses, shapes and target pools, built or read from disk): the resets timed are
those of a training run that has seen each object once; ``--no-preload`` times them cold.

``--json FILE`` writes, besides the stage times: ``reset_ms``, ``step_ms``, ``render_ms``,
``noise_ms`` (and ``noise_scene_render_ms``, the noise-free render of the scene it is measured
on), ``episodes_per_s`` (1 env), ``async{W}_episodes_per_s``, the ratios ``reset_over_step``,
``step_over_render``, ``noise_over_render`` (over the render of the same scene),
``noise_over_env_render`` (over the env's own ``render_ms``) and ``async{W}_over_1env``; the
same-step autoreset run (``async{W}_same_step_episodes_per_s`` and ``_over_1env``); the
``async{W}_lockstep_bound`` (:func:`lockstep_bound` of one env's episode times: what any vector env
that waits for its slowest sub-env at every step could reach, and the same
``_without_classification`` and ``_without_classification_and_labels``, the reward's mesh labels);
``step_std_ms``; ``images_per_step`` (candidates classified: mean, max, share of steps with
none); ``classification`` (:func:`classification_limits`: images a step, MFLOP each, this CPU's
float32 rate and the floor it gives) with
``step_at_classification_floor_over_render`` and ``step_without_classification_over_render``;
``preload`` (objects, pools built, seconds), and what the run had to work with:
``single_env_cpu_share`` and ``async_worker_cpu_share`` (CPU seconds the env, the workers got per
wall second: at most the machine's CPUs, since the classifier and BLAS may use several threads;
about 1 and ``W`` when they run one) and the load averages before and after (other processes on the
machine slow both measurements; the shares say by how much).
"""

from __future__ import annotations

import argparse
import os
import time

import numpy as np
from numpy.typing import ArrayLike

from vpenv.bench._output import write_figures
from vpenv.commands._args import image_size
from vpenv.machine import machine_facts, machine_summary

NAME = "env"
HELP = "ViewpointGrasp-v0 steps per second (1 env, async make_vec x2) and the step/render time ratio"


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument(
        "--steps",
        type=int,
        default=400,
        help="episodes (one step each) per measurement (default: 400: a step's cost varies several-fold)",
    )
    add_env_arguments(parser)
    parser.add_argument("--workers", type=int, default=2, help="async make_vec workers (default: 2)")
    parser.add_argument(
        "--block",
        type=int,
        default=50,
        help="episodes per block: the single env's and each vector env's blocks alternate (default: 50)",
    )
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument(
        "--no-preload",
        action="store_true",
        help="do not preload the envs' objects before timing (resets then include each object's first-use costs)",
    )
    parser.add_argument("--json", default=None, help="write the figures to this JSON file")


def add_env_arguments(parser: argparse.ArgumentParser) -> None:
    """The env options of this bench and of ``scripts/soak_env.py`` (read by :func:`env_kwargs`)."""
    parser.add_argument("--object-set", default="boxes")
    parser.add_argument("--image-size", default="320x240", help="depth camera WxH (default: 320x240)")
    parser.add_argument("--num-views", type=int, default=32)
    parser.add_argument("--num-samples", type=int, default=200)
    parser.add_argument("--classifier", default=None, help="weights path, 'untrained', or the shipped default")
    parser.add_argument(
        "--precision", default="float32", help="classifier precision: float32 (default), bfloat16 or int8"
    )


def env_kwargs(args: argparse.Namespace) -> dict:
    """``ViewpointGraspEnv`` keyword arguments (training split) from the :func:`add_env_arguments` options."""
    return dict(
        object_set=args.object_set,
        split="train",
        image_size=image_size(args.image_size),
        num_views=args.num_views,
        num_samples=args.num_samples,
        classifier=args.classifier,
        classifier_precision=args.precision,
    )


def _cpu_seconds(pids: list[int]) -> float | None:
    """User + system CPU seconds of processes (Linux ``/proc``; ``None`` elsewhere)."""
    try:
        ticks = os.sysconf("SC_CLK_TCK")
        total = 0
        for pid in pids:
            with open(f"/proc/{pid}/stat") as fh:
                fields = fh.read().rsplit(")", 1)[1].split()
            total += int(fields[11]) + int(fields[12])
        return total / ticks
    except (OSError, ValueError, IndexError, AttributeError):
        return None


def noise_ms(kwargs: dict, repeats: int = 15) -> tuple[float, float]:
    """``(noise ms, render ms)``: the median ms that the gaussian noise model adds to
    ``DepthCamera.render`` at the env's image size, and the median noise-free render of the same
    scene (a box on the table seen from 0.35 m; noise-free and noisy renders alternate)."""
    from vpenv.objects import load_object_set
    from vpenv.sim import CameraIntrinsics, DepthCamera, Scene

    width, height = kwargs["image_size"]
    clean = DepthCamera(CameraIntrinsics(width=width, height=height), noise="none")
    noisy = DepthCamera(CameraIntrinsics(width=width, height=height), noise="gaussian")
    times: dict[str, list[float]] = {"none": [], "gaussian": []}
    with Scene() as scene:
        placed = scene.add_object(load_object_set("boxes")[0], np.random.default_rng(0), stable_pose="most_probable")
        target = placed.mesh_world.centroid
        position = target + 0.35 * np.array([np.sqrt(0.5), 0.0, np.sqrt(0.5)])
        for i in range(repeats + 2):  # two untimed rounds first
            for name, camera in (("none", clean), ("gaussian", noisy)):
                t0 = time.perf_counter()
                camera.render(scene, position, target, rng=np.random.default_rng(i))
                if i >= 2:
                    times[name].append(time.perf_counter() - t0)
    render = float(np.median(times["none"]))
    return 1e3 * (float(np.median(times["gaussian"])) - render), 1e3 * render


def preload_figures(env) -> dict:
    """:meth:`~vpenv.envs.viewpoint_env.ViewpointGraspEnv.preload` ``env``, timed: the objects
    loaded, the target pools built (not read from disk) and the seconds it took."""
    pools = getattr(env.targets, "pools", None)
    before = 0 if pools is None else pools.built
    t0 = time.perf_counter()
    objects = env.preload()
    return {
        "objects": objects,
        "pools_built": 0 if pools is None else pools.built - before,
        "seconds": time.perf_counter() - t0,
    }


def lockstep_bound(episode_s: ArrayLike, workers: int) -> float:
    """How many times one env's episodes per second a vector env of ``workers`` sub-envs that
    step in lockstep can reach at most, when its episodes cost what ``episode_s`` (one env's
    measured reset + step times) holds: ``workers * mean(x) / E[max of workers draws of x]``.

    Each lockstep call waits for the slowest of its sub-envs; the expectation is exact over the
    empirical distribution (no resampling). It gives every worker a core of its own and ignores
    the pipes and the main process, so a real vector env stays below it (and below the number of
    cores).
    """
    x = np.sort(np.asarray(episode_s, dtype=np.float64).reshape(-1))
    if len(x) == 0 or workers < 1 or not np.all(np.isfinite(x)) or x[0] < 0:
        raise ValueError("episode_s must hold finite, non-negative times, and workers must be positive")
    k = np.arange(1, len(x) + 1) / len(x)
    expected_max = float(np.sum(x * (k**workers - (k - 1.0 / len(x)) ** workers)))
    return workers * float(x.mean()) / expected_max if expected_max > 0 else float(workers)


def classification_limits(mean_images: float, channels: int) -> dict[str, float]:
    """The float32 classification floor of a step: ``mean_images`` LeNet passes at this CPU's
    single-thread float32 matrix-product rate, measured now (:func:`~vpenv.bench.detect.measure_conv_throughput`)."""
    from vpenv.bench.detect import lenet_flops, measure_conv_throughput

    measured = measure_conv_throughput(channels)
    flop = sum(lenet_flops(channels).values())
    return {
        "images_per_step": float(mean_images),
        "mflop_per_image": flop / 1e6,
        "float32_matmul_gflops": measured["float32_matmul_gflops"],
        "float32_conv_gflops": measured["float32_conv_gflops"],
        "classification_floor_ms": float(mean_images) * flop / 1e6 / measured["float32_matmul_gflops"],
    }


class _VectorRun:
    """``gym.make_vec(..., "async")`` with ``workers`` spawned workers of one torch thread each,
    in next-step (Gymnasium's default) or same-step autoreset mode, timed in blocks of episodes
    (one view each) so that its blocks can alternate with the single env's."""

    def __init__(self, gym, kwargs: dict, args: argparse.Namespace, same_step: bool, rng) -> None:
        from gymnasium.vector import AutoresetMode

        mode = AutoresetMode.SAME_STEP if same_step else AutoresetMode.NEXT_STEP
        previous = os.environ.get("OMP_NUM_THREADS")
        os.environ["OMP_NUM_THREADS"] = "1"  # the workers, spawned now, inherit it: one torch thread each
        try:
            self.vec = gym.make_vec(
                "ViewpointGrasp-v0",
                num_envs=args.workers,
                vectorization_mode="async",
                vector_kwargs={"context": "spawn", "autoreset_mode": mode},
                **kwargs,
            )
        finally:
            if previous is None:
                os.environ.pop("OMP_NUM_THREADS", None)
            else:
                os.environ["OMP_NUM_THREADS"] = previous
        self.same_step, self.rng, self.workers = same_step, rng, args.workers
        self.pids = [p.pid for p in getattr(self.vec, "processes", [])]
        self.episodes, self.wall = 0, 0.0
        self.cpu: float | None = 0.0
        if not args.no_preload:
            self.vec.call("preload")
        self.obs, _ = self.vec.reset(seed=args.seed)
        self._episode()  # warm-up

    def _episode(self) -> None:
        actions = np.array([int(self.rng.choice(np.flatnonzero(m))) for m in self.obs["action_mask"]])
        self.obs, *_ = self.vec.step(actions)  # one view: every sub-env terminates (max_views=1)
        if not self.same_step:
            self.obs, *_ = self.vec.step(np.zeros(self.workers, dtype=np.int64))  # autoreset step: actions ignored

    def block(self, episodes: int) -> None:
        """Run at least ``episodes`` episodes (whole rounds of ``workers``), timed."""
        rounds = max(1, -(-episodes // self.workers))
        cpu0 = _cpu_seconds(self.pids)
        start = time.perf_counter()
        for _ in range(rounds):
            self._episode()
        self.wall += time.perf_counter() - start
        cpu1 = _cpu_seconds(self.pids)
        self.cpu = None if cpu0 is None or cpu1 is None or self.cpu is None else self.cpu + cpu1 - cpu0
        self.episodes += rounds * self.workers

    @property
    def episodes_per_s(self) -> float:
        return self.episodes / self.wall

    @property
    def cpu_share(self) -> float | None:
        return None if self.cpu is None else self.cpu / self.wall

    def close(self) -> None:
        self.vec.close()


def run(args: argparse.Namespace) -> int:
    import gymnasium as gym
    import torch

    import vpenv  # noqa: F401  (registers the env)
    from vpenv.envs.viewpoint_env import ViewpointGraspEnv

    if args.steps < 1 or args.block < 1 or args.workers < 1:
        raise SystemExit("--steps, --block and --workers must be positive")
    torch.set_num_threads(1)
    kwargs = env_kwargs(args)
    rng = np.random.default_rng(args.seed)
    load_before = os.getloadavg() if hasattr(os, "getloadavg") else None

    env = ViewpointGraspEnv(**kwargs)
    preloaded = None if args.no_preload else preload_figures(env)
    obs, _ = env.reset(seed=args.seed)
    env.step(int(np.flatnonzero(obs["action_mask"])[0]))  # warm-up (classifier, caches)
    channels = getattr(getattr(env.detector, "classifier", None), "channels", None)
    runs: list[_VectorRun] = []
    stages: dict[str, list[float]] = {}
    step_s, reset_s, images = [], [], []
    single_wall = single_cpu = 0.0
    w = args.workers
    try:
        runs = [_VectorRun(gym, kwargs, args, same_step, rng) for same_step in (False, True)]
        # Blocks of each alternate, so that the machine's drift (other tenants, clocks) falls on
        # all three alike: the ratios compare like with like.
        for start_episode in range(0, args.steps, args.block):
            start, cpu_start = time.perf_counter(), time.process_time()
            for i in range(start_episode, min(args.steps, start_episode + args.block)):
                t0 = time.perf_counter()
                obs, _ = env.reset(seed=args.seed + 1 + i)
                t1 = time.perf_counter()
                _, _, _, _, info = env.step(int(rng.choice(np.flatnonzero(obs["action_mask"]))))
                t2 = time.perf_counter()
                reset_s.append(t1 - t0)
                step_s.append(t2 - t1)
                images.append(info["detections"])  # the detector images and classifies the kept candidates
                for k in set(stages) | set(info["timings"]):
                    stages.setdefault(k, [0.0] * i).append(info["timings"].get(k, 0.0))
            single_wall += time.perf_counter() - start
            single_cpu += time.process_time() - cpu_start
            for run_ in runs:
                run_.block(min(args.block, args.steps - start_episode))
    finally:
        env.close()
        for run_ in runs:
            run_.close()
    async_per_s, same_per_s = (run_.episodes_per_s for run_ in runs)
    worker_share = runs[0].cpu_share
    noise, noise_render = noise_ms(kwargs)
    load_after = os.getloadavg() if hasattr(os, "getloadavg") else None

    mean_stage = {k: float(np.mean(v)) for k, v in stages.items()}
    episodes_per_s = args.steps / single_wall
    episode_s = np.asarray(reset_s) + np.asarray(step_s)
    classification_s = 1e-3 * np.asarray(stages.get("classification", [0.0] * args.steps))
    labels_s = 1e-3 * np.asarray(stages.get("ground_truth", [0.0] * args.steps))  # the reward's mesh labels
    float32 = channels is not None and args.precision == "float32"  # the floor is float32's
    limits = classification_limits(float(np.mean(images)), channels) if float32 and channels is not None else None
    render = mean_stage["render"]
    figures = {
        "config": {**kwargs, "steps": args.steps, "workers": w, "torch_threads": 1},
        "reset_ms": 1e3 * float(np.mean(reset_s)),
        "step_ms": 1e3 * float(np.mean(step_s)),
        "step_std_ms": 1e3 * float(np.std(step_s)),
        "images_per_step": {
            "mean": float(np.mean(images)),
            "max": int(np.max(images)),
            "share_of_steps_with_none": float(np.mean(np.asarray(images) == 0)),
        },
        "render_ms": render,
        "noise_ms": noise,
        "noise_scene_render_ms": noise_render,
        "noise_over_render": noise / noise_render,
        "noise_over_env_render": noise / render,
        "reset_over_step": float(np.mean(reset_s) / np.mean(step_s)),
        "preload": preloaded,
        "episodes_per_s": episodes_per_s,
        f"async{w}_episodes_per_s": async_per_s,
        f"async{w}_same_step_episodes_per_s": same_per_s,
        "step_over_render": mean_stage["total"] / render,
        f"async{w}_over_1env": async_per_s / episodes_per_s,
        f"async{w}_same_step_over_1env": same_per_s / episodes_per_s,
        f"async{w}_lockstep_bound": lockstep_bound(episode_s, w),
        f"async{w}_lockstep_bound_without_classification": lockstep_bound(episode_s - classification_s, w),
        f"async{w}_lockstep_bound_without_classification_and_labels": lockstep_bound(
            episode_s - classification_s - labels_s, w
        ),
        "step_without_classification_over_render": (mean_stage["total"] - mean_stage.get("classification", 0.0))
        / render,
        "classification": limits,
        "step_at_classification_floor_over_render": None
        if limits is None
        else (mean_stage["total"] - mean_stage.get("classification", 0.0) + limits["classification_floor_ms"]) / render,
        "single_env_cpu_share": single_cpu / single_wall,
        "async_worker_cpu_share": worker_share,
        "machine": machine_facts(),
        "load_average_before": load_before,
        "load_average_after": load_after,
        "stage_ms": mean_stage,
        # the names of the first version of this bench
        "single_env_episodes_per_s": episodes_per_s,
        "single_env_steps_per_s_step_only": 1.0 / float(np.mean(step_s)),
        "mean_step_ms": 1e3 * float(np.mean(step_s)),
        "mean_reset_ms": 1e3 * float(np.mean(reset_s)),
        "async_vec_episodes_per_s": async_per_s,
    }
    _print_figures(figures, w)
    if args.json:
        write_figures(args.json, figures)
    return 0


def _print_figures(figures: dict, w: int) -> None:
    print(f"config: {figures['config']}")
    print(
        f"1 env: {figures['episodes_per_s']:.2f} episodes/s (reset + step); "
        f"step alone {figures['step_ms']:.1f} ms (std {figures['step_std_ms']:.1f}; "
        f"{figures['single_env_steps_per_s_step_only']:.2f} steps/s), reset {figures['reset_ms']:.1f} ms"
    )
    share = figures["async_worker_cpu_share"]
    got = (
        ""
        if share is None
        else f", the workers got {share:.2f} CPUs (one env got {figures['single_env_cpu_share']:.2f})"
    )
    print(
        f"make_vec async x{w} (spawn), next-step autoreset: {figures[f'async{w}_episodes_per_s']:.2f} episodes/s, "
        f"{figures[f'async{w}_over_1env']:.2f}x one env{got}"
    )
    print(
        f"make_vec async x{w}, same-step autoreset: {figures[f'async{w}_same_step_episodes_per_s']:.2f} episodes/s, "
        f"{figures[f'async{w}_same_step_over_1env']:.2f}x one env"
    )
    print(
        f"lockstep bound for x{w} (one env's episode times, a core per worker, no transfer costs): {figures[f'async{w}_lockstep_bound']:.2f}x;"
        f" with classification free: {figures[f'async{w}_lockstep_bound_without_classification']:.2f}x,"
        f" with the mesh labels free too: {figures[f'async{w}_lockstep_bound_without_classification_and_labels']:.2f}x"
    )
    counts = figures["images_per_step"]
    print(
        f"candidates classified a step: mean {counts['mean']:.1f}, max {counts['max']}, "
        f"none in {100 * counts['share_of_steps_with_none']:.0f} % of steps"
    )
    print("stage ms (mean over steps): " + ", ".join(f"{k} {v:.1f}" for k, v in figures["stage_ms"].items()))
    print(
        f"step time / render time: {figures['step_over_render']:.2f} "
        f"(without classification {figures['step_without_classification_over_render']:.2f})"
    )
    limits = figures["classification"]
    if limits is not None:
        print(
            f"classification floor: {limits['images_per_step']:.1f} images a step x {limits['mflop_per_image']:.1f} MFLOP "
            f"at {limits['float32_matmul_gflops']:.0f} GFLOP/s (float32 matrix product, one thread) = "
            f"{limits['classification_floor_ms']:.2f} ms; the step with it: "
            f"{figures['step_at_classification_floor_over_render']:.2f} renders"
        )
    print(
        f"gaussian noise on top of a render: {figures['noise_ms']:.2f} ms, {figures['noise_over_render']:.2f}x the "
        f"noise-free render of that scene ({figures['noise_scene_render_ms']:.2f} ms), "
        f"{figures['noise_over_env_render']:.2f}x the env's render"
    )
    print(f"reset / step: {figures['reset_over_step']:.2f}")
    preloaded = figures["preload"]
    if preloaded is not None:
        print(
            f"preloaded before timing: {preloaded['objects']} objects in {preloaded['seconds']:.1f} s "
            f"({preloaded['pools_built']} target pools built, the rest read from disk)"
        )
    load_before, load_after = figures["load_average_before"], figures["load_average_after"]
    if load_before is not None and load_after is not None:
        print(f"load average (1 min) before / after: {load_before[0]:.2f} / {load_after[0]:.2f}")
    print(f"machine: {machine_summary(figures['machine'])}")
