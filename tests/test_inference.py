"""Fast inference copies: folded normalisation, bfloat16, int8 with stored activation ranges."""

import numpy as np
import pytest
import torch

from vpenv.grasp.classifier import GraspClassifier, LeNet
from vpenv.grasp.inference import (
    CALIBRATED_LAYERS,
    build_inference_net,
    check_activation_ranges,
    fold_normalisation,
    measure_activation_ranges,
)


def _trained_like_classifier(channels=15, seed=0):
    """A LeNet with weights scaled so that its scores spread over several units (like a
    trained one), normalised like real images."""
    torch.manual_seed(seed)
    net = LeNet(channels, 60)
    with torch.no_grad():
        net.fc2.weight *= 20.0
    return GraspClassifier(net, mean=0.2, std=0.3)


def _images(n=40, channels=15, seed=0):
    rng = np.random.default_rng(seed)
    images = np.zeros((n, channels, 60, 60), dtype=np.uint8)
    for i in range(n):  # sparse blobs, like grasp images
        r, c = rng.integers(5, 40, 2)
        images[i, :, r : r + rng.integers(5, 20), c : c + rng.integers(5, 20)] = rng.integers(0, 256, (channels, 1, 1))
    return images


def _reference_scores(clf, images):
    x = (torch.as_tensor(images).float() / 255.0 - clf.mean) / clf.std
    with torch.no_grad():
        logits = clf.net(x)
    return (logits[:, 1] - logits[:, 0]).numpy()


def test_folded_normalisation_takes_raw_pixels():
    clf = _trained_like_classifier()
    images = _images()
    folded = fold_normalisation(clf.net, clf.mean, clf.std)
    with torch.no_grad():
        logits = folded(torch.as_tensor(images).float())
    np.testing.assert_allclose((logits[:, 1] - logits[:, 0]).numpy(), _reference_scores(clf, images), atol=1e-3)
    # the training network is untouched
    assert not torch.equal(folded.conv1.weight, clf.net.conv1.weight)


def test_float32_scores_equal_the_unfolded_network():
    clf = _trained_like_classifier()
    images = _images()
    np.testing.assert_allclose(clf.scores(images), _reference_scores(clf, images), atol=1e-3)


def test_activation_ranges_are_the_extremes_of_each_layer_and_include_zero():
    clf = _trained_like_classifier(channels=3)
    images = _images(channels=3)
    ranges = measure_activation_ranges(clf.net, clf.mean, clf.std, [images[:15], images[15:]])
    folded = fold_normalisation(clf.net, clf.mean, clf.std)
    with torch.no_grad():
        conv1 = folded.conv1(torch.as_tensor(images).float())
    assert ranges["conv1"] == pytest.approx([min(0.0, conv1.min().item()), max(0.0, conv1.max().item())], rel=1e-5)
    assert set(ranges) == set(CALIBRATED_LAYERS)
    assert ranges["fc1"][0] == 0.0  # after the ReLU
    with pytest.raises(ValueError, match="no calibration images"):
        measure_activation_ranges(clf.net, clf.mean, clf.std, [])


def test_int8_scores_track_float32_and_do_not_depend_on_the_batch():
    clf = _trained_like_classifier()
    images = _images(n=64)
    clf.calibrate(images)
    q = GraspClassifier(clf.net, clf.mean, clf.std, precision="int8", activation_ranges=clf.activation_ranges)
    ref = clf.scores(images)
    fast = q.scores(images)
    spread = np.abs(ref).max()
    assert np.abs(fast - ref).max() < 0.1 * spread
    assert np.corrcoef(fast, ref)[0, 1] > 0.99
    # one image alone scores as it does inside a batch (static scales, no batch statistics)
    q.batch_size = 7
    np.testing.assert_allclose(q.scores(images), fast, atol=1e-5)
    np.testing.assert_allclose(q.scores(images[3:4]), fast[3:4], atol=1e-5)


