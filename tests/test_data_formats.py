"""Deep-learning formats of lftorch.data: default-collate batches, the labelled HCI dataset, PFM writing,
camera order and plenopticam's view names."""

from pathlib import Path

import numpy as np
import pytest
import torch
from torch.utils.data import DataLoader

from lftorch import Frame, io, translate
from lftorch.data import HCIDataset, LightFieldFolder, read_hci, read_pfm, read_views, write_pfm
from lftorch.frame import crop_light_field
from lftorch.layout import to_views

from data_paths import HCI, REASON  # noqa: E402

needs_data = pytest.mark.skipif(not HCI.is_dir(), reason=REASON)
SMALL = Frame(hogels=(4, 3), directions=(3, 2), fov_deg=30, size=(2.0, 1.5), name="small")


def test_folder_items_batch_with_the_default_collate(tmp_path):
    SMALL.save(tmp_path / "frame.json")
    images = [torch.rand(3, *SMALL.image_shape) for _ in range(3)]
    for k, image in enumerate(images):
        io.write_image(tmp_path / f"lf{k}.exr", image)
    batches = list(DataLoader(LightFieldFolder(tmp_path), batch_size=2, num_workers=2))
    assert [b["lf"].shape[0] for b in batches] == [2, 1]
    assert batches[0]["frame"] == [SMALL, SMALL] and batches[1]["path"] == [str(tmp_path / "lf2.exr")]
    torch.testing.assert_close(torch.cat([b["lf"] for b in batches]), torch.stack(images), atol=1e-3, rtol=0)


def test_write_pfm_round_trips(tmp_path):
    gray = torch.randn(5, 7)
    write_pfm(tmp_path / "g.pfm", gray)
    assert torch.equal(read_pfm(tmp_path / "g.pfm"), gray)
    write_pfm(tmp_path / "g1.pfm", gray[None].numpy())
    assert torch.equal(read_pfm(tmp_path / "g1.pfm"), gray)
    colour = torch.randn(3, 4, 6)
    write_pfm(tmp_path / "c.pfm", colour)
    assert torch.equal(read_pfm(tmp_path / "c.pfm"), colour)
    # the layout on disk is the format's: header, then little-endian rows bottom-up
    raw = (tmp_path / "g.pfm").read_bytes()
    assert raw.startswith(b"Pf\n7 5\n-1.0\n")
    assert np.array_equal(np.frombuffer(raw[len(b"Pf\n7 5\n-1.0\n"):], "<f4").reshape(5, 7), gray.numpy()[::-1])
    with pytest.raises(ValueError, match=r"bad\.pfm: a PFM holds"):
        write_pfm(tmp_path / "bad.pfm", torch.zeros(2, 3, 3))
    assert not (tmp_path / "bad.pfm").exists()


def _small_scene(folder: Path, gt: torch.Tensor | None, side: int = 6, seed: int = 0) -> list[torch.Tensor]:
    """An HCI-style scene of 3×3 cameras of ``side``² pixels (parameters as HCI writes them), with ``gt`` as its
    ground truth if given; returns the views as read back, camera by camera."""
    folder.mkdir()
    (folder / "parameters.cfg").write_text(
        "[intrinsics]\nfocal_length_mm = 100.0\nimage_resolution_x_px = {0}\nimage_resolution_y_px = {0}\n"
        "sensor_size_mm = 35.0\nfstop = 100.0\n\n[extrinsics]\nnum_cams_x = 3\nnum_cams_y = 3\nbaseline_mm = 100.0\n"
        "focus_distance_m = 7.0\n\n[meta]\nscene = {1}\ndisp_min = -1.0\ndisp_max = 1.0\n".format(side, folder.name))
    gen = torch.Generator().manual_seed(seed)
    views = []
    for cam in range(9):
        io.write_image(folder / f"input_Cam{cam:03d}.png", torch.rand(3, side, side, generator=gen))
        views.append(io.read_image(folder / f"input_Cam{cam:03d}.png"))
    if gt is not None:
        write_pfm(folder / "gt_disp_lowres.pfm", gt)
    return views


