"""LFToolbox intrinsics and saved light fields (lftorch.lftoolbox) against H applied to indices in numpy."""

import json
import os
import shutil
import subprocess
from pathlib import Path

import h5py
import numpy as np
import pytest
import scipy.io
import torch

from lftorch import Frame, FrameError
from lftorch.lftoolbox import integral_from_lftoolbox, read_calinfo, read_lftoolbox, write_lftoolbox

from data_paths import CALINFO, HCI, REASON  # noqa: E402

needs_calinfo = pytest.mark.skipif(not CALINFO.is_file(), reason=REASON)
needs_hci = pytest.mark.skipif(not HCI.is_dir(), reason=REASON)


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
    with pytest.raises(FrameError, match=r"on the plane z = 0: affine map of axis x: degenerate"):
        Frame.from_lftoolbox(np.diag([4e-4, 4e-4, 2e-3, 2e-3, 1.0]), hogels=4, directions=3, z=0.0)
    with pytest.raises(FrameError, match=r"no one plane holds each hogel's rays \(no slope step .*pass z="):
        Frame.from_lftoolbox(np.diag([4e-4, 4e-4, 2e-3, 2e-3, 1.0]), hogels=4, directions=3)
    with pytest.raises(FrameError, match=r"units must be one of \('m', 'mm'\), got 'cm'"):
        Frame.from_lftoolbox(_random_h(1), hogels=4, directions=3, units="cm")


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


def _camera_array_h(baseline=0.1, pitch=7e-4, shift=1.4e-2, cams=9, pixels=64):
    """A camera array's natural H, written from its optics: camera i at s = baseline·(i - centre) on z = 0 (so
    H[0, 2] = 0: a pixel index moves no position), pixel k's slope pitch·(k - centre) less the sensor shift that
    aims camera i at the focal plane z_f = baseline / shift."""
    h = np.eye(5)
    for pos, slope, cam, pix in ((0, 2, 0, 2), (1, 3, 1, 3)):
        h[pos, cam], h[pos, 4] = baseline, -baseline * (cams + 1) / 2
        h[slope, pix], h[slope, cam] = pitch, -shift
        h[slope, 4] = -pitch * (pixels + 1) / 2 + shift * (cams + 1) / 2
    return h


def test_camera_array_h_lands_on_its_focal_plane():
    h = _camera_array_h()
    frame = Frame.from_lftoolbox(h, hogels=(64, 64), directions=(9, 9))
    assert frame.z == pytest.approx(0.1 / 1.4e-2, rel=1e-12)  # where every camera's pixel k sees the same point
    assert frame.hogel_depth == pytest.approx((0, 0), abs=1e-12) and frame.convergence_z == pytest.approx((0, 0))
    assert np.abs(frame.to_lftoolbox() - h).max() < 1e-15
    # millimetres: positions ×1000, slopes as they were, the same rays
    in_mm = Frame.from_lftoolbox(h, hogels=(64, 64), directions=(9, 9), units="mm")
    assert in_mm.z == pytest.approx(1000 * frame.z) and in_mm.size == pytest.approx(tuple(1000 * w for w in frame.size))
    assert in_mm.fov_deg == pytest.approx(frame.fov_deg) and np.abs(in_mm.to_lftoolbox("mm") - h).max() < 1e-15
    h[1, 1] = 0.12  # the axes' focal planes differ: no one plane, and the message says where each is
    with pytest.raises(FrameError, match=r"x: z = 7.14286, y: z = 8.57143\): pass z="):
        Frame.from_lftoolbox(h, hogels=(64, 64), directions=(9, 9))
    assert Frame.from_lftoolbox(h, hogels=(64, 64), directions=(9, 9), z=8.0).z == 8.0


@pytest.fixture(scope="module")
def hci_crop():
    from lftorch.data import read_hci
    from lftorch.frame import crop_light_field

    return crop_light_field(*read_hci(HCI), hogels=(200, 264, 300, 348))


