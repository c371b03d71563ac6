"""Light-field folders and real captures (../shared/data)."""

import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
import torch
from torch.utils.data import DataLoader
from torch.utils.data.distributed import DistributedSampler

from lftorch import Frame, io, translate
from lftorch.cli import main
from lftorch.data import (LightFieldFolder, collate_light_fields, hci_depth_to_disparity, hci_disparity_to_depth,
                          hci_frame, read_hci, read_hci_parameters, read_pfm, read_views)
from lftorch.layout import to_views

from data_paths import DATA, REASON
HCI = DATA / "hci" / "antinous"
LYTRO = DATA / "lytro" / "IMG_0001"
needs_data = pytest.mark.skipif(not HCI.is_dir(), reason=REASON)

SMALL = Frame(hogels=(4, 3), directions=(3, 2), fov_deg=30, size=(2.0, 1.5), name="small")


def _folder(root: Path, count=5):
    """``count`` light fields: odd ones with NAME.json, the others under a folder frame.json."""
    (root / "sub").mkdir(parents=True)
    SMALL.save(root / "sub" / "frame.json")
    paths = []
    for k in range(count):
        lf = torch.full((3, *SMALL.image_shape), k / 10) + torch.rand(3, *SMALL.image_shape) * 0.01
        path = root / f"lf{k}.exr" if k % 2 else root / "sub" / f"lf{k}.exr"
        io.write_image(path, lf)
        if k % 2:
            SMALL.replace(name=f"own{k}").save(io.frame_path(path))
        paths.append(path)
    return sorted(paths)


def test_folder_dataset_and_dataloader_with_workers(tmp_path):
    paths = _folder(tmp_path)
    ds = LightFieldFolder(tmp_path)
    assert [Path(p) for p in ds.files] == sorted(paths)
    item = ds[0]
    assert item["lf"].shape == (3, 6, 12) and item["lf"].dtype == torch.float32 and isinstance(item["frame"], Frame)
    assert ds.frames[[str(f) for f in ds.files].index(str(tmp_path / "lf1.exr"))].name == "own1"
    assert ds.frames[[str(f) for f in ds.files].index(str(tmp_path / "sub" / "lf0.exr"))].name == "small"
    loader = DataLoader(ds, batch_size=2, num_workers=2, collate_fn=collate_light_fields)
    batches = list(loader)
    assert [b["lf"].shape[0] for b in batches] == [2, 2, 1]
    assert all(isinstance(f, Frame) for b in batches for f in b["frame"])
    got = torch.cat([b["lf"] for b in batches])
    torch.testing.assert_close(got, torch.stack([ds[i]["lf"] for i in range(len(ds))]))


def test_distributed_sampler_partitions_the_folder(tmp_path):
    _folder(tmp_path, count=6)
    ds = LightFieldFolder(tmp_path)
    shards = [list(DistributedSampler(ds, num_replicas=2, rank=r, shuffle=False)) for r in (0, 1)]
    assert sorted(shards[0] + shards[1]) == list(range(6)) and not set(shards[0]) & set(shards[1])


def test_folder_errors_name_the_file(tmp_path):
    _folder(tmp_path, count=2)
    io.write_image(tmp_path / "lonely.png", torch.zeros(3, 2, 2))
    with pytest.raises(FileNotFoundError, match=r"lonely\.png: no frame"):
        LightFieldFolder(tmp_path)
    (tmp_path / "lonely.png").unlink()
    io.write_image(tmp_path / "wrong.exr", torch.zeros(3, 5, 5))
    SMALL.save(tmp_path / "wrong.json")
    (tmp_path / "corrupt.exr").write_bytes(b"not an image")
    SMALL.save(tmp_path / "corrupt.json")
    ds = LightFieldFolder(tmp_path)
    names = [Path(f).name for f in ds.files]
    with pytest.raises(ValueError, match=r"wrong\.exr: image is 5×5 pixels"):
        ds[names.index("wrong.exr")]
    with pytest.raises(OSError, match=r"corrupt\.exr"):
        ds[names.index("corrupt.exr")]
    lenient = LightFieldFolder(tmp_path, on_error="return")
    assert "error" in lenient[names.index("corrupt.exr")] and "lf" in lenient[names.index("lf1.exr")]