def test_hci_dataset_items_are_labelled_and_batch(tmp_path):
    gt = torch.randn(6, 6)
    gt[0, 0] = float("nan")  # a pixel without ground truth
    views = _small_scene(tmp_path / "a_scene", gt)
    _small_scene(tmp_path / "b_test_scene", None, seed=1)
    ds = HCIDataset(tmp_path)
    assert [Path(p).name for p in ds.scenes] == ["a_scene", "b_test_scene"]
    batch = next(iter(DataLoader(ds, batch_size=2, num_workers=1)))
    frame = read_hci(tmp_path / "a_scene")[1]
    assert batch["lf"].shape == (2, 3, 18, 18) and batch["frame"] == [frame, frame.replace(name="b_test_scene")]
    assert torch.equal(to_views(batch["lf"][0], frame, order="camera")[:, 1, 2], views[1 * 3 + 2])
    expected_mask = torch.ones(1, 6, 6)
    expected_mask[0, 0, 0] = 0
    assert torch.equal(batch["mask"][0], expected_mask) and bool((batch["mask"][1] == 0).all())
    assert torch.equal(batch["disparity"][0], torch.nan_to_num(gt, nan=0.0)[None])
    assert bool((batch["disparity"][1] == 0).all()) and batch["disparity"].dtype == torch.float32
    (tmp_path / "empty").mkdir()
    with pytest.raises(FileNotFoundError, match="no HCI scene"):
        HCIDataset(tmp_path / "empty")


@needs_data
@pytest.mark.slow
def test_hci_dataset_reads_antinous_with_its_ground_truth():
    item = HCIDataset(HCI)[0]
    assert item["lf"].shape == (3, 512 * 9, 512 * 9) and item["frame"].name == "antinous"
    assert torch.equal(item["disparity"][0], read_pfm(HCI / "gt_disp_lowres.pfm"))
    assert bool((item["mask"] == 1).all())
    cams = to_views(*read_hci(HCI, order="camera"))
    for row, col in ((0, 0), (2, 7)):
        assert torch.equal(cams[:, row, col], io.read_image(HCI / f"input_Cam{9 * row + col:03d}.png"))


def test_hci_camera_order(tmp_path):
    views = _small_scene(tmp_path / "scene", None, side=12)
    lf, frame = read_hci(tmp_path / "scene", order="camera")
    direction_lf, direction_frame = read_hci(tmp_path / "scene")
    for row in range(3):
        for col in range(3):
            assert torch.equal(to_views(lf, frame)[:, row, col], views[3 * row + col])
            assert torch.equal(to_views(direction_lf, direction_frame)[:, 2 - row, 2 - col], views[3 * row + col])
    assert frame == direction_frame.replace(flip_directions=(True, True))
    # the camera-order frame is exact: translating in either order gives the same rays, crops included
    for window in (None, (2, 10, 3, 12)):
        small, small_frame = crop_light_field(lf, frame, hogels=window)
        small_d, small_d_frame = crop_light_field(direction_lf, direction_frame, hogels=window)
        moved = translate(small, small_frame, small_frame.moved(900.0, keep="convergence"), dz=900.0)
        moved_d = translate(small_d, small_d_frame, small_d_frame.moved(900.0, keep="convergence"), dz=900.0)
        assert float((moved_d != 0).float().mean()) > 0.5
        torch.testing.assert_close(to_views(moved, small_frame), to_views(moved_d, small_d_frame, order="camera"),
                                   atol=1e-6, rtol=0)
    with pytest.raises(ValueError, match="order must be one of"):
        read_hci(tmp_path / "scene", order="row-major")


