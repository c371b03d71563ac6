"""Depth-guided translation's bicubic mode (issue 24) against ground truth and against translate's own taps.

The renderer's exact depth leaves only the interpolation between hogels as error on a textured plane, where Keys'
cubic is far closer than linear; with occlusions it still matches or beats bilinear; with zero disparity its read
is translate's bicubic read of the same hogels (one definition of the cubic weights and the edge rule).
"""

import math

import pytest
import torch

import lftorch
from lftorch.depth_translation import DepthTranslation, depth_translate
from lftorch.frame import Frame
from lftorch.metrics import psnr
from lftorch.plan import plane_at_disparity, reduced_frame
from lftorch.scene import Rectangle, Scene, random_texture, render
from test_depth_translation import centre_disparity

FRAME = Frame(hogels=24, directions=9, fov_deg=40, size=3.0, z=0.0)
# Texture up to 2 cycles per unit, a quarter cycle per hogel (pitch 0.125): detail a linear read blurs.
DETAIL = 2.0
CUT = (slice(None), slice(9 * 4, -9 * 4), slice(9 * 4, -9 * 4))  # 4 hogels off each side of every view


def way_back(scene: Scene, disparity: torch.Tensor, mode: str) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
    """The rendered 9×9 light field, its depth-guided way back from 3×3 directions at the capture plane and the
    way back's confidence, each cut to :data:`CUT`."""
    lf = render(scene, FRAME)
    kept = reduced_frame(FRAME, FRAME.z, 3)
    back, confidence = depth_translate(lftorch.translate(lf, FRAME, kept), kept, FRAME, disparity, FRAME, mode=mode,
                                       return_mask=True)
    return lf[CUT], back[CUT], confidence[CUT]


def test_bicubic_beats_bilinear_on_a_textured_plane():
    """A plane at disparity 0.6, exact depth: the way back differs from the renderer by the read between hogels
    alone (every kept view sees every point)."""
    plane = Scene((Rectangle(float(plane_at_disparity(FRAME, 0.6)), (0.0, 0.0), (math.inf, math.inf),
                             random_texture(3, DETAIL)),))
    disparity = torch.full((1, 1, 24, 24), 0.6)
    (lf, bilinear, _), (_, bicubic, _) = (way_back(plane, disparity, mode) for mode in ("bilinear", "bicubic"))
    assert psnr(bicubic, lf) > psnr(bilinear, lf) + 6


def test_bicubic_beats_bilinear_where_a_kept_view_sees_past_occlusions():
    """A card before a wall (disparities +0.78 and -0.97), both textured to the same detail, exact depth: on the
    rays a kept view sees, bicubic beats bilinear, silhouettes included (a cubic read across the card's edge, without
    the edge rule, loses 3 dB there); the disocclusions (planar fill) leave the whole at least bilinear's."""
    scene = Scene((Rectangle(-1.2, (-0.25, 0.125), (1.5, 1.25), random_texture(7, DETAIL)),
                   Rectangle(1.5, (0.0, 0.0), (math.inf, math.inf), random_texture(8, DETAIL))))
    disparity = centre_disparity(scene, FRAME)
    (lf, bilinear, seen), (_, bicubic, seen_cubic) = (way_back(scene, disparity, mode)
                                                       for mode in ("bilinear", "bicubic"))
    torch.testing.assert_close(seen, seen_cubic, rtol=0, atol=1e-6)  # same visibility (C++ vs torch: an ulp of exp)
    sees = (seen > 0.99).expand_as(lf)
    assert 0.5 < float(sees.float().mean()) < 0.95  # both kinds of ray are there
    assert psnr(bicubic[sees], lf[sees]) > psnr(bilinear[sees], lf[sees]) + 3
    assert psnr(bicubic, lf) >= psnr(bilinear, lf)


def test_bicubic_reads_hogels_as_translate_does():
    """Zero disparity onto a frame moved along z with other hogels and the same directions: every destination ray's
    source direction is a whole one and every source ray sees the source plane, so the depth-guided read is
    translate's bicubic read of the hogels, edges included."""
    src = Frame(hogels=12, directions=3, fov_deg=30, size=3.0)
    dst = src.replace(z=0.35, hogels=10, size=2.7)
    lf = torch.rand(1, 2, *src.image_shape, generator=torch.Generator().manual_seed(3))
    expected, has_data = lftorch.translate(lf, src, dst, mode="bicubic", return_mask=True)
    guided, confidence = depth_translate(lf, src, dst, torch.zeros(1, 1, 12, 12), mode="bicubic", return_mask=True)
    assert not torch.allclose(expected, lftorch.translate(lf, src, dst))  # the reads differ from bilinear here
    assert torch.allclose(guided, expected, atol=1e-5)
    assert torch.equal(confidence > 0.99, has_data > 0)


@pytest.mark.parametrize("mode", ["cubic", "Bicubic"])
def test_a_bad_mode_is_named(mode):
    f = Frame(hogels=4, directions=3, fov_deg=20, size=1.0)
    with pytest.raises(ValueError, match=f"mode must be one of .*'bicubic'.*got '{mode}'"):
        depth_translate(torch.zeros(1, *f.image_shape), f, f, torch.zeros(4, 4), mode=mode)
    with pytest.raises(ValueError, match=f"mode must be one of .*'bicubic'.*got '{mode}'"):
        DepthTranslation(f, f, mode=mode)
