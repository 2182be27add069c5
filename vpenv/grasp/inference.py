"""Fast inference copies of a trained LeNet: float32, bfloat16 and int8 (CPU).

Every copy takes raw pixel values (``0..255``, the grasp images' uint8 values) in channels-last
layout: the input normalisation ``(x / 255 - mean) / std`` is folded into the first
convolution's weights and bias (:func:`fold_normalisation`), so no normalised copy of the
batch is ever made. The copies are frozen; the training network is left untouched.

* ``float32``: the same arithmetic as the training network up to float rounding (scores agree
  to ~1e-4).
* ``bfloat16``: weights and activations in bfloat16 (AVX512-BF16 CPUs and GPUs run it about 2x
  faster than float32; scores differ by ~1e-1 on large scores).
* ``int8``: the convolutions and the first fully connected layer in int8 (torch's quantized CPU
  kernels, per-output-channel 7-bit weight scales (:data:`WEIGHT_LEVELS`: no 16-bit sum clips
  on CPUs without VNNI), one scale per activation). The input needs no
  calibration (pixel values are integers, scale 1); the activation scales come from the
  ``activation_ranges`` measured on training images (:func:`measure_activation_ranges`) and
  stored in the weights file. The last layer (500 -> 2) runs in float32 so scores are not
  clipped to a calibrated range. About 2x faster than bfloat16 on CPUs with VNNI.
"""

from __future__ import annotations

import copy
import math
import warnings
from collections.abc import Iterable, Iterator, Mapping
from contextlib import contextmanager
from typing import TYPE_CHECKING

import numpy as np
import torch
from torch import nn

from vpenv.grasp.precisions import PRECISION_NAMES

if TYPE_CHECKING:
    from vpenv.grasp.classifier import LeNet

#: The float precisions' dtypes, and the layers whose output range the int8 copy needs.
FLOAT_DTYPES = {"float32": torch.float32, "bfloat16": torch.bfloat16}
CALIBRATED_LAYERS = ("conv1", "conv2", "fc1")


def fold_normalisation(net: LeNet, mean: float, std: float) -> LeNet:
    """A float32 copy of ``net`` whose ``conv1`` takes raw pixels ``0..255`` instead of
    ``(x / 255 - mean) / std`` (``w' = w / (255 std)``, ``b' = b - (mean / std) sum(w)``)."""
    folded = copy.deepcopy(net).float().eval()
    with torch.no_grad():
        weight = folded.conv1.weight
        assert folded.conv1.bias is not None  # LeNet's convolutions have biases
        folded.conv1.bias -= (mean / std) * weight.sum(dim=(1, 2, 3))
        weight /= 255.0 * std
    return folded


def _layer_outputs(net: LeNet, x: torch.Tensor) -> dict[str, torch.Tensor]:
    """Outputs of the calibrated layers of a LeNet (conv outputs before pooling, fc1 after ReLU)."""
    conv1 = net.conv1(x)
    conv2 = net.conv2(nn.functional.max_pool2d(conv1, 2))
    fc1 = torch.relu(net.fc1(torch.flatten(nn.functional.max_pool2d(conv2, 2), 1)))
    return {"conv1": conv1, "conv2": conv2, "fc1": fc1}


def measure_activation_ranges(
    net: LeNet,
    mean: float,
    std: float,
    batches: Iterable[np.ndarray | torch.Tensor],
    device: torch.device | str = "cpu",
) -> dict[str, list[float]]:
    """``{layer: [min, max]}`` of the calibrated layers' outputs over ``batches`` of raw images.

    Ranges always include 0 (the quantised zero point must be representable).
    """
    folded = fold_normalisation(net, mean, std)
    lo = {name: 0.0 for name in CALIBRATED_LAYERS}
    hi = {name: 0.0 for name in CALIBRATED_LAYERS}
    seen = 0
    with torch.inference_mode():
        for batch in batches:
            x = torch.as_tensor(batch).to(device).float()
            if len(x) == 0:
                continue
            seen += len(x)
            for name, value in _layer_outputs(folded, x).items():
                low, high = torch.aminmax(value)
                lo[name] = min(lo[name], float(low))
                hi[name] = max(hi[name], float(high))
    if seen == 0:
        raise ValueError("no calibration images")
    return {name: [lo[name], hi[name]] for name in CALIBRATED_LAYERS}