def test_int8_needs_ranges_and_a_cpu():
    clf = _trained_like_classifier(channels=3)
    with pytest.raises(ValueError, match="activation ranges"):
        GraspClassifier(clf.net, clf.mean, clf.std, precision="int8")
    ranges = {name: [-1.0, 1.0] for name in CALIBRATED_LAYERS}
    with pytest.raises(ValueError, match="CPU only"):
        build_inference_net(clf.net, clf.mean, clf.std, "int8", torch.device("cuda"), ranges)


@pytest.mark.parametrize(
    "ranges, problem",
    [
        ("nope", "must be a dict"),
        ({"conv1": [-1.0, 1.0], "conv2": [-1.0, 1.0]}, "fc1"),
        ({"conv1": [0.5, 1.0], "conv2": [-1.0, 1.0], "fc1": [0.0, 1.0]}, "min <= 0 < max"),
        ({"conv1": [-1.0, float("nan")], "conv2": [-1.0, 1.0], "fc1": [0.0, 1.0]}, "finite"),
    ],
)
def test_bad_activation_ranges_are_refused(ranges, problem):
    with pytest.raises(ValueError, match=problem):
        check_activation_ranges(ranges)


def test_activation_ranges_survive_the_weights_file_and_bad_ones_fail_clearly(tmp_path):
    clf = _trained_like_classifier(channels=3)
    images = _images(channels=3)
    clf.calibrate(images)
    path = clf.save(tmp_path / "w.pt")
    loaded = GraspClassifier.load(path, channels=3, precision="int8")
    assert loaded.activation_ranges == clf.activation_ranges
    assert np.corrcoef(loaded.scores(images), clf.scores(images))[0, 1] > 0.99
    state = torch.load(path, weights_only=True)
    state["activation_ranges"]["conv2"] = [1.0, 2.0]
    torch.save(state, tmp_path / "bad.pt")
    with pytest.raises(ValueError, match="bad.pt.*conv2"):
        GraspClassifier.load(tmp_path / "bad.pt")
    # a file without ranges still loads for float inference, and says how to get int8
    plain = _trained_like_classifier(channels=3).save(tmp_path / "plain.pt")
    assert GraspClassifier.load(plain).activation_ranges is None
    with pytest.raises(ValueError, match="plain.pt.*vpenv detector calibrate"):
        GraspClassifier.load(plain, precision="int8")


def test_float_pixels_are_accepted_by_every_precision():
    clf = _trained_like_classifier(channels=3)
    images = _images(channels=3)
    clf.calibrate(images)
    for precision in ("float32", "bfloat16", "int8"):
        c = GraspClassifier(clf.net, clf.mean, clf.std, precision=precision, activation_ranges=clf.activation_ranges)
        np.testing.assert_allclose(c.scores(images.astype(np.float32)), c.scores(images), atol=1e-5)


