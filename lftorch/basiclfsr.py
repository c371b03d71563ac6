"""BasicLFSR's ``.h5`` patch files (``Generate_Data_for_Training`` / ``..._Test``, ``.m`` or ``.py``) as a Dataset.

Each file holds ``Lr_SAI_y`` and ``Hr_SAI_y``: the Y channel of ``A × A`` views as a sub-aperture mosaic
(``'u v h w -> (u h) (v w)'``, views in camera order), float32 in [0, 1], the low-resolution one made with MATLAB's
bicubic ``imresize`` (:mod:`lftorch.imresize`). Both generators store the mosaic transposed (MATLAB's column-major
``h5write``, and the Python port's explicit ``transpose``): h5py reads ``(A·w, A·h)``; BasicLFSR's test loader
transposes it back, its training loader does not (its random transposes hide that). This reader always transposes
back, so rows are rows. The angular resolution is not in the file: it is read from the folder name BasicLFSR gives
(``SR_5x5_2x``) or passed as ``angular=``; test files' ``Sr_SAI_cbcr`` is not read.

The files carry no geometry, so the frames are nominal: parallel, centred, unit hogel pitch and unit angular step
(``size`` = the hogel counts, ``tan(fov/2) = A/2``), enough for the light-field augmentations, which need only
counts and symmetry.
"""

from __future__ import annotations

import math
import os
import re
from pathlib import Path
from typing import Any

import numpy as np
import torch
from torch import Tensor
from torch.utils.data import Dataset

from .frame import Frame
from .layout import from_mosaic

__all__ = ["BasicLFSRPatches", "nominal_frame"]

_FOLDER = re.compile(r"^SR_(\d+)x(\d+)_(\d+)x$")  # BasicLFSR's SR_<A>x<A>_<scale>x


def nominal_frame(hogels: tuple[int, int], angular: int) -> Frame:
    """The frame given to a patch of ``hogels = (Nx, Ny)`` and ``angular × angular`` views (module docstring)."""
    return Frame(hogels=hogels, directions=angular, fov_deg=2 * math.degrees(math.atan(angular / 2)),
                 size=tuple(float(n) for n in hogels))


def _folder_info(path: Path) -> tuple[int, int] | None:
    """``(A, scale)`` of the nearest ``SR_<A>x<A>_<scale>x`` folder above ``path``."""
    for part in reversed(path.parts):
        match = _FOLDER.match(part)
        if match and match.group(1) == match.group(2):
            return int(match.group(1)), int(match.group(3))
    return None