def test_plenopticam_view_names(tmp_path):
    views = {}
    for row in range(3):
        for col in range(2):
            views[row, col] = torch.rand(3, 4, 5)
            io.write_image(tmp_path / f"{row:02d}_{col:02d}.png", views[row, col])
            views[row, col] = io.read_image(tmp_path / f"{row:02d}_{col:02d}.png")
    lf, frame = read_views(tmp_path)
    assert frame.hogels == (5, 4) and frame.directions == (2, 3)
    directions = to_views(lf, frame)
    cams, cam_frame = read_views(tmp_path, order="camera")
    for (row, col), image in views.items():
        assert torch.equal(directions[:, 2 - row, 1 - col], image)
        assert torch.equal(to_views(cams, cam_frame)[:, row, col], image)


# ------------------------------------------------------------------------------------------- PFM as HCI reads it


def _pfm_bytes(values: np.ndarray, scale: float) -> bytes:
    """A one-channel PFM written by hand: rows bottom-up, byte order from the scale's sign."""
    order = "<f4" if scale < 0 else ">f4"
    return f"Pf\n{values.shape[1]} {values.shape[0]}\n{scale}\n".encode() + values[::-1].astype(order).tobytes()


@pytest.mark.parametrize("scale", [-1.0, 1.0, -0.5, 4.0])
def test_read_pfm_honours_the_scale_magnitude_as_hci_reads_it(tmp_path, scale):
    """HCI's file_io.read_pfm multiplies by |scale| (was: the magnitude ignored, only its sign read)."""
    stored = np.arange(12, dtype=np.float32).reshape(3, 4) - 5.5
    (tmp_path / "d.pfm").write_bytes(_pfm_bytes(stored, scale))
    assert np.array_equal(read_pfm(tmp_path / "d.pfm").numpy(), stored * abs(scale))
    assert np.array_equal(io.read_image(tmp_path / "d.pfm")[0].numpy(), stored * abs(scale))


@pytest.mark.parametrize("body,message", [
    (b"Pf\n4 3\n-1.0\n" + bytes(47), r"PFM holds 47 bytes of pixels, its header \(4×3×1 float32\) says 48"),
    (b"Pf\n4 3\n-1.0\n" + bytes(52), r"PFM holds 52 bytes"),
    (b"Pf\n4 3\n0\n" + bytes(48), r"scale 0"),
    (b"Pf\nfour 3\n-1.0\n" + bytes(48), r"bad PFM header"),
    (b"Pf\n# made by hand\n4 3\n-1.0\n" + bytes(48), None),  # a comment line is skipped, as HCI's reader does
])
def test_bad_pfm_files_are_errors_naming_the_file(tmp_path, body, message):
    """Was: "buffer size must be a multiple of element size", without the path."""
    (tmp_path / "cut.pfm").write_bytes(body)
    if message is None:
        assert read_pfm(tmp_path / "cut.pfm").shape == (3, 4)
        return
    with pytest.raises(ValueError, match=rf"cut\.pfm: .*{message}"):
        read_pfm(tmp_path / "cut.pfm")


def test_pfm_through_write_image_round_trips_and_is_read_by_hand(tmp_path):
    image = torch.randn(3, 5, 4)
    io.write_image(tmp_path / "c.pfm", image)
    assert torch.equal(io.read_image(tmp_path / "c.pfm"), image)
    raw = (tmp_path / "c.pfm").read_bytes()
    head = b"PF\n4 5\n-1.0\n"
    assert raw.startswith(head)
    assert np.array_equal(np.frombuffer(raw[len(head):], "<f4").reshape(5, 4, 3)[::-1], image.permute(1, 2, 0).numpy())


# ------------------------------------------------------------------------------------ a Lytro folder's calibration


def _lytro_folder(folder: Path, h: np.ndarray, views=(3, 2), pixels=(5, 4), grid=None) -> dict:
    """Views ``IMG_NNN_RR_CC.png`` (1-based) and a CalInfo.json with ``h`` and a lenslet grid model."""
    import json

    folder.mkdir()
    images = {}
    for row in range(1, views[1] + 1):
        for col in range(1, views[0] + 1):
            image = torch.rand(3, pixels[1], pixels[0])
            io.write_image(folder / f"IMG_{row * 10 + col:03d}_{row:02d}_{col:02d}.png", image, format="uint16")
            images[row, col] = io.read_image(folder / f"IMG_{row * 10 + col:03d}_{row:02d}_{col:02d}.png")
    grid = grid or {"UMax": pixels[0], "VMax": pixels[1], "HSpacing": 1.0, "VSpacing": 1.0}
    (folder / "CalInfo.json").write_text(json.dumps({"LensletGridModel": grid, "EstCamIntrinsicsH": h.tolist()}))
    return images


