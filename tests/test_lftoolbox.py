"""LFToolbox intrinsics and saved light fields (lftorch.lftoolbox) against H applied to indices in numpy."""

import json

import h5py
import numpy as np
import pytest
import scipy.io
import torch

from lftorch import Frame, FrameError
from lftorch.lftoolbox import integral_from_lftoolbox, read_calinfo, read_lftoolbox

from data_paths import CALINFO, REASON  # noqa: E402

needs_calinfo = pytest.mark.skipif(not CALINFO.is_file(), reason=REASON)


def _random_h(seed):
    """A separable LFToolbox-like H: s, u from (i, k), t, v from (j, l), signs and sizes as a Lytro calibration's."""
    rng = np.random.default_rng(seed)
    h = np.eye(5)
    for pos, slope, d, k in ((0, 2, 0, 2), (1, 3, 1, 3)):
        h[pos, d], h[pos, k], h[pos, 4] = rng.uniform(2e-4, 5e-4), rng.uniform(-8e-5, 8e-5), rng.uniform(-0.02, 0.02)
        h[slope, d], h[slope, k], h[slope, 4] = rng.uniform(-2e-3, -5e-4), rng.uniform(1e-3, 3e-3), rng.uniform(-0.4, 0.4)
    return h


def _h_cases():
    cases = [pytest.param(_random_h(seed), id=f"random-{seed}") for seed in range(3)]
    if CALINFO.is_file():
        cases.append(pytest.param(np.array(json.loads(CALINFO.read_text())["EstCamIntrinsicsH"]), id="CalInfo"))
    return cases


@pytest.mark.parametrize("h", _h_cases())
@pytest.mark.parametrize("z", [0.0, 0.25])
def test_frame_rays_are_h_applied_to_one_based_indices(h, z):
    ni, nj, nk, nl = 5, 4, 7, 6
    frame = Frame.from_lftoolbox(h, hogels=(nk, nl), directions=(ni, nj), z=z)
    i, j, k, l = np.meshgrid(np.arange(ni), np.arange(nj), np.arange(nk), np.arange(nl), indexing="ij")
    idx = np.stack([i + 1, j + 1, k + 1, l + 1, np.ones_like(i)]).reshape(5, -1).astype(float)
    s, t, u, v, _ = h @ idx
    mx, my = frame.affine(0).numpy(), frame.affine(1).numpy()
    # x: hogel k, direction i; y: hogel l, direction j; positions on the frame's plane z, LFToolbox's on z = 0
    x = mx[0, 0] * k.ravel() + mx[0, 1] * i.ravel() + mx[0, 2]
    tx = mx[1, 0] * k.ravel() + mx[1, 1] * i.ravel() + mx[1, 2]
    y = my[0, 0] * l.ravel() + my[0, 1] * j.ravel() + my[0, 2]
    ty = my[1, 0] * l.ravel() + my[1, 1] * j.ravel() + my[1, 2]
    scale = np.abs(h[:4, 4]).max() + 1e-2
    np.testing.assert_allclose(tx, u, atol=1e-14 * scale, rtol=0)
    np.testing.assert_allclose(ty, v, atol=1e-14 * scale, rtol=0)
    np.testing.assert_allclose(x - z * tx, s, atol=1e-14 * scale, rtol=0)
    np.testing.assert_allclose(y - z * ty, t, atol=1e-14 * scale, rtol=0)


@pytest.mark.parametrize("h", _h_cases())
@pytest.mark.parametrize("z", [0.0, 0.25])
def test_round_trip_h_frame_h(h, z):
    frame = Frame.from_lftoolbox(h, hogels=(379, 379), directions=(11, 11), z=z)
    back = frame.to_lftoolbox()
    assert np.abs(back - h).max() <= 1e-15 * (1 + np.abs(h[:4, 4]).max())
    np.testing.assert_array_equal(back == 0, h == 0)  # the cross terms stay exactly 0
    again = Frame.from_dict(json.loads(json.dumps(frame.to_dict())))
    assert np.abs(again.to_lftoolbox() - h).max() <= 1e-15 * (1 + np.abs(h[:4, 4]).max())


