"""The depth colormap round trip meets its stated bound; the pad/resize geometry inverts."""

import numpy as np

from ropa_synth.depth import COLOURS, LEVELS, DepthRange, colour_to_depth, depth_to_colour, pad_resize, unpad_resize


def test_path_is_continuous_and_distinct():
    steps = np.abs(np.diff(COLOURS.astype(int), axis=0)).sum(axis=1)
    assert np.all(steps == 1)  # one channel moves by one level per step
    assert len(np.unique(COLOURS, axis=0)) == LEVELS >= 256 * 3


def test_round_trip_bound():
    rng = DepthRange(0.3, 3.0)
    depth = np.random.default_rng(0).uniform(0.3, 3.0, (4, 48, 64)).astype(np.float32)
    back = colour_to_depth(depth_to_colour(depth, rng), rng)
    err = np.abs(back - depth).max()
    span = rng.far - rng.near
    print(f"max round-trip error {err * 1000:.3f} mm = {100 * err / span:.4f} % of the range (bound {100 * rng.max_error / span:.4f} %)")
    assert err <= rng.max_error + 1e-6
    assert err / span <= 0.005


def test_noisy_colours_decode_nearby():
    rng = DepthRange(0.5, 2.0)
    depth = np.random.default_rng(1).uniform(0.5, 2.0, (2, 32, 32)).astype(np.float32)
    colour = depth_to_colour(depth, rng).astype(np.float32)
    noisy = np.clip(colour + np.random.default_rng(2).normal(0, 2.0, colour.shape), 0, 255)
    err = np.abs(colour_to_depth(noisy, rng) - depth)
    # noise of ~2 levels per channel moves the decoded depth by a few levels (1 level = span / 1785)
    assert np.percentile(err, 99) < 8 * (rng.far - rng.near) / (LEVELS - 1)


def test_clipping_and_nan():
    rng = DepthRange(0.5, 2.0)
    back = colour_to_depth(depth_to_colour(np.array([[[0.1, 5.0, np.nan]]]), rng), rng)
    np.testing.assert_allclose(back[0, 0], [0.5, 2.0, 2.0], atol=rng.max_error)


def test_pad_resize_inverts_on_smooth_depth():
    rng = DepthRange(0.5, 2.0)
    h, w = 480, 640
    yy, xx = np.mgrid[0:h, 0:w]
    depth = (0.8 + 0.6 * xx / w + 0.3 * yy / h).astype(np.float32)[None]
    colour = depth_to_colour(depth, rng)
    square = pad_resize(colour, 512)
    assert square.shape == (1, 512, 512, 3)
    assert np.all(square[0, 400:] == 0)  # bottom padding stays black
    back = colour_to_depth(unpad_resize(square, h, w), rng)
    inner = np.abs(back - depth)[:, 4:-4, 4:-4]
    assert np.median(inner) < 0.005 * (rng.far - rng.near)
