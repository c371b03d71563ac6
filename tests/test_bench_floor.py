"""The benchmark's compiled-gather peer computes the same translation as lftorch (every mode, one Δz and one per
sample), so that timing it against the fused kernel compares like with like; and figures name their path."""

import pytest
import torch

from lftorch import Frame, translate
from lftorch import bench

SRC = Frame(hogels=(12, 10), directions=(5, 4), fov_deg=(40, 30), size=(4.0, 3.0), convergence=9.0)
DST = SRC.replace(z=0.6, hogels=(9, 8), directions=(4, 5), size=(3.0, 2.5))


@pytest.mark.parametrize("mode", ["nearest", "bilinear", "bicubic"])
@pytest.mark.parametrize("dz", [[0.6, 0.6, 0.6], [0.6, -0.3, 0.1]])
def test_separable_gather_peer_is_the_same_translation(mode, dz):
    lf = torch.rand(3, 2, *SRC.image_shape)
    work = bench.Workload("w", SRC, DST, lf, torch.tensor(dz, dtype=torch.float64), lf, lf[:, :1])
    taps = bench.separable_taps(work, mode)
    assert taps[0].shape[0] == (1 if len(set(dz)) == 1 else 3)
    torch.testing.assert_close(bench.separable_gather(lf, *taps), translate(lf, SRC, DST, mode=mode, dz=work.dz),
                               atol=1e-5, rtol=0)


def test_figures_say_which_path_and_cpu():
    from lftorch.kernels import fused

    label = bench._path_label()
    assert label.startswith(f"{fused.vector_path()} path on ") and len(label) > len("avx2 path on ")