@needs_calinfo
def test_calinfo_frame_meets_where_the_calibration_says():
    h = read_calinfo(CALINFO)
    assert np.array_equal(h, json.loads(CALINFO.read_text())["EstCamIntrinsicsH"])
    frame = Frame.from_lftoolbox(h, hogels=(379, 379), directions=(11, 11))
    # each lenslet's rays meet at -H[s,i]/H[u,i] (~0.25 m, different per axis); each view's at -H[s,k]/H[u,k]
    assert frame.hogel_depth == pytest.approx((-h[0, 0] / h[2, 0], -h[1, 1] / h[3, 1]))
    assert frame.convergence_z == pytest.approx((-h[0, 2] / h[2, 2], -h[1, 3] / h[3, 3]))
    assert frame.flip_hogels == (True, True) and frame.flip_directions == (True, True)


@pytest.mark.parametrize("row,col", [(0, 1), (0, 3), (1, 0), (1, 2), (2, 1), (2, 3), (3, 0), (3, 2)])
def test_cross_terms_are_refused_naming_the_entry(row, col):
    h = _random_h(0)
    h[row, col] = 1e-5
    with pytest.raises(FrameError, match=rf"H\[{row}, {col}\] = 1e-05 couples .* only separable intrinsics"):
        Frame.from_lftoolbox(h, hogels=(4, 4), directions=(3, 3))


def test_malformed_h_is_refused():
    with pytest.raises(FrameError, match=r"expected a 5×5 matrix, got shape \(4, 4\)"):
        Frame.from_lftoolbox(np.eye(4), hogels=4, directions=3)
    h = _random_h(1)
    h[4, 0] = 0.5
    with pytest.raises(FrameError, match=r"the last row of H must be \[0, 0, 0, 0, 1\]"):
        Frame.from_lftoolbox(h, hogels=4, directions=3)
    with pytest.raises(FrameError, match=r"on the plane z = 0.0: affine map of axis x: degenerate"):
        Frame.from_lftoolbox(np.diag([4e-4, 4e-4, 2e-3, 2e-3, 1.0]), hogels=4, directions=3)


def _lftoolbox_array(shape=(3, 4, 5, 6, 4), seed=0):
    return np.random.default_rng(seed).integers(0, 65536, size=shape, dtype=np.uint16)  # (Nj, Ni, Nl, Nk, C)


def _check_read(lf, frame, array, h):
    nj, ni, nl, nk = array.shape[:4]
    assert lf.dtype == torch.float32 and tuple(lf.shape) == (3, nl * nj, nk * ni)  # the weight channel dropped
    j, i, l, k, c = np.meshgrid(*(np.arange(n) for n in (nj, ni, nl, nk, 3)), indexing="ij")
    want = array[j, i, l, k, c] / 65535.0
    np.testing.assert_allclose(lf.numpy()[c, l * nj + j, k * ni + i], want, rtol=1e-6)
    assert frame == Frame.from_lftoolbox(h, hogels=(nk, nl), directions=(ni, nj), name=frame.name)


def test_read_v7_mat(tmp_path):
    array, h = _lftoolbox_array(), _random_h(2)
    scipy.io.savemat(tmp_path / "rect.mat", {"LF": array, "RectOptions": {"RectCamIntrinsicsH": h},
                                             "LFMetadata": {"Camera": {"model": "F01"}}})
    lf, frame = read_lftoolbox(tmp_path / "rect.mat")
    _check_read(lf, frame, array, h)
    assert frame.name == "rect"


def test_read_v73_mat_is_hdf5_in_matlab_order(tmp_path):
    array, h = _lftoolbox_array(seed=1), _random_h(3)
    with h5py.File(tmp_path / "rect73.mat", "w", userblock_size=512) as fh:  # MATLAB's v7.3 layout
        fh.create_dataset("LF", data=array.T).attrs["MATLAB_class"] = np.bytes_("uint16")
        fh.create_group("RectOptions").create_dataset("RectCamIntrinsicsH", data=h.T).attrs["MATLAB_class"] = (
            np.bytes_("double"))
    _check_read(*read_lftoolbox(tmp_path / "rect73.mat"), array, h)


def test_read_plain_h5_and_unrectified_needs_h(tmp_path):
    array, h = _lftoolbox_array(shape=(3, 4, 5, 6, 3), seed=2), _random_h(4)
    with h5py.File(tmp_path / "plain.h5", "w") as fh:
        fh["LF"] = array
    with pytest.raises(FrameError, match=r"plain\.h5: no RectOptions\.RectCamIntrinsicsH .* pass the intrinsics as h="):
        read_lftoolbox(tmp_path / "plain.h5")
    _check_read(*read_lftoolbox(tmp_path / "plain.h5", h), array, h)