def test_translate_folder_is_resumable_and_skips_bad_files(tmp_path, capsys):
    src_dir, out_dir = tmp_path / "in", tmp_path / "out"
    _folder(src_dir, count=5)
    (src_dir / "sub" / "broken.exr").write_bytes(b"garbage")
    dst = SMALL.replace(z=0.3, hogels=(3, 3), name="dst")
    dst.save(tmp_path / "dst.json")
    args = ["translate-folder", str(src_dir), str(out_dir), "--dst", str(tmp_path / "dst.json"), "--workers", "2",
            "--batch", "2", "--no-progress"]
    assert main(args) == 1
    captured = capsys.readouterr()
    assert "translated 5, skipped 0 (already done), failed 1" in captured.out and "broken.exr" in captured.err
    for k in range(5):
        rel = f"lf{k}.exr" if k % 2 else f"sub/lf{k}.exr"
        out, frame = io.read_light_field(out_dir / rel)
        assert frame == dst
        expected = translate(io.read_image(src_dir / rel), SMALL, dst)
        torch.testing.assert_close(out, expected, atol=1e-6, rtol=0)
    assert main(args) == 1
    assert "translated 0, skipped 5 (already done), failed 1" in capsys.readouterr().out
    (src_dir / "sub" / "broken.exr").unlink()
    assert main(args) == 0


def test_translate_folder_under_torchrun_shards_the_work(tmp_path):
    src_dir, out_dir = tmp_path / "in", tmp_path / "out"
    _folder(src_dir, count=5)
    SMALL.replace(z=0.2).save(tmp_path / "dst.json")
    proc = subprocess.run([sys.executable, "-m", "torch.distributed.run", "--nproc-per-node", "2", "-m", "lftorch",
                           "translate-folder", str(src_dir), str(out_dir), "--dst", str(tmp_path / "dst.json"),
                           "--workers", "0", "--no-progress"], capture_output=True, text=True, timeout=300)
    assert proc.returncode == 0, proc.stderr
    counts = sorted(int(line.split()[1].rstrip(",")) for line in proc.stdout.splitlines() if line.startswith("translated"))
    assert counts == [2, 3]  # files 0, 2, 4 for rank 0; 1, 3 for rank 1 (the sampler's padding repeat dropped)
    assert len(list(out_dir.rglob("*.exr"))) == 5


# --------------------------------------------------------------------------- HCI


def test_every_hci_parameters_file_parses():
    files = sorted((DATA / "hci" / "parameters").rglob("parameters.cfg")) + [HCI / "parameters.cfg"]
    if not files[:-1]:
        pytest.skip(REASON)
    assert len(files) == 13
    for path in files:
        params = read_hci_parameters(path)
        frame = hci_frame(params)
        extr = params["extrinsics"]
        assert frame.hogels == (512, 512) and frame.directions == (9, 9) and frame.convergence == 0.0
        assert frame.z == pytest.approx(extr["focus_distance_m"] * 1000)
        assert frame.angular_step[0] == pytest.approx(extr["baseline_mm"] / frame.z)  # one camera step
        assert params["meta"]["disp_min"] < params["meta"]["disp_max"]
        d = torch.tensor([params["meta"]["disp_min"], 0.0, params["meta"]["disp_max"]], dtype=torch.float64)
        depth = hci_disparity_to_depth(d, params)
        assert float(depth[1]) == pytest.approx(frame.z)
        torch.testing.assert_close(hci_depth_to_disparity(depth, params), d)


def test_parameters_errors(tmp_path):
    (tmp_path / "p.cfg").write_text("[intrinsics]\nfocal_length_mm = 100\n")
    with pytest.raises(ValueError, match=r"p\.cfg: \[intrinsics\] image_resolution_x_px is missing"):
        read_hci_parameters(tmp_path / "p.cfg")


def test_read_pfm(tmp_path):
    image = np.arange(12, dtype=np.float32).reshape(3, 4)
    (tmp_path / "a.pfm").write_bytes(b"Pf\n4 3\n-1.0\n" + image[::-1].astype("<f4").tobytes())
    assert torch.equal(read_pfm(tmp_path / "a.pfm"), torch.from_numpy(image))
    (tmp_path / "b.pfm").write_bytes(b"P6\n")
    with pytest.raises(ValueError, match=r"b\.pfm: not a PFM file"):
        read_pfm(tmp_path / "b.pfm")


def _spread(lf, frame, margin=12):
    """Per-hogel standard deviation over the directions (mean over channels), border hogels left out."""
    views = to_views(lf, frame)
    spread = views.reshape(views.shape[0], -1, *views.shape[-2:]).std(dim=1).mean(0)
    return spread[margin:-margin, margin:-margin]