# ------------------------------------------------------------------ fast paths = plain forwards
def _plain_int8_logits(q, images):
    """The int8 copy's arithmetic through torch's own quantized ops, as the copy first ran it:
    quantized channels-last input, ``F.max_pool2d`` on quantized tensors, NCHW flattening into
    an fc1 with the columns in the training network's order."""
    import warnings

    from torch.ao.nn import quantized as nnq

    from vpenv.grasp.inference import _per_channel_qint8

    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        weight = q.fc1.weight().dequantize()  # columns in (H, W, C) order
        out, features = weight.shape
        channels = q.conv2.out_channels
        side = int(round((features // channels) ** 0.5))
        nchw = weight.reshape(out, side, side, channels).permute(0, 3, 1, 2).reshape(out, features)
        fc1 = nnq.Linear(features, out)
        fc1.set_weight_bias(_per_channel_qint8(nchw), q.fc1.bias())
        fc1.scale, fc1.zero_point = q.fc1.scale, q.fc1.zero_point
        with torch.inference_mode():
            pixels = torch.as_tensor(images).contiguous(memory_format=torch.channels_last)
            x = torch._make_per_tensor_quantized_tensor(pixels, 1.0, 0)
            x = torch.nn.functional.max_pool2d(q.conv1(x), 2)
            x = torch.nn.functional.max_pool2d(q.conv2(x), 2)
            x = torch.relu(fc1(x.reshape(len(x), -1)))
            return q.fc2(x.dequantize())


@pytest.mark.parametrize("channels", [3, 15])
def test_int8_fast_path_equals_torch_quantized_ops_bit_for_bit(channels):
    clf = _trained_like_classifier(channels=channels, seed=3)
    images = _images(n=70, channels=channels, seed=3)
    clf.calibrate(images)
    q = build_inference_net(clf.net, clf.mean, clf.std, "int8", torch.device("cpu"), clf.activation_ranges)
    for batch in (images[:1], images[:13], images):
        reference = _plain_int8_logits(q, batch)
        with torch.inference_mode():
            for layout in (torch.contiguous_format, torch.channels_last):
                fast = q(torch.as_tensor(batch).contiguous(memory_format=layout))
                assert torch.equal(fast, reference)
    # and through the classifier, in batches
    c = GraspClassifier(clf.net, clf.mean, clf.std, precision="int8", activation_ranges=clf.activation_ranges)
    c.batch_size = 16
    logits = torch.cat([_plain_int8_logits(q, images[s : s + 16]) for s in range(0, len(images), 16)]).numpy()
    assert c.scores(images).tobytes() == (logits[:, 1] - logits[:, 0]).tobytes()


def test_quantized_max_pool_equals_max_pool2d_and_keeps_the_quantisation():
    import warnings

    from vpenv.grasp.inference import _quantized_max_pool_2x2

    rng = np.random.default_rng(5)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        for shape in ((3, 20, 56, 56), (2, 50, 24, 24), (2, 4, 7, 6)):
            raw = torch.as_tensor(rng.integers(0, 256, shape, dtype=np.uint8))
            raw[:, :, ::3] = 7  # ties
            for layout in (torch.channels_last, torch.contiguous_format):
                q = torch._make_per_tensor_quantized_tensor(raw.contiguous(memory_format=layout), 0.37, 11)
                fast, reference = _quantized_max_pool_2x2(q), torch.nn.functional.max_pool2d(q, 2)
                assert fast.q_scale() == reference.q_scale() and fast.q_zero_point() == reference.q_zero_point()
                assert torch.equal(fast.int_repr(), reference.int_repr())
                assert fast.is_contiguous(memory_format=layout)


def test_int8_weights_leave_no_16_bit_pair_sum_able_to_clip():
    """On x86 CPUs without VNNI (AVX2) torch's int8 kernels add pairs of uint8 x int8 products in
    a saturating 16-bit sum. The copy's weights stay within 7 bits so that no pair can clip
    whatever the activations (up to 255); with 8-bit weights this CPU-dependent clipping moved
    int8 scores by up to a fifth of their spread on an AMD EPYC (AVX2)."""
    from vpenv.grasp.inference import WEIGHT_LEVELS

    assert 2 * 255 * WEIGHT_LEVELS <= 2**15 - 1
    clf = _trained_like_classifier(channels=3)
    clf.calibrate(_images(channels=3))
    q = build_inference_net(clf.net, clf.mean, clf.std, "int8", torch.device("cpu"), clf.activation_ranges)
    for layer in (q.conv1, q.conv2, q.fc1):
        raw = layer.weight().int_repr()
        assert int(raw.abs().max()) == WEIGHT_LEVELS  # every channel's largest weight uses the range


def test_int8_conv_on_the_largest_pair_sums_is_exact():
    """A quantized convolution whose every pair of products is the largest possible (pixels 255,
    weights +WEIGHT_LEVELS) equals the exact integer sum: nothing clips on this CPU."""
    import warnings

    from torch.ao.nn import quantized as nnq

    from vpenv.grasp.inference import _per_channel_qint8

    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        conv = nnq.Conv2d(3, 4, 5)
        conv.set_weight_bias(_per_channel_qint8(torch.ones(4, 3, 5, 5)), torch.zeros(4))
        exact = 75 * 255.0  # 75 taps of 255 x 1.0
        conv.scale, conv.zero_point = exact / 200.0, 0  # the exact sum lands on 200
        x = torch._make_per_tensor_quantized_tensor(torch.full((1, 3, 8, 8), 255, dtype=torch.uint8), 1.0, 0)
        out = conv(x.contiguous(memory_format=torch.channels_last)).int_repr()
    assert torch.all(out == 200)
