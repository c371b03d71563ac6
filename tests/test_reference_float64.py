"""Both kernels against the independent references (tests/reference.py: scipy's map_coordinates on the 4D array,
and dense 1D weight matrices) in float64, to 1e-10: the float32 comparisons elsewhere allow 1e-4, which would
hide an error in a weight's last digits or a tap off by a rounding."""

import numpy as np
import pytest
import torch

from reference import random_general_frame, translate_map_coordinates, translate_tensor_product
from lftorch import translate
from lftorch.translation import KERNELS
from test_translate import CASES, _lf


def _general(seed):
    rng = np.random.default_rng(seed)
    src = random_general_frame(rng)
    return src, random_general_frame(rng, z=float(rng.uniform(-0.6, 0.6)))


PAIRS = {**CASES, **{f"general-{seed}": _general(seed) for seed in range(4)}}


@pytest.mark.parametrize("kernel", KERNELS)
@pytest.mark.parametrize("case", PAIRS)
@pytest.mark.parametrize("mode,order", [("bilinear", 1), ("nearest", 0)])
def test_matches_map_coordinates_in_float64(case, mode, order, kernel):
    src, dst = PAIRS[case]
    lf = _lf(src, dtype=torch.float64)
    out, mask = translate(lf, src, dst, mode=mode, return_mask=True, kernel=kernel)
    ref, ref_mask = translate_map_coordinates(lf[0].numpy(), src, dst, dst.z - src.z, order=order)
    assert np.array_equal(mask[0, 0].numpy() == 1, ref_mask)
    np.testing.assert_allclose(out[0].numpy(), ref, atol=1e-10, rtol=0)


@pytest.mark.parametrize("kernel", KERNELS)
@pytest.mark.parametrize("case", PAIRS)
@pytest.mark.parametrize("mode", ["nearest", "bilinear", "bicubic"])
def test_matches_tensor_product_in_float64(case, mode, kernel):
    src, dst = PAIRS[case]
    lf = _lf(src, channels=1, seed=1, dtype=torch.float64)
    ref = translate_tensor_product(lf[0].numpy(), src, dst, dst.z - src.z, mode)
    np.testing.assert_allclose(translate(lf, src, dst, mode=mode, kernel=kernel)[0].numpy(), ref, atol=1e-10, rtol=0)
