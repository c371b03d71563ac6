"""BasicLFSRPatches on files written as BasicLFSR's generators write them (Generate_Data_for_Training.py:
'u v h w -> (u h) (v w)' Y mosaics, views in camera order, stored transposed), checked pixel by pixel against that
layout, and its augmentation against BasicLFSR's `augmentation` (flips and transpose of both mosaics)."""

import h5py
import numpy as np
import pytest
import torch

from lftorch.data import BasicLFSRPatches
from lftorch.imresize import imresize
from lftorch.layout import to_mosaic

ANG, SCALE, PATCH = 3, 2, 8


def _write_patch(path, hr_views: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """hr_views (U, V, H, W) in camera order -> the file's mosaics (as BasicLFSR builds them), written transposed."""
    u, v, h, w = hr_views.shape
    lr_views = imresize(torch.from_numpy(hr_views), 1 / SCALE).numpy()
    hr = hr_views.transpose(0, 2, 1, 3).reshape(u * h, v * w).astype("float32")
    lr = lr_views.transpose(0, 2, 1, 3).reshape(u * h // SCALE, v * w // SCALE).astype("float32")
    path.parent.mkdir(parents=True, exist_ok=True)
    with h5py.File(path, "w") as hf:
        hf.create_dataset("Lr_SAI_y", data=lr.T, dtype="single")
        hf.create_dataset("Hr_SAI_y", data=hr.T, dtype="single")
    return lr, hr


def _integral_pixel(lf: torch.Tensor, u: int, v: int, y: int, x: int) -> float:
    """Camera (u, v)'s pixel (y, x) in an integral image: direction (A-1-u, A-1-v) of hogel (y, x)."""
    return float(lf[0, y * ANG + (ANG - 1 - u), x * ANG + (ANG - 1 - v)])


def test_patches_read_in_basiclfsr_layout(tmp_path):
    rng = np.random.default_rng(0)
    views = rng.random((ANG, ANG, 12, PATCH))  # non-square views: rows and columns must not be swapped
    root = tmp_path / "data_for_training" / "SR_3x3_2x" / "HCI_new"
    lr, hr = _write_patch(root / "000001.h5", views)
    _write_patch(root / "000002.h5", views[::-1].copy())
    data = BasicLFSRPatches(tmp_path / "data_for_training")
    assert len(data) == 2
    item = data[0]
    assert item["scale"] == SCALE and item["hr_frame"].hogels == (PATCH, 12) and item["lr_frame"].hogels == (4, 6)
    assert item["hr"].shape == (1, 12 * ANG, PATCH * ANG) and item["lr"].dtype == torch.float32
    for u, v, y, x in [(0, 0, 0, 0), (0, 2, 5, 7), (2, 1, 11, 3), (1, 1, 6, 4)]:
        assert _integral_pixel(item["hr"], u, v, y, x) == hr[u * 12 + y, v * PATCH + x]
    for u, v, y, x in [(0, 1, 0, 3), (2, 2, 5, 1)]:
        assert _integral_pixel(item["lr"], u, v, y, x) == lr[u * 6 + y, v * 4 + x]
    assert np.array_equal(to_mosaic(item["hr"], item["hr_frame"], order="camera")[0].numpy(), hr)
    assert np.array_equal(BasicLFSRPatches(root / "000001.h5", angular=ANG)[0]["lr"].numpy(), item["lr"].numpy())


def test_augmentation_is_basiclfsrs_on_both_images(tmp_path):
    rng = np.random.default_rng(1)
    lr, hr = _write_patch(tmp_path / "SR_3x3_2x" / "p.h5", rng.random((ANG, ANG, PATCH, PATCH)))
    data = BasicLFSRPatches(tmp_path, augment=True)

    def variants(m):  # BasicLFSR's augmentation: flip W-V, flip H-U, transpose, each or not
        for a in (False, True):
            for b in (False, True):
                for t in (False, True):
                    x = m[:, ::-1] if a else m
                    x = x[::-1, :] if b else x
                    yield (a, b, t), (x.T if t else x)

    seen = set()
    torch.manual_seed(0)
    for _ in range(40):
        item = data[0]
        got_lr, got_hr = (to_mosaic(item[k], item[f"{k}_frame"], order="camera")[0].numpy() for k in ("lr", "hr"))
        lr_keys = {key for key, x in variants(lr) if np.array_equal(x, got_lr)}
        hr_keys = {key for key, x in variants(hr) if np.array_equal(x, got_hr)}
        assert lr_keys & hr_keys  # the same draw on both images
        seen |= lr_keys & hr_keys
    assert len(seen) == 8  # every combination comes up


def test_patch_file_errors_name_the_file(tmp_path):
    with pytest.raises(FileNotFoundError, match="no such file or folder"):
        BasicLFSRPatches(tmp_path / "missing")
    (tmp_path / "plain").mkdir()
    with h5py.File(tmp_path / "plain" / "a.h5", "w") as hf:
        hf.create_dataset("Lr_SAI_y", data=np.zeros((6, 6), "f4"))
    with pytest.raises(ValueError, match="a.h5: no SR_<A>x<A>_<scale>x folder"):
        BasicLFSRPatches(tmp_path / "plain")
    with pytest.raises(ValueError, match=r"a.h5: no 2-D dataset 'Hr_SAI_y' \(missing"):
        BasicLFSRPatches(tmp_path / "plain", angular=3)[0]
    with h5py.File(tmp_path / "plain" / "a.h5", "a") as hf:
        hf.create_dataset("Hr_SAI_y", data=np.zeros((12, 13), "f4"))
    with pytest.raises(ValueError, match=r"do not divide into 3×3 views"):
        BasicLFSRPatches(tmp_path / "plain", angular=3)[0]
    wrong = tmp_path / "SR_3x3_4x" / "b.h5"  # a ×2 pair under a ×4 folder
    _write_patch(wrong, np.random.default_rng(2).random((ANG, ANG, PATCH, PATCH)))
    with pytest.raises(ValueError, match=r"b.h5: .* is 2× Lr_SAI_y .*, its folder says 4×"):
        BasicLFSRPatches(wrong)[0]
    (tmp_path / "plain" / "a.h5").write_bytes(b"not hdf5")
    with pytest.raises(ValueError, match="a.h5: not a readable HDF5 file"):
        BasicLFSRPatches(tmp_path / "plain", angular=3)[0]