class BasicLFSRPatches(Dataset):
    """BasicLFSR's training or test ``.h5`` files under ``root`` (recursive, sorted), as integral images.

    Args:
        root: a folder of BasicLFSR's data (``data_for_training/SR_5x5_2x`` or one data set below it), or one file.
        angular: views per side ``A``; by default from the ``SR_<A>x<A>_<s>x`` folder above each file.
        augment: BasicLFSR's training augmentation: left-right flip, up-down flip and transpose of the mosaic, each
            with probability 1/2 — on the integral image the light-field flips and transpose of
            :mod:`lftorch.augment` (hogels and directions together), drawn once and applied to both images.

    An item is ``{"lr": (1, h·A, w·A), "hr": (1, H·A, W·A), "lr_frame", "hr_frame", "scale", "path"}``: the
    integral images of the files' mosaics (float32), their nominal frames and the integer factor ``H / h``.
    A file without both arrays, with shapes that do not divide into ``A × A`` views or views whose sizes are not
    one integer factor apart fails when loaded, naming the file.
    """

    def __init__(self, root: str | os.PathLike, *, angular: int | None = None, augment: bool = False):
        self.root = Path(root)
        if self.root.is_file():
            self.files = [self.root]
        elif self.root.is_dir():
            self.files = sorted(p for p in self.root.rglob("*.h5") if p.is_file() and not p.name.startswith("."))
        else:
            raise FileNotFoundError(f"{self.root}: no such file or folder")
        if angular is not None and (not isinstance(angular, int) or angular < 1):
            raise ValueError(f"BasicLFSRPatches: angular must be a positive integer, got {angular!r}")
        self.angular = angular
        self.augment = augment
        for path in self.files:  # fail at once, not in a worker, for a folder BasicLFSR did not name
            if angular is None and _folder_info(path.resolve()) is None:
                raise ValueError(f"{path}: no SR_<A>x<A>_<scale>x folder above it to tell the angular resolution; "
                                 f"pass angular=")

    def __len__(self) -> int:
        return len(self.files)

    def __getitem__(self, index: int) -> dict[str, Any]:
        path = self.files[index]
        named = _folder_info(path.resolve())
        ang = self.angular or named[0]
        lr, hr = _read_pair(path)
        (rows, cols), (big_rows, big_cols) = lr.shape, hr.shape
        if rows % ang or cols % ang or big_rows % ang or big_cols % ang:
            raise ValueError(f"{path}: Lr_SAI_y {lr.shape} and Hr_SAI_y {hr.shape} do not divide into "
                             f"{ang}×{ang} views")
        scale = big_rows // rows
        if scale < 1 or (big_rows, big_cols) != (rows * scale, cols * scale):
            raise ValueError(f"{path}: Hr_SAI_y {hr.shape} is not an integer multiple of Lr_SAI_y {lr.shape}")
        if named is not None and scale != named[1]:
            raise ValueError(f"{path}: Hr_SAI_y {hr.shape} is {scale}× Lr_SAI_y {lr.shape}, its folder says "
                             f"{named[1]}×")
        frames = [nominal_frame((c // ang, r // ang), ang) for r, c in (lr.shape, hr.shape)]
        images = [from_mosaic(torch.from_numpy(x)[None], f, order="camera") for x, f in zip((lr, hr), frames)]
        if self.augment:
            try:
                images = _flipped_together(images, frames)
            except ValueError as exc:  # a transpose needs square views: BasicLFSR's training patches are
                raise ValueError(f"{path}: augment: {exc}") from None
        return {"lr": images[0], "hr": images[1], "lr_frame": frames[0], "hr_frame": frames[1], "scale": scale,
                "path": str(path)}


def _read_pair(path: Path) -> tuple[np.ndarray, np.ndarray]:
    """``Lr_SAI_y`` and ``Hr_SAI_y`` of a file as float32 ``(A·h, A·w)``, rows first (the stored transpose undone)."""
    import h5py

    try:
        with h5py.File(path, "r") as fh:
            arrays = []
            for key in ("Lr_SAI_y", "Hr_SAI_y"):
                data = fh.get(key)
                if not isinstance(data, h5py.Dataset) or data.ndim != 2:
                    found = "missing" if data is None else f"shape {getattr(data, 'shape', None)}"
                    raise ValueError(f"{path}: no 2-D dataset '{key}' ({found}; not a BasicLFSR SR patch file)")
                arrays.append(np.ascontiguousarray(np.asarray(data[()], dtype=np.float32).T))
    except OSError as exc:  # truncated or not HDF5: h5py's words, without the file's name
        raise ValueError(f"{path}: not a readable HDF5 file: {exc}") from None
    return arrays[0], arrays[1]


def _flipped_together(images: list[Tensor], frames: list[Frame]) -> list[Tensor]:
    """BasicLFSR's ``augmentation``: one draw of the flips and the transpose, replayed on the second image."""
    from .augment import (LightFieldAugmentation, RandomLightFieldHorizontalFlip, RandomLightFieldTranspose,
                          RandomLightFieldVerticalFlip)

    pipelines = [LightFieldAugmentation(RandomLightFieldHorizontalFlip(f), RandomLightFieldVerticalFlip(f),
                                        RandomLightFieldTranspose(f)) for f in frames]
    first = pipelines[0](images[0][None])["lf"][0]
    second = pipelines[1](images[1][None], params=pipelines[0].params)["lf"][0]
    return [first, second]
