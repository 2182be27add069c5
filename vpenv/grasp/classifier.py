"""GPD's LeNet grasp classifier in torch, with a safe weights format.

Network (GPD): conv 20@5x5, max-pool 2, conv 50@5x5, max-pool 2, fc 500, ReLU, fc 2. The score
of a grasp is ``logit[1] - logit[0]`` (GPD's convention: > 0 means "grasp"); its sigmoid is the
probability of the positive class under the two-way softmax.

Weights files are ``torch.save`` of a plain dict: ``{"format": "vpenv-lenet", "version": 1,
"channels": C, "image_size": S, "mean": float, "std": float, "dtype": "int8"|"float16"|"float32",
"state_dict": {name: tensor}, "scales": {name: tensor}, "meta": {str: str|int|float},
"activation_ranges": {layer: [min, max]} (optional, for int8 inference)}``, read
back with ``torch.load(weights_only=True)`` so no code can run on loading. To keep the shipped
files at a few MB (fc1 alone is 7200 x 500), weights may be stored in float16, or as int8 with one
float32 scale per output unit for every weight matrix (biases stay float16); they are restored to
float32 on loading. Metrics on a card are always measured with the stored (restored) weights.

Inference runs on a frozen copy built by :mod:`vpenv.grasp.inference` in the chosen precision
(float32, bfloat16 or int8); int8 needs the activation ranges measured on training images
(:meth:`GraspClassifier.calibrate`), which the weights file keeps.
"""

from __future__ import annotations

import json
import os
from collections.abc import Callable
from importlib import resources
from pathlib import Path
from typing import Any

import numpy as np
import torch
from numpy.typing import NDArray
from torch import nn

from vpenv.grasp.inference import (
    build_inference_net,
    check_activation_ranges,
    measure_activation_ranges,
    to_pixels,
    torch_threads,
)
from vpenv.grasp.precisions import PRECISION_NAMES

FORMAT_NAME = "vpenv-lenet"
FORMAT_VERSION = 1
#: Channel variants for which a default classifier may ship, best first.
DEFAULT_PREFERENCE = (15, 12, 3)
#: How a weights file may store its tensors.
STORAGE_DTYPES = ("int8", "float16", "float32")
#: The JSON card that sits beside the weights files (``vpenv.training.cards`` writes it).
CARD_FILE = "classifier.json"


def weights_file_name(channels: int | str) -> str:
    """The weights file of one channel variant: ``classifier_{C}ch.pt``."""
    return f"classifier_{channels}ch.pt"