H_LYTRO = np.array([[3.5e-4, 0, -5.4e-5, 0, 8.2e-3], [0, 3.2e-4, 0, -6.4e-5, 1.0e-2],
                    [-1.4e-3, 0, 1.9e-3, 0, -0.35], [0, -1.25e-3, 0, 1.9e-3, -0.352], [0, 0, 0, 0, 1]])


@pytest.mark.parametrize("order", ["direction", "camera"])
def test_lytro_views_take_the_rays_of_the_calibration_beside_them(tmp_path, order):
    """Was: CalInfo.json ignored and a 10° fov invented. Every pixel of every view carries the ray H gives its 1-based
    indices [i = CC, j = RR, k = column + 1, l = row + 1] (views at the calibrated size)."""
    images = _lytro_folder(tmp_path / "IMG", H_LYTRO)
    lf, frame = read_views(tmp_path / "IMG", order=order)
    assert frame.hogels == (5, 4) and frame.directions == (3, 2)
    views = to_views(lf, frame)
    for (row, col), image in images.items():
        ay, ax = (row - 1, col - 1) if order == "camera" else (2 - row, 3 - col)
        assert torch.equal(views[:, ay, ax], image)
        for axis, (j, n) in enumerate(((ax, 5), (ay, 4))):
            for hogel in (0, n - 1):
                x, t, _ = (frame.affine(axis) @ torch.tensor([hogel, j, 1.0], dtype=torch.float64)).tolist()
                idx = np.array([col, row, hogel + 1, hogel + 1, 1.0])
                ray = H_LYTRO @ idx
                assert abs(x - ray[axis]) < 1e-12 and abs(t - ray[axis + 2]) < 1e-12


def test_resized_lytro_views_span_the_calibrated_lenslet_grid(tmp_path):
    """Views of 6×5 pixels from a decode of 9×10 lenslets (hex grid: 8 per row × HSpacing/VSpacing = 9): the
    outer pixel edges are the outer lenslet edges, every slope as calibrated."""
    grid = {"UMax": 8, "VMax": 10, "HSpacing": 9.0, "VSpacing": 8.0}
    _lytro_folder(tmp_path / "IMG", H_LYTRO, pixels=(6, 5), grid=grid)
    _, frame = read_views(tmp_path / "IMG")
    for axis, (n_view, n_cal, index) in enumerate(((6, 9, 2), (5, 10, 1))):
        # direction 1 (direction order) is view column CC = 3 + 1 - 2 = 2 along x, row RR = 2 + 1 - 2 = 1 along y
        edges = [(frame.affine(axis) @ torch.tensor([e, 1.0, 1.0], dtype=torch.float64))[0].item()
                 for e in (-0.5, n_view - 0.5)]
        # the calibrated decode's outer lenslet edges, 1-based k = 0.5 and n_cal + 0.5, seen through that pixel
        cal = [H_LYTRO[axis, 2 + axis] * k + H_LYTRO[axis, axis] * index + H_LYTRO[axis, 4] for k in (0.5, n_cal + 0.5)]
        assert np.allclose(edges, cal, rtol=0, atol=1e-12)
        assert abs(frame.affine(axis)[1, 1].item() + H_LYTRO[2 + axis, axis]) < 1e-15  # slope step as calibrated


def test_a_lytro_calibration_without_a_grid_model_is_an_error_naming_it(tmp_path):
    _lytro_folder(tmp_path / "IMG", H_LYTRO, grid={"UMax": 5})
    with pytest.raises(Exception, match=r"CalInfo\.json: no LensletGridModel"):
        read_views(tmp_path / "IMG")