def test_read_errors_name_the_file(tmp_path):
    with pytest.raises(FrameError, match=r"missing\.mat: no such file"):
        read_lftoolbox(tmp_path / "missing.mat")
    scipy.io.savemat(tmp_path / "other.mat", {"Image": np.zeros((3, 3))})
    with pytest.raises(FrameError, match=r"other\.mat: no variable 'LF'"):
        read_lftoolbox(tmp_path / "other.mat")
    scipy.io.savemat(tmp_path / "flat.mat", {"LF": np.zeros((3, 3))})
    with pytest.raises(FrameError, match=r"flat\.mat: 'LF' must be a numeric array \(Nj, Ni, Nl, Nk\[, C\]\)"):
        read_lftoolbox(tmp_path / "flat.mat", np.eye(5))
    (tmp_path / "text.mat").write_text("not a mat file")
    with pytest.raises(FrameError, match=r"text\.mat: not a readable MATLAB file"):
        read_lftoolbox(tmp_path / "text.mat")
    array = _lftoolbox_array(shape=(2, 2, 3, 3, 3))
    h = _random_h(0)
    h[0, 1] = 1e-4
    scipy.io.savemat(tmp_path / "cross.mat", {"LF": array})
    with pytest.raises(FrameError, match=r"cross\.mat: LFToolbox intrinsics: H\[0, 1\]"):
        read_lftoolbox(tmp_path / "cross.mat", h)


def test_integral_layout_matches_views():
    array = _lftoolbox_array(shape=(2, 3, 4, 5, 1))
    image = integral_from_lftoolbox(array)
    assert image.shape == (1, 4 * 2, 5 * 3) and image[0, 3 * 2 + 1, 4 * 3 + 2] == array[1, 2, 3, 4, 0]


def test_read_calinfo_errors(tmp_path):
    with pytest.raises(FrameError, match=r"nope\.json: cannot read calibration file"):
        read_calinfo(tmp_path / "nope.json")
    (tmp_path / "cal.json").write_text(json.dumps({"LensletGridModel": {}}))
    with pytest.raises(FrameError, match=r"cal\.json: no EstCamIntrinsicsH"):
        read_calinfo(tmp_path / "cal.json")


def test_another_plane_is_suggested_only_where_it_holds_the_intrinsics():
    h = _random_h(5)
    h[0, 2] = 0.0  # s does not change with k on z = 0; on z = 1 it does (by H[2, 2])
    with pytest.raises(FrameError, match=r"z = 0.0: .*degenerate.*; another plane holds them \(z=1, for one\)"):
        Frame.from_lftoolbox(h, hogels=(9, 8), directions=(5, 5))
    assert Frame.from_lftoolbox(h, hogels=(9, 8), directions=(5, 5), z=1.0).hogels == (9, 8)
    h[2, 0] = 0.0  # no slope step between directions: no plane helps, and the message says none
    with pytest.raises(FrameError, match=r"degenerate") as info:
        Frame.from_lftoolbox(h, hogels=(9, 8), directions=(5, 5))
    assert "another plane" not in str(info.value)


@pytest.mark.parametrize("kind", ["v7", "v7-compressed", "v7.3"])
@pytest.mark.parametrize("damage", ["truncated", "corrupted"])
def test_truncated_or_corrupt_files_name_the_file(tmp_path, kind, damage):
    """scipy and h5py fail on damaged files with IndexError, zlib.error or OSError, none naming the file."""
    array, h = _lftoolbox_array(shape=(5, 5, 8, 9, 3)), _random_h(6)
    path = tmp_path / f"lf-{kind}.mat"
    if kind == "v7.3":
        with h5py.File(path, "w") as fh:
            fh.create_dataset("LF", data=array.T, compression="gzip", chunks=(1, 1, 2, 5, 5))
            fh.create_group("RectOptions")["RectCamIntrinsicsH"] = h
    else:
        scipy.io.savemat(path, {"LF": array, "RectOptions": {"RectCamIntrinsicsH": h}},
                         do_compression=kind == "v7-compressed")
    data = bytearray(path.read_bytes())
    if damage == "truncated":
        data = data[:len(data) // 100]
    else:
        data[len(data) // 2:len(data) // 2 + 200] = bytes(range(200))
    path.write_bytes(bytes(data))
    if damage == "corrupted" and kind == "v7":  # no checksum in an uncompressed v7 file: it reads, garbage and all
        assert read_lftoolbox(path)[0].shape == (3, 40, 45)
        return
    with pytest.raises(FrameError, match=rf"lf-{kind}\.mat: not a readable (MATLAB|HDF5)"):
        read_lftoolbox(path)