class LeNet(nn.Module):
    """LeNet as in GPD: conv 20@5x5, pool 2, conv 50@5x5, pool 2, fc 500, ReLU, fc 2."""

    def __init__(self, channels: int = 15, image_size: int = 60) -> None:
        super().__init__()
        if channels < 1:
            raise ValueError(f"channels must be positive, got {channels}")
        side = ((image_size - 4) // 2 - 4) // 2
        if side < 1:
            raise ValueError(f"image_size {image_size} is too small for LeNet (needs >= 16)")
        self.channels = channels
        self.image_size = image_size
        self.conv1 = nn.Conv2d(channels, 20, 5)
        self.conv2 = nn.Conv2d(20, 50, 5)
        self.fc1 = nn.Linear(50 * side * side, 500)
        self.fc2 = nn.Linear(500, 2)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        x = nn.functional.max_pool2d(self.conv1(x), 2)
        x = nn.functional.max_pool2d(self.conv2(x), 2)
        x = torch.relu(self.fc1(torch.flatten(x, 1)))
        return self.fc2(x)


def check_threads(threads: Any) -> int | None:
    """``threads`` as a positive int, or ``None``; a clear ``ValueError`` otherwise."""
    if threads is None:
        return None
    if isinstance(threads, bool) or not isinstance(threads, (int, np.integer)) or threads < 1:
        raise ValueError(f"torch threads must be a positive integer or None, got {threads!r}")
    return int(threads)


def _resolve_device(device: str | torch.device | None) -> torch.device:
    if device is None or device == "cpu":
        return torch.device("cpu")
    if device == "auto":
        return torch.device("cuda" if torch.cuda.is_available() else "cpu")
    dev = torch.device(device)
    if dev.type == "cuda" and not torch.cuda.is_available():
        raise ValueError(f"device {device!r} requested but CUDA is not available")
    return dev


class GraspClassifier:
    """A LeNet with its input normalisation; batched, device-agnostic inference.

    Args:
        net: the network (its ``channels``/``image_size`` define the accepted input).
        mean, std: images are fed as ``(uint8 / 255 - mean) / std``.
        device: ``"cpu"`` (default), ``"cuda"``, ``"auto"`` (CUDA when present) or a torch device.
        batch_size: images per forward pass (64 suits one CPU thread best).
        meta: free-form provenance (training command, seed, metrics) kept with the weights.
        precision: ``"float32"`` (default), ``"bfloat16"`` (about 2x faster on CPUs with
            AVX512-BF16 and on GPUs) or ``"int8"`` (CPU only, about 2x faster again; needs
            ``activation_ranges``). The card gives held-out accuracy for each.
        activation_ranges: ``{layer: [min, max]}`` for int8 inference (see :meth:`calibrate`).
        threads: torch intra-op threads for inference (set for each call, then restored), or
            ``None`` to use the process's setting. Scores depend on the thread count; one
            thread is what evaluation workers use, and suits several envs sharing the CPUs.

    Inference runs on a frozen channels-last copy with the input normalisation folded into the
    first layer (:mod:`vpenv.grasp.inference`).
    """

    def __init__(
        self,
        net: LeNet,
        mean: float = 0.0,
        std: float = 1.0,
        device: str | torch.device | None = "cpu",
        batch_size: int = 64,
        meta: dict[str, Any] | None = None,
        precision: str = "float32",
        activation_ranges: dict[str, list[float]] | None = None,
        threads: int | None = None,
    ) -> None:
        if precision not in PRECISION_NAMES:
            raise ValueError(f"precision must be one of {PRECISION_NAMES}, got {precision!r}")
        if not std > 0:
            raise ValueError(f"std must be positive, got {std}")
        if batch_size < 1:
            raise ValueError(f"batch_size must be positive, got {batch_size}")
        self.threads = check_threads(threads)
        self.device = _resolve_device(device)
        self.net = net.to(self.device).eval()
        self.precision = precision
        self._inference_net: nn.Module | None = None
        self.mean = float(mean)
        self.std = float(std)
        self.batch_size = int(batch_size)
        self.meta = dict(meta or {})
        self.activation_ranges = None if activation_ranges is None else check_activation_ranges(activation_ranges)
        if precision == "int8":
            self.inference_net()  # fail now, not at the first batch, if int8 cannot run

    @property
    def channels(self) -> int:
        return self.net.channels

    @property
    def image_size(self) -> int:
        return self.net.image_size

    def to(self, device: str | torch.device) -> GraspClassifier:
        """Move to another device (returns self)."""
        self.device = _resolve_device(device)
        self.net.to(self.device)
        self._inference_net = None
        return self

    def inference_net(self) -> nn.Module:
        """The frozen inference copy (channels-last, normalisation folded, ``precision``).

        Rebuilt by :meth:`refresh` (call it after changing ``net``'s weights in place).
        """
        if self._inference_net is None:
            self._inference_net = build_inference_net(
                self.net, self.mean, self.std, self.precision, self.device, self.activation_ranges
            )
        return self._inference_net

    def calibrate(self, images: NDArray | torch.Tensor, batch_size: int = 256) -> dict[str, list[float]]:
        """Measure and keep the activation ranges int8 inference needs, on ``images`` (raw
        ``(N, C, S, S)`` pixel values, e.g. a seeded sample of training images)."""
        self._check_shape(images)
        batches = (images[start : start + batch_size] for start in range(0, len(images), batch_size))
        self.activation_ranges = measure_activation_ranges(self.net, self.mean, self.std, batches, self.device)
        self._inference_net = None
        return self.activation_ranges

    def refresh(self) -> None:
        """Forget the cached inference copy (after training steps or loading weights)."""
        self._inference_net = None

    def _check_shape(self, images: NDArray | torch.Tensor) -> None:
        shape = tuple(images.shape)
        expected = (self.channels, self.image_size, self.image_size)
        if len(shape) != 4 or shape[1:] != expected:
            raise ValueError(f"expected images of shape (N, {expected[0]}, {expected[1]}, {expected[2]}), got {shape}")

    def prepare(self, images: NDArray | torch.Tensor) -> torch.Tensor:
        """Check and normalise a batch ``(N, C, S, S)`` (uint8 or float in [0, 255])."""
        self._check_shape(images)
        tensor = torch.as_tensor(images)
        tensor = tensor.to(self.device, non_blocking=True).float()
        return (tensor / 255.0 - self.mean) / self.std

    def logits(self, images: NDArray | torch.Tensor) -> NDArray[np.float32]:
        """Raw logits ``(N, 2)``, computed in batches of ``batch_size``."""
        self._check_shape(images)
        n = int(images.shape[0])
        if n == 0:
            return np.zeros((0, 2), dtype=np.float32)
        out = []
        net = self.inference_net()
        with torch.inference_mode(), torch_threads(self.threads):
            for start in range(0, n, self.batch_size):
                batch = to_pixels(images[start : start + self.batch_size], self.precision, self.device)
                out.append(net(batch).float().cpu())
        return torch.cat(out).numpy()

    def scores(self, images: NDArray | torch.Tensor) -> NDArray[np.float32]:
        """Scores ``logit[1] - logit[0]`` ``(N,)``: > 0 means the network calls it a grasp."""
        logits = self.logits(images)
        return logits[:, 1] - logits[:, 0]

    def probabilities(self, images: NDArray | torch.Tensor) -> NDArray[np.float32]:
        """Probability of the grasp class, ``sigmoid(score)`` (= softmax of the logits)."""
        return (1.0 / (1.0 + np.exp(-self.scores(images).astype(np.float64)))).astype(np.float32)

    # ------------------------------------------------------------------ persistence
    def state(self, dtype: str = "int8") -> dict[str, Any]:
        """The plain dict written by :meth:`save` (``dtype``: int8, float16 or float32)."""
        if dtype not in STORAGE_DTYPES:
            raise ValueError(f"weights dtype must be one of {STORAGE_DTYPES}, got {dtype!r}")
        weights: dict[str, torch.Tensor] = {}
        scales: dict[str, torch.Tensor] = {}
        for name, value in self.net.state_dict().items():
            value = value.detach().to("cpu", torch.float32)
            if dtype == "int8" and value.ndim >= 2:
                scale = value.reshape(len(value), -1).abs().amax(dim=1).clamp_min(1e-12) / 127.0
                shaped = scale.reshape((-1,) + (1,) * (value.ndim - 1))
                weights[name] = torch.round(value / shaped).clamp(-127, 127).to(torch.int8)
                scales[name] = scale.clone()
            elif dtype == "float32":
                weights[name] = value.clone()
            else:
                weights[name] = value.to(torch.float16)
        return {
            "format": FORMAT_NAME,
            "version": FORMAT_VERSION,
            "channels": int(self.channels),
            "image_size": int(self.image_size),
            "mean": self.mean,
            "std": self.std,
            "dtype": dtype,
            "state_dict": weights,
            "scales": scales,
            "meta": json.loads(json.dumps(self.meta)),
            "activation_ranges": None
            if self.activation_ranges is None
            else {k: list(v) for k, v in self.activation_ranges.items()},
        }

    def save(self, path: str | os.PathLike, dtype: str = "int8") -> Path:
        """Write the weights file (int8 matrices by default, see module doc); returns its path."""
        path = Path(path)
        path.parent.mkdir(parents=True, exist_ok=True)
        torch.save(self.state(dtype), path)
        return path

    @classmethod
    def load(
        cls,
        path: str | os.PathLike,
        channels: int | None = None,
        image_size: int | None = None,
        device: str | torch.device | None = "cpu",
        batch_size: int = 64,
        precision: str = "float32",
    ) -> GraspClassifier:
        """Read a weights file with ``torch.load(weights_only=True)``, checking every field of the
        dict :meth:`state` makes.

        Raises:
            ValueError: naming the file, if it is missing, truncated, corrupt, of another
                format, or does not match the requested ``channels``/``image_size``.
        """
        path = Path(path)
        if not path.is_file():
            raise ValueError(f"{path}: classifier weights file not found")
        try:
            state = torch.load(path, map_location="cpu", weights_only=True)
        except Exception as exc:  # torch raises RuntimeError/UnpicklingError/EOFError/... on bad files
            raise ValueError(f"{path}: cannot read classifier weights (corrupt or truncated file: {exc})") from exc

        def fail(problem: str) -> ValueError:
            return ValueError(f"{path}: {problem}")

        net, mean, std, ranges = _restore(state, fail, channels, image_size)
        meta = state.get("meta") or {}
        try:
            return cls(
                net, mean, std, device, batch_size, meta=dict(meta), precision=precision, activation_ranges=ranges
            )
        except ValueError as exc:
            raise fail(str(exc)) from exc


def default_weights_path(channels: int) -> Path:
    """Path of the shipped weights for a channel variant (may not exist)."""
    return Path(str(resources.files("vpenv") / "assets" / weights_file_name(channels)))


def _restore(
    state: Any, fail: Callable[[str], ValueError], channels: int | None, image_size: int | None
) -> tuple[LeNet, float, float, dict[str, list[float]] | None]:
    """The network (weights restored to float32), normalisation and activation ranges of a
    weights file's dict, every field checked (``fail(problem)`` is raised for the first bad one)."""
    if not isinstance(state, dict):
        raise fail(f"not a vpenv classifier file (top level is {type(state).__name__}, expected dict)")
    if state.get("format") != FORMAT_NAME:
        raise fail(f"not a vpenv classifier file (format {state.get('format')!r}, expected {FORMAT_NAME!r})")
    if state.get("version") != FORMAT_VERSION:
        raise fail(f"unsupported weights version {state.get('version')!r} (this vpenv reads {FORMAT_VERSION})")
    for key in ("channels", "image_size", "mean", "std", "state_dict"):
        if key not in state:
            raise fail(f"missing field {key!r}")
    file_channels, file_size = state["channels"], state["image_size"]
    if not isinstance(file_channels, int) or not isinstance(file_size, int):
        raise fail("channels and image_size must be integers")
    if channels is not None and file_channels != channels:
        raise fail(f"channel mismatch: file has {file_channels}-channel weights, {channels} requested")
    if image_size is not None and file_size != image_size:
        raise fail(f"image size mismatch: file has {file_size}x{file_size} weights, {image_size} requested")
    try:
        net = LeNet(file_channels, file_size)
    except ValueError as exc:
        raise fail(str(exc)) from exc
    weights = state["state_dict"]
    if not isinstance(weights, dict):
        raise fail("state_dict is not a dict")
    expected = net.state_dict()
    missing = sorted(set(expected) - set(weights))
    extra = sorted(set(weights) - set(expected))
    if missing or extra:
        raise fail(f"weights do not match LeNet (missing {missing}, unexpected {extra})")
    scales = state.get("scales") or {}
    if not isinstance(scales, dict):
        raise fail("scales is not a dict")
    restored: dict[str, torch.Tensor] = {}
    for name, ref in expected.items():
        value = weights[name]
        if not isinstance(value, torch.Tensor):
            raise fail(f"weight {name!r} is not a tensor")
        if tuple(value.shape) != tuple(ref.shape):
            raise fail(f"weight {name!r} has shape {tuple(value.shape)}, expected {tuple(ref.shape)}")
        if value.dtype == torch.int8:
            scale = scales.get(name)
            if not isinstance(scale, torch.Tensor) or tuple(scale.shape) != (len(value),):
                raise fail(f"int8 weight {name!r} has no valid per-row scale")
            value = value.float() * scale.float().reshape((-1,) + (1,) * (value.ndim - 1))
        elif value.dtype not in (torch.float16, torch.float32):
            raise fail(f"weight {name!r} has unsupported dtype {value.dtype}")
        value = value.float()
        if not torch.isfinite(value).all():
            raise fail(f"weight {name!r} holds non-finite values")
        restored[name] = value
    net.load_state_dict(restored)
    ranges = state.get("activation_ranges")
    if ranges is not None:
        try:
            ranges = check_activation_ranges(ranges)
        except ValueError as exc:
            raise fail(str(exc)) from exc
    try:
        mean, std = float(state["mean"]), float(state["std"])
        if not (np.isfinite(mean) and std > 0 and np.isfinite(std)):
            raise ValueError(f"mean {mean}, std {std}")
    except (TypeError, ValueError) as exc:
        raise fail(f"bad normalisation: {exc}") from exc
    return net, mean, std, ranges


def default_channels() -> int:
    """Channel variant the default detector uses (the card's ``default_channels``)."""
    card = Path(str(resources.files("vpenv") / "assets" / CARD_FILE))
    if card.is_file():
        value = json.loads(card.read_text()).get("default_channels")
        if value in DEFAULT_PREFERENCE:
            return int(value)
    for channels in DEFAULT_PREFERENCE:
        if default_weights_path(channels).is_file():
            return channels
    raise ValueError("no shipped classifier weights found in vpenv/assets (classifier_*ch.pt)")


def load_default_classifier(
    channels: int | None = None,
    device: str | torch.device | None = "cpu",
    batch_size: int = 64,
    precision: str = "float32",
) -> GraspClassifier:
    """The shipped classifier (``vpenv/assets/classifier_{C}ch.pt``); ``channels=None`` = default."""
    channels = default_channels() if channels is None else channels
    if channels not in DEFAULT_PREFERENCE:
        raise ValueError(f"channels must be one of {DEFAULT_PREFERENCE}, got {channels!r}")
    return GraspClassifier.load(
        default_weights_path(channels), channels=channels, device=device, batch_size=batch_size, precision=precision
    )