@needs_data
def test_hci_translation_to_a_disparity_depth_aligns_the_views():
    lf, frame = read_hci(HCI)
    assert lf.shape == (3, 512 * 9, 512 * 9) and frame.size == (2450.0, 2450.0) and frame.z == 7000.0
    params = read_hci_parameters(HCI / "parameters.cfg")
    gt = read_pfm(HCI / "gt_disp_lowres.pfm")[12:-12, 12:-12]
    assert params["meta"]["disp_min"] <= float(gt.min()) and float(gt.max()) <= params["meta"]["disp_max"]
    before = _spread(lf, frame)

    def refocused(d):
        depth = float(hci_disparity_to_depth(torch.tensor(float(d)), params))
        # keep the centre camera's framing, so that hogel i is still its pixel i
        dst = frame.replace(z=depth, size=tuple(s * depth / frame.z for s in frame.size))
        return _spread(translate(lf, frame, dst), dst)

    for d in (1.0, 2.0):
        at = (gt - d).abs() < 0.15
        assert int(at.sum()) > 1000
        after = refocused(d)
        assert float(after[at].mean()) < 0.35 * float(before[at].mean())  # the spread collapses ...
        assert float(refocused(-d)[at].mean()) > 2 * float(after[at].mean())  # ... at that depth only


@needs_data
def test_hci_view_order():
    lf, frame = read_views(HCI)
    assert frame == hci_frame(read_hci_parameters(HCI / "parameters.cfg"))
    views = to_views(lf, frame)
    # direction (ay, ax) = camera (8 - row, 8 - col); camera 9·row + col
    assert torch.equal(views[:, 1, 2], io.read_image(HCI / f"input_Cam{9 * 7 + 6:03d}.png"))


@needs_data
def test_lytro_capture_loads():
    lf, frame = read_views(LYTRO)
    assert frame.hogels == (256, 256) and frame.directions == (10, 10) and lf.shape == (3, 2560, 2560)
    views = to_views(lf, frame)
    assert torch.equal(views[:, 9 - 2, 9 - 4], io.read_image(next(LYTRO.glob("IMG_0001_*_03_05.png"))))
    lf2, frame2 = read_views(LYTRO, fov_deg=12.0, size=5.0)
    assert frame2.fov_deg == (12.0, 12.0) and frame2.size == (5.0, 5.0) and torch.equal(lf2, lf)


def test_stanford_folder(tmp_path):
    cams = {}
    for row in range(2):
        for col in range(3):
            img = torch.rand(3, 4, 5)
            io.write_image(tmp_path / f"out_{row:02d}_{col:02d}_{-10.5 * row:.6f}_{20.25 * col:.6f}_.png", img)
            cams[row, col] = io.read_image(tmp_path / f"out_{row:02d}_{col:02d}_{-10.5 * row:.6f}_{20.25 * col:.6f}_.png")
    lf, frame = read_views(tmp_path)
    assert frame.hogels == (5, 4) and frame.directions == (3, 2) and lf.shape == (3, 8, 15)
    views = to_views(lf, frame)
    for (row, col), img in cams.items():
        assert torch.equal(views[:, 1 - row, 2 - col], img)


def test_view_folder_errors(tmp_path):
    with pytest.raises(ValueError, match="no views found"):
        read_views(tmp_path)
    io.write_image(tmp_path / "x_01_01.png", torch.zeros(3, 2, 2))
    io.write_image(tmp_path / "x_01_02.png", torch.zeros(3, 2, 3))
    with pytest.raises(ValueError, match="views differ in shape"):
        read_views(tmp_path)
    io.write_image(tmp_path / "x_02_02.png", torch.zeros(3, 2, 2))
    with pytest.raises(ValueError, match=r"do not fill a 2×2 grid"):
        read_views(tmp_path)


def test_shards_partition_the_folder_exactly(tmp_path):
    from lftorch.folder import translate_folder

    src_dir = tmp_path / "in"
    _folder(src_dir, count=5)
    dst = SMALL.replace(z=0.1)
    reports = [translate_folder(src_dir, tmp_path / "out", dst, rank=r, world_size=3, progress=False) for r in range(3)]
    done = [sorted(r.translated) for r in reports]
    assert [len(d) for d in done] == [2, 2, 1]
    assert sorted(sum(done, [])) == sorted(str(p) for p in LightFieldFolder(src_dir).files)