def check_activation_ranges(ranges: object) -> dict[str, list[float]]:
    """Validate ``{layer: [lo, hi]}`` (finite, ``lo <= 0 < hi``); returns a clean copy."""
    if not isinstance(ranges, Mapping):
        raise ValueError(f"activation_ranges must be a dict, got {type(ranges).__name__}")
    clean: dict[str, list[float]] = {}
    for name in CALIBRATED_LAYERS:
        value = ranges.get(name)
        if not isinstance(value, (list, tuple)) or len(value) != 2:
            raise ValueError(f"activation_ranges[{name!r}] must be [min, max], got {value!r}")
        lo, hi = (float(v) for v in value)
        if not (np.isfinite(lo) and np.isfinite(hi) and lo <= 0.0 < hi):
            raise ValueError(f"activation_ranges[{name!r}] must be finite with min <= 0 < max, got {value!r}")
        clean[name] = [lo, hi]
    return clean


def _output_quantisation(lo: float, hi: float) -> tuple[float, int]:
    """quint8 scale and zero point covering ``[lo, hi]`` (``lo <= 0 < hi``)."""
    scale = (hi - lo) / 255.0
    return scale, int(min(255, max(0, round(-lo / scale))))


#: The largest weight magnitude of the int8 copy: 7 bits, not 8. On x86 CPUs without VNNI
#: (AVX2, e.g. AMD Zen 3; AVX-512 without VNNI) torch's int8 kernels add each pair of
#: ``uint8 x int8`` products into a saturating 16-bit sum; activations reach 255, so with weights
#: up to 127 a pair (up to 64,770) clips and the scores drift far from float32. With weights up
#: to 63 a pair stays within 32,130 < 32,767: no sum ever clips, on any CPU.
WEIGHT_LEVELS = 63


def _per_channel_qint8(weight: torch.Tensor) -> torch.Tensor:
    """Symmetric int8 weights in ``[-WEIGHT_LEVELS, WEIGHT_LEVELS]`` with one scale per output
    channel (:data:`WEIGHT_LEVELS` says why 7 bits)."""
    flat = weight.detach().reshape(len(weight), -1)
    scales = (flat.abs().amax(dim=1) / WEIGHT_LEVELS).clamp_min(1e-12).double()
    zeros = torch.zeros(len(weight), dtype=torch.long)
    return torch.quantize_per_channel(weight.detach().float(), scales, zeros, 0, torch.qint8)