@needs_hci
@pytest.mark.parametrize("version", ["v7", "v7.3"])
@pytest.mark.parametrize("order", ["direction", "camera"])
def test_an_hci_scene_written_in_mm_reads_back_identically(tmp_path, hci_crop, version, order):
    lf, frame = hci_crop
    weight = torch.rand(1, *frame.image_shape)
    path = tmp_path / "antinous.mat"
    write_lftoolbox(path, lf, frame, units="mm", order=order, weight=weight, version=version)
    back, got, w = read_lftoolbox(path, units="mm", order=order, weight=True)
    assert torch.equal(back, lf) and torch.equal(w, weight)
    assert got.z == pytest.approx(frame.z, rel=1e-12)
    for axis in (0, 1):
        assert torch.allclose(got.affine(axis), frame.affine(axis), rtol=1e-12, atol=1e-12)
    # in metres, as LFToolbox reads it: 1000× smaller positions, the same slopes
    in_m = read_lftoolbox(path, order=order)[1]
    assert in_m.z == pytest.approx(frame.z / 1000, rel=1e-12) and in_m.fov_deg == pytest.approx(frame.fov_deg)
    # camera order: the file's first camera (i = j = 1) is HCI's input_Cam000, whose position s is the smallest
    h = read_lftoolbox(path, order="direction", h=None)[1].to_lftoolbox()
    if order == "camera":
        assert h[0, 0] > 0 and h[1, 1] > 0
    else:
        assert h[0, 0] < 0 and h[1, 1] < 0


def test_write_is_the_layout_read_expects_and_uint16_rounds(tmp_path):
    frame = Frame(hogels=(6, 5), directions=(3, 4), fov_deg=20, size=2.0)
    lf = torch.rand(3, *frame.image_shape)
    write_lftoolbox(tmp_path / "a.mat", lf, frame, dtype="uint16")
    raw = scipy.io.loadmat(tmp_path / "a.mat")["LF"]
    assert raw.shape == (4, 3, 5, 6, 3) and raw.dtype == np.uint16  # (Nj, Ni, Nl, Nk, C)
    assert raw[2, 1, 3, 4, 0] == round(float(lf[0, 3 * 4 + 2, 4 * 3 + 1]) * 65535)
    back, got = read_lftoolbox(tmp_path / "a.mat")
    assert (back - lf).abs().max() <= 0.5 / 65535 + 1e-7 and got.hogels == frame.hogels


def test_write_errors_leave_the_old_file(tmp_path):
    frame = Frame(hogels=(6, 5), directions=(3, 4), fov_deg=20, size=2.0)
    lf = torch.rand(3, *frame.image_shape)
    path = tmp_path / "keep.mat"
    write_lftoolbox(path, lf, frame)
    before = path.read_bytes()
    for kwargs, match in (({"lf": lf[:, :-1]}, "lf must be"), ({"weight": torch.rand(3, 20, 18)}, "weight must be"),
                          ({"order": "views"}, "order must be"), ({"version": "v6"}, "version must be"),
                          ({"dtype": "uint8"}, "dtype must be"), ({"units": "cm"}, "units must be"),
                          ({"lf": lf.masked_fill(lf > 0.9, float("nan")), "dtype": "uint16"}, "non-finite")):
        with pytest.raises((ValueError, FrameError), match=match):
            write_lftoolbox(path, **{"lf": lf, "frame": frame, **kwargs})
    assert path.read_bytes() == before and sorted(p.name for p in tmp_path.iterdir()) == ["keep.mat"]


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


@pytest.mark.skipif(shutil.which("octave-cli") is None, reason="octave-cli is not installed")
def test_octave_reads_a_written_file_as_lftoolbox_does(tmp_path):
    """Octave loads the file with MATLAB's `load`: LF(j, i, l, k, c) and H * [i; j; k; l; 1] (1-based) must be the
    integral pixel and the frame's ray of the same sample."""
    h = _camera_array_h(pixels=6, cams=3)
    frame = Frame.from_lftoolbox(h, hogels=(6, 5), directions=(3, 4))
    lf = torch.rand(3, *frame.image_shape)
    weight = torch.rand(1, *frame.image_shape)
    write_lftoolbox(tmp_path / "lf.mat", lf, frame, weight=weight)
    samples = [(1, 1, 1, 1, 1), (3, 4, 6, 5, 2), (2, 3, 4, 2, 4)]  # (i, j, k, l, c), 1-based
    script = "load('lf.mat'); H = RectOptions.RectCamIntrinsicsH; out = [];" + "".join(
        f" out(end+1, :) = [double(LF({j}, {i}, {l}, {k}, {c})), (H * [{i}; {j}; {k}; {l}; 1])'];"
        for i, j, k, l, c in samples) + " save('-v7', 'out.mat', 'out');"
    run = subprocess.run(["octave-cli", "--no-gui", "--eval", script], cwd=tmp_path, capture_output=True, text=True,
                         timeout=120)
    assert run.returncode == 0, run.stderr
    out = scipy.io.loadmat(tmp_path / "out.mat")["out"]
    image = torch.cat([lf, weight])
    for (i, j, k, l, c), row in zip(samples, out):
        assert row[0] == pytest.approx(float(image[c - 1, (l - 1) * 4 + (j - 1), (k - 1) * 3 + (i - 1)]), abs=1e-7)
        # the frame's ray of hogel (k-1, l-1), direction (i-1, j-1), positions moved from its plane onto z = 0
        (ax, bx, x0), (cx, dx, t0x), _ = frame.affine(0).tolist()
        (ay, by, y0), (cy, dy, t0y), _ = frame.affine(1).tolist()
        tx, ty = t0x + cx * (k - 1) + dx * (i - 1), t0y + cy * (l - 1) + dy * (j - 1)
        x, y = x0 + ax * (k - 1) + bx * (i - 1) - frame.z * tx, y0 + ay * (l - 1) + by * (j - 1) - frame.z * ty
        assert row[1:5] == pytest.approx([x, y, tx, ty], abs=1e-12)


