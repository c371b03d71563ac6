"""lftorch.imresize against MATLAB's bicubic imresize: its published algorithm (imresize.m's ``contributions``)
re-typed here sample by sample, and Octave's ``imresize`` (image package) where octave-cli is installed."""

import math
import shutil
import subprocess

import numpy as np
import pytest
import torch

from lftorch import Frame
from lftorch.imresize import imresize, imresize_light_field
from lftorch.layout import to_views


def _matlab_axis(x: np.ndarray, n_out: int, scale: float) -> np.ndarray:
    """One axis (the first) of MATLAB's imresize, output sample by output sample, 1-based as imresize.m."""
    n_in = x.shape[0]
    kernel = lambda s: (1.5 * abs(s) ** 3 - 2.5 * s**2 + 1) * (abs(s) <= 1) + (  # noqa: E731
        -0.5 * abs(s) ** 3 + 2.5 * s**2 - 4 * abs(s) + 2) * (1 < abs(s) <= 2)
    h, width = (lambda s: scale * kernel(scale * s), 4 / scale) if scale < 1 else (kernel, 4.0)
    aux = list(range(1, n_in + 1)) + list(range(n_in, 0, -1))
    out = np.zeros((n_out, *x.shape[1:]))
    for o in range(1, n_out + 1):
        u = o / scale + 0.5 * (1 - 1 / scale)
        left = math.floor(u - width / 2)
        taps = [left + k for k in range(math.ceil(width) + 2)]
        w = np.array([h(u - t) for t in taps])
        w /= w.sum()
        for weight, t in zip(w, taps):
            out[o - 1] += weight * x[aux[(t - 1) % len(aux)] - 1]
    return out


def _matlab_imresize(x: np.ndarray, scale: float) -> np.ndarray:
    rows, cols = math.ceil(scale * x.shape[0]), math.ceil(scale * x.shape[1])
    return _matlab_axis(_matlab_axis(x, rows, scale).T, cols, scale).T


@pytest.mark.parametrize("scale", [0.5, 0.25, 1 / 3, 2.0, 1.5])
def test_imresize_is_matlabs_algorithm(scale):
    x = np.random.default_rng(1).random((23, 30))
    got = imresize(torch.from_numpy(x), scale).numpy()
    assert np.allclose(got, _matlab_imresize(x, scale), atol=1e-12, rtol=0)


def test_imresize_types_sizes_and_errors():
    x = torch.rand(2, 3, 16, 20)
    assert imresize(x, 0.5).shape == (2, 3, 8, 10) and imresize(x, 0.5).dtype == torch.float32
    assert imresize(x, size=(5, 7)).shape == (2, 3, 5, 7)
    flat = torch.full((1, 12, 12), 0.3)
    assert torch.allclose(imresize(flat, 0.25), torch.full((1, 3, 3), 0.3))  # weights sum to 1, borders included
    u8 = (torch.rand(9, 9) * 255).to(torch.uint8)
    got = imresize(u8, 0.5)
    assert got.dtype == torch.uint8 and torch.equal(got, imresize(u8.double(), 0.5).round().clamp(0, 255).byte())
    for kwargs, match in (({}, "one of scale= and size="), ({"scale": 0.5, "size": (2, 2)}, "one of scale="),
                          ({"scale": -1.0}, "positive number"), ({"size": (3,)}, "two positive integers")):
        with pytest.raises(ValueError, match=match):
            imresize(x, **kwargs)
    with pytest.raises(ValueError, match="floating-point or uint8"):
        imresize(torch.zeros(4, 4, dtype=torch.int32), 0.5)


def test_imresize_light_field_resizes_every_view():
    frame = Frame(hogels=(20, 16), directions=(3, 2), fov_deg=20, size=2.0)
    lf = torch.rand(1, *frame.image_shape, dtype=torch.float64)
    small, small_frame = imresize_light_field(lf, frame, 0.5)
    assert small_frame.hogels == (10, 8) and small_frame.size == frame.size
    views, small_views = to_views(lf, frame), to_views(small, small_frame)
    assert torch.allclose(small_views[0, 1, 2], imresize(views[0, 1, 2], 0.5))


@pytest.mark.skipif(shutil.which("octave-cli") is None, reason="octave-cli is not installed")
def test_imresize_matches_octave(tmp_path):
    scipy_io = pytest.importorskip("scipy.io")
    x = np.random.default_rng(2).random((21, 26))
    scipy_io.savemat(tmp_path / "in.mat", {"x": x})
    script = ("pkg load image; load('in.mat'); a = imresize(x, 0.5); b = imresize(x, 0.25); c = imresize(x, 2);"
              " save('-v7', 'out.mat', 'a', 'b', 'c');")
    run = subprocess.run(["octave-cli", "--no-gui", "--eval", script], cwd=tmp_path, capture_output=True, text=True,
                         timeout=120)
    if run.returncode != 0 and "package image" in run.stderr:
        pytest.skip("octave's image package is not installed")
    assert run.returncode == 0, run.stderr
    out = scipy_io.loadmat(tmp_path / "out.mat")
    for key, scale in (("a", 0.5), ("b", 0.25), ("c", 2.0)):
        assert np.allclose(imresize(torch.from_numpy(x), scale).numpy(), out[key], atol=1e-12, rtol=0), key