def _nhwc_columns(weight: torch.Tensor, channels: int) -> torch.Tensor:
    """fc1's weight ``(out, C * H * W)`` with its columns in ``(H, W, C)`` order: the order of a
    flattened channels-last ``(N, C, H, W)`` tensor's memory."""
    out, features = weight.shape
    side = math.isqrt(features // channels)
    return weight.detach().reshape(out, channels, side, side).permute(0, 2, 3, 1).reshape(out, features)


def _uint8_view(q: torch.Tensor) -> torch.Tensor:
    """The raw ``uint8`` values of a ``quint8`` tensor, sharing its memory (no copy: what
    ``int_repr()`` returns, without making it)."""
    view = torch.empty(0, dtype=torch.uint8, device=q.device)
    return view.set_(q.untyped_storage(), q.storage_offset(), q.size(), q.stride())


def _quantized_like(x: torch.Tensor, scale: float, zero_point: int, shape=None) -> torch.Tensor:
    """An empty channels-last ``quint8`` tensor of ``x``'s shape (or ``shape``) and device."""
    return torch._empty_affine_quantized(
        tuple(x.shape if shape is None else shape),
        scale=scale,
        zero_point=zero_point,
        dtype=torch.quint8,
        device=x.device,
        memory_format=torch.channels_last,
    )


def _quantized_max_pool_2x2(q: torch.Tensor) -> torch.Tensor:
    """``F.max_pool2d(q, 2)`` of a channels-last ``quint8`` tensor with even sides, bit for bit:
    the maximum of the raw values (a quantised value's order is its value's order; the scale and
    zero point carry over), taken by :func:`max_pool_2x2` on the uint8 memory and written
    straight into the result's memory. Several times faster than torch's quantized pool on CPU.
    Other inputs go to ``max_pool2d``."""
    n, c, h, w = q.shape
    if q.dtype != torch.quint8 or h % 2 or w % 2 or not q.is_contiguous(memory_format=torch.channels_last):
        return nn.functional.max_pool2d(q, 2)
    out = _quantized_like(q, q.q_scale(), q.q_zero_point(), (n, c, h // 2, w // 2))
    max_pool_2x2(_uint8_view(q), out=_uint8_view(out))
    return out


class QuantizedLeNet(nn.Module):
    """int8 LeNet for CPU inference: quantized conv1, conv2, fc1; float fc2.

    Input: a ``(N, C, S, S)`` uint8 tensor of raw pixel values, in any layout (it is copied once
    into the channels-last quantized input). The max-pools work on the quantized tensors' raw
    values (:func:`_quantized_max_pool_2x2`) and fc1 reads the pooled channels-last memory as it
    lies (its weight columns are stored in that order): the same logits, bit for bit, as torch's
    quantized ``max_pool2d`` and an NCHW flattening, in about two thirds of the time.
    """

    def __init__(self, folded: LeNet, ranges: Mapping[str, list[float]]) -> None:
        super().__init__()
        try:
            from torch.ao.nn import quantized as nnq
        except ImportError as exc:  # torch moves eager quantization to torchao
            raise ValueError(
                f"int8 inference needs torch.ao.nn.quantized, which this torch {torch.__version__} lacks"
            ) from exc

        ranges = check_activation_ranges(ranges)
        with warnings.catch_warnings():  # torch.ao's notice that eager quantization moves to torchao
            warnings.simplefilter("ignore")
            self.conv1 = self._conv(nnq, folded.conv1, ranges["conv1"])
            self.conv2 = self._conv(nnq, folded.conv2, ranges["conv2"])
            self.fc1 = nnq.Linear(folded.fc1.in_features, folded.fc1.out_features)
            weight = _per_channel_qint8(_nhwc_columns(folded.fc1.weight, folded.conv2.out_channels))
            self.fc1.set_weight_bias(weight, folded.fc1.bias.detach().float())
            self.fc1.scale, self.fc1.zero_point = _output_quantisation(*ranges["fc1"])
        self.fc2 = copy.deepcopy(folded.fc2).float().eval()

    @staticmethod
    def _conv(nnq, conv: nn.Conv2d, value_range: list[float]):
        q = nnq.Conv2d(conv.in_channels, conv.out_channels, conv.kernel_size)
        assert conv.bias is not None  # LeNet's convolutions have biases
        q.set_weight_bias(_per_channel_qint8(conv.weight), conv.bias.detach().float())
        q.scale, q.zero_point = _output_quantisation(*value_range)
        return q

    def forward(self, pixels: torch.Tensor) -> torch.Tensor:
        if pixels.dtype != torch.uint8:
            raise TypeError(f"QuantizedLeNet takes uint8 pixels, got {pixels.dtype}")
        # exact: pixels are integers (scale 1, zero point 0); one copy into channels-last memory
        x = _quantized_like(pixels, 1.0, 0)
        _uint8_view(x).copy_(pixels)
        x = _quantized_max_pool_2x2(self.conv1(x))
        x = _quantized_max_pool_2x2(self.conv2(x))
        # the pooled channels-last memory is (N, H, W, C): fc1's columns were permuted to that
        # order (int32 accumulation: the same sums in any order), so no NCHW copy is made
        x = torch.relu(self.fc1(x.permute(0, 2, 3, 1).reshape(len(x), -1)))
        return self.fc2(x.dequantize())


def max_pool_2x2(x: torch.Tensor, out: torch.Tensor | None = None) -> torch.Tensor:
    """``F.max_pool2d(x, 2)`` of a channels-last ``(N, C, H, W)`` tensor, as two elementwise maxima
    over its ``(N, H, W, C)`` memory (a maximum is exact: the same values, about twice as fast on
    CPU for LeNet's 20 and 50 channels); the result is channels-last too. Other layouts and odd
    sizes go to ``max_pool2d``. ``out``: a channels-last ``(N, C, H / 2, W / 2)`` tensor to write
    the result into (returned)."""
    n, c, h, w = x.shape
    nhwc = x.permute(0, 2, 3, 1)
    if h % 2 or w % 2 or not nhwc.is_contiguous():
        pooled = nn.functional.max_pool2d(x, 2)
        return pooled if out is None else out.copy_(pooled)
    pairs = nhwc.reshape(n, h // 2, 2, w // 2, 2 * c)  # rows in pairs; columns in pairs, side by side
    rows = torch.maximum(pairs[:, :, 0], pairs[:, :, 1])
    if out is None:
        return torch.maximum(rows[..., :c], rows[..., c:]).permute(0, 3, 1, 2)
    torch.maximum(rows[..., :c], rows[..., c:], out=out.permute(0, 2, 3, 1))
    return out


class FloatLeNet(nn.Module):
    """The float32 / bfloat16 inference copy: the folded LeNet's layers, channels-last, pooled
    with :func:`max_pool_2x2` (LeNet's forward otherwise)."""

    def __init__(self, folded: LeNet) -> None:
        super().__init__()
        self.conv1, self.conv2, self.fc1, self.fc2 = folded.conv1, folded.conv2, folded.fc1, folded.fc2

    def forward(self, pixels: torch.Tensor) -> torch.Tensor:
        x = max_pool_2x2(self.conv1(pixels))
        x = max_pool_2x2(self.conv2(x))
        x = torch.relu(self.fc1(torch.flatten(x, 1)))
        return self.fc2(x)


@contextmanager
def torch_threads(threads: int | None) -> Iterator[None]:
    """Run the block with ``threads`` torch intra-op threads, then restore the previous count
    (``None``: leave it as it is). torch's count is per process; this scopes a change to one call.

    Scores depend on the count (the CPU kernels split their sums by thread), so pinning it also
    makes a classifier score the same in a worker process and in the main one.
    """
    if threads is None or threads == torch.get_num_threads():
        yield
        return
    previous = torch.get_num_threads()
    torch.set_num_threads(int(threads))
    try:
        yield
    finally:
        torch.set_num_threads(previous)


def build_inference_net(
    net: LeNet,
    mean: float,
    std: float,
    precision: str,
    device: torch.device,
    activation_ranges: Mapping[str, list[float]] | None = None,
) -> nn.Module:
    """A frozen inference copy of ``net`` for ``precision`` (see module docstring)."""
    if precision not in PRECISION_NAMES:
        raise ValueError(f"precision must be one of {PRECISION_NAMES}, got {precision!r}")
    if precision == "int8" and device.type != "cpu":
        raise ValueError(f"int8 inference runs on CPU only, not {device}")
    folded = fold_normalisation(net, mean, std)
    if precision == "int8":
        if activation_ranges is None:
            raise ValueError(
                "int8 inference needs the activation ranges of the network (weights file field "
                "'activation_ranges'; add them with `vpenv detector calibrate`)"
            )
        return QuantizedLeNet(folded.cpu(), activation_ranges).eval()
    moved = folded.to(device, FLOAT_DTYPES[precision])
    # torch's stubs of Module.to lack its memory_format keyword
    return FloatLeNet(moved.to(memory_format=torch.channels_last)).eval()  # type: ignore[call-overload]


def to_pixels(images: np.ndarray | torch.Tensor, precision: str, device: torch.device) -> torch.Tensor:
    """A batch of raw pixel values as the inference copy takes it: on ``device``, uint8 for int8
    (values are rounded and clipped only if a float batch is given; in the layout given, which
    :class:`QuantizedLeNet` copies into its channels-last input itself), else float and
    channels-last."""
    tensor = torch.as_tensor(images)
    if precision == "int8":
        if tensor.dtype != torch.uint8:
            tensor = tensor.float().round().clamp(0, 255).to(torch.uint8)
        return tensor
    # channels-last while still uint8 (a quarter of the bytes), then one conversion that keeps the layout
    tensor = tensor.to(device, non_blocking=True).contiguous(memory_format=torch.channels_last)
    return tensor.to(FLOAT_DTYPES[precision])