def _lftoolbox_dir():
    """A checkout of LFToolbox (github.com/doda42/LFToolbox) named by $LFTOOLBOX, with LFFiltShiftSum.m in it."""
    folder = Path(os.environ.get("LFTOOLBOX", "/nonexistent"))
    return folder if (folder / "LFFiltShiftSum.m").is_file() else None


@pytest.mark.skipif(shutil.which("octave-cli") is None or _lftoolbox_dir() is None,
                    reason="needs octave-cli and an LFToolbox checkout named by $LFTOOLBOX")
def test_lffiltshiftsum_of_a_written_file_is_lftorchs_translate_and_mean(tmp_path):
    """LFToolbox's LFFiltShiftSum (its own code, in Octave) refocuses the file by shifting view (j, i) by
    slope·N/(N-1)·(index - centre) samples and taking the weight-normalised sum; lftorch's is translate onto
    z + Δz (per direction step a shift of -Δz·Δt/p hogels) and the same weighted mean over directions. Octave 7 has
    no griddedInterpolant nor sum(x, [1 2], 'omitnan'): tests/octave has stand-ins (interpn; clamped queries, for
    'nearest' extrapolation)."""
    from lftorch import translate
    from lftorch.layout import to_views

    frame = Frame(hogels=(13, 11), directions=5, fov_deg=20, size=(2.6, 2.2))
    gen = torch.Generator().manual_seed(7)
    lf = torch.rand(3, *frame.image_shape, generator=gen)
    weight = 0.5 + torch.rand(1, *frame.image_shape, generator=gen)
    write_lftoolbox(tmp_path / "lf.mat", lf, frame, weight=weight)
    slope = 0.3
    tool = _lftoolbox_dir()
    probe = subprocess.run(["octave-cli", "--eval", "disp(exist('griddedInterpolant'))"], capture_output=True,
                           text=True, timeout=120)
    shims = f"addpath('{Path(__file__).parent / 'octave'}');" if probe.stdout.split()[:1] == ["0"] else ""
    script = (f"{shims} addpath('{tool}'); addpath('{tool / 'SupportFunctions'}'); load('lf.mat');"
              f" img = double(LFFiltShiftSum(LF, {slope})); save('-v7', 'out.mat', 'img');")
    run = subprocess.run(["octave-cli", "--no-gui", "--eval", script], cwd=tmp_path, capture_output=True, text=True,
                         timeout=300)
    assert run.returncode == 0, run.stderr
    img = scipy.io.loadmat(tmp_path / "out.mat")["img"]  # (Nl, Nk, C + weight)
    # lftorch: per direction step LFFiltShiftSum reads slope·5/4 samples further on; translate reads -Δz·Δt/p
    dz = -slope * 5 / 4 * frame.hogel_pitch[0] / frame.angular_step[0]
    dst = frame.replace(z=frame.z + dz)
    moved, mask = translate(torch.cat([lf * weight, weight])[None].double(), frame, dst, return_mask=True)
    views, valid = to_views(moved[0], dst), to_views(mask[0].double(), dst)
    refocus = (views[:3].sum((1, 2)) / views[3:].sum((1, 2))).permute(1, 2, 0).numpy()
    inside = (valid[0] > 0).all(0).all(0).numpy()  # hogels every view's shifted sample lies inside of
    assert inside.sum() > 0.3 * inside.size
    np.testing.assert_allclose(img[..., :3][inside], refocus[inside], atol=2e-6, rtol=0)
