"""The gather's source as 6-D light fields ``(B, C, Ny, Ay, Nx, Ax)``: hogel y, direction y, hogel x, direction x.

An integral image ``(B, C, Ny·Ay, Nx·Ax)`` is one of them as it is (its ``view``); :func:`hogel_major` makes the
one whose memory is ``(B, C, Ny, Nx, Ay, Ax)``: every hogel's ``Ay·Ax`` directions of a channel contiguous
(324 bytes for 9×9 float32). The gather (:func:`lftorch.augment.maps.gather`) takes either, with any strides, and
gives the same output; it reads the hogel-major one faster where the map skips hogels (a scale by stride ``k``):
in an integral image a hogel's directions of one view row are ``Ax`` elements (36 bytes), so a stride of 2 or 3
still touches every 64-byte line of the rows it reads; in hogel-major memory the hogels it skips are never read.
"""

from __future__ import annotations

from torch import Tensor

from ..frame import Frame

__all__ = ["hogel_major", "check_split"]


def check_split(name: str, lf: Tensor, frame: Frame) -> None:
    """A ValueError naming ``name`` and ``lf``'s shape unless ``lf`` is ``(B, C, Ny, Ay, Nx, Ax)`` of ``frame``."""
    (nx, ny), (ax, ay) = frame.hogels, frame.directions
    if lf.ndim != 6 or tuple(lf.shape[2:]) != (ny, ay, nx, ax):
        raise ValueError(f"{name}: a 6-D light field of the {frame.describe()} is (B, C, Ny, Ay, Nx, Ax) = "
                         f"(B, C, {ny}, {ay}, {nx}, {ax}), got shape {tuple(lf.shape)}")


def hogel_major(lf: Tensor, frame: Frame) -> Tensor:
    """The integral images ``lf`` ``(B, C, Ny·Ay, Nx·Ax)`` of ``frame`` as ``(B, C, Ny, Ay, Nx, Ax)`` (the axes of
    ``lf.view``), a view of new memory laid out ``(B, C, Ny, Nx, Ay, Ax)``: the source that
    :class:`~lftorch.augment.LightFieldAugmentation` and :func:`~lftorch.augment.maps.gather` read fastest.

    Cost: one copy of ``lf``, made once per capture, not per batch (HCI antinous, 3 × 4608² float32, 254 MB:
    about 0.25 s on one core). An expanded batch of one capture (``lf[None].expand(B, ...)``, stride 0) is copied
    once and comes back expanded the same way. Differentiable (a permuted copy)."""
    if lf.ndim != 4 or tuple(lf.shape[-2:]) != frame.image_shape:
        raise ValueError(f"hogel_major: lf must be integral images (B, C, Ny·Ay, Nx·Ax) = (B, C, "
                         f"{frame.image_shape[0]}, {frame.image_shape[1]}) of the {frame.describe()}, got shape "
                         f"{tuple(lf.shape)}")
    if lf.shape[0] > 1 and lf.stride(0) == 0:
        return hogel_major(lf[:1], frame).expand(lf.shape[0], -1, -1, -1, -1, -1)
    (nx, ny), (ax, ay) = frame.hogels, frame.directions
    split = lf.reshape(lf.shape[0], lf.shape[1], ny, ay, nx, ax)
    return split.permute(0, 1, 2, 4, 3, 5).contiguous().permute(0, 1, 2, 4, 3, 5)
