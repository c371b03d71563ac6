"""The command line: translate a file, the demo, and errors."""

import argparse
import subprocess
import sys

import pytest
import torch

from lftorch import Frame, io, translate
from lftorch.cli import main


def test_translate_command(tmp_path):
    src = Frame(hogels=(6, 5), directions=(4, 3), fov_deg=40, size=(2.0, 1.6), name="in")
    dst = src.replace(z=0.5, hogels=(5, 4), directions=(3, 3), name="out")
    lf = torch.rand(3, *src.image_shape)
    io.write_light_field(tmp_path / "in.exr", lf, src)
    dst.save(tmp_path / "dst.json")
    rc = main(["translate", str(tmp_path / "in.exr"), "--dst", str(tmp_path / "dst.json"),
               "-o", str(tmp_path / "out.exr"), "--mode", "bicubic", "--mask", str(tmp_path / "mask.png")])
    assert rc == 0
    out, frame = io.read_light_field(tmp_path / "out.exr")
    assert frame == dst
    expected, mask = translate(lf, src, dst, mode="bicubic", return_mask=True)
    torch.testing.assert_close(out, expected, atol=0, rtol=0)
    assert torch.equal(io.read_image(tmp_path / "mask.png"), mask)


def test_translate_command_errors_name_the_file(tmp_path, capsys):
    src = Frame(hogels=2, directions=2, fov_deg=40, size=1)
    io.write_image(tmp_path / "in.png", torch.zeros(3, 4, 5))
    src.save(tmp_path / "in.json")
    rc = main(["translate", str(tmp_path / "in.png"), "--dst", str(tmp_path / "in.json"), "-o", str(tmp_path / "o.png")])
    assert rc == 2
    err = capsys.readouterr().err
    assert "in.png: image is 4×5 pixels" in err
    assert not (tmp_path / "o.png").exists()
    rc = main(["translate", str(tmp_path / "missing.png"), "--dst", str(tmp_path / "in.json"), "-o", str(tmp_path / "o.png")])
    assert rc == 2 and "missing.png: no such image file" in capsys.readouterr().err


def test_demo_prints_psnr_per_mode_and_writes_images(tmp_path):
    proc = subprocess.run([sys.executable, "-m", "lftorch", "demo", "--scale", "0.2", "--out", str(tmp_path),
                           "--no-progress"], capture_output=True, text=True, check=True)
    lines = {line.split()[0]: line.split() for line in proc.stdout.splitlines() if line.strip()}
    for mode in ("nearest", "bilinear", "bicubic"):
        assert float(lines[mode][3]) > 20  # PSNR in dB against the ground truth
    for name in ("original", "translated", "ground_truth"):
        lf, frame = io.read_light_field(tmp_path / f"{name}.png")
        assert lf.shape[0] == 3
    assert io.read_image(tmp_path / "difference.png").shape == lf.shape


def test_help():
    proc = subprocess.run([sys.executable, "-m", "lftorch", "translate", "--help"], capture_output=True, text=True)
    assert proc.returncode == 0 and "--dst" in proc.stdout and "--mask" in proc.stdout


def test_parser_takes_negative_numbers_and_both_extension_spellings():
    from lftorch.cli import build_parser

    parser = build_parser()
    args = parser.parse_args(["plan", "--frame", "a.json", "--near", "-1e6", "--far", "-.5"])
    assert (args.near, args.far) == (-1e6, -0.5)
    for ext in ("exr", ".exr"):
        assert parser.parse_args(["translate-folder", "in", "out", "--dst", "b.json", "--ext", ext]).ext == ".exr"


@pytest.mark.parametrize("argv,message", [
    (["translate-folder", "in", "out", "--dst", "b.json", "--batch", "0"], "--batch: must be >= 1, got 0"),
    (["translate-folder", "in", "out", "--dst", "b.json", "--workers", "-1"], "--workers: must be >= 0, got -1"),
    (["translate-folder", "in", "out", "--dst", "b.json", "--ext", "nosuchformat"], "no writer for this file type"),
    (["demo", "--scale", "0"], "--scale: must lie in (0, 1], got 0"),
    (["demo", "--scale", "nan"], "--scale: must lie in (0, 1], got nan"),
    (["translate", "in.png", "--dst", "b.json", "-o", "o.png", "--format", "int7"], "invalid choice: 'int7'"),
    (["show", "a.png", "-o", "s.gif", "--fps", "-2"], "--fps: must be a finite number > 0, got -2"),
    (["show", "a.png", "-o", "s.gif", "--fps", "nan"], "--fps: must be a finite number > 0, got nan"),
    (["show", "a.png", "-o", "s.gif", "--views", "0"], "--views: must be >= 1, got 0"),
    (["show", "a.png", "-o", "s.gif", "--width", "-5"], "--width: must be >= 1, got -5"),
    (["plan", "a.png", "--directions", "0"], "--directions: must be >= 1, got 0"),
    (["plan", "a.png", "--directions", "3", "--border", "-1"], "--border: must be >= 0, got -1"),
    (["plan", "--frame", "a.json", "--near", "nan", "--far", "2"], "--near: must be a finite number, got nan"),
    (["plan", "a.png", "--search", "-1", "inf", "--directions", "2"], "--search: must be a finite number, got inf"),
])
def test_nonsense_arguments_are_refused_before_any_work(argv, message, capsys):
    with pytest.raises(SystemExit) as exit_:
        main(argv)
    assert exit_.value.code == 2 and message in capsys.readouterr().err


def _capture(tmp_path, directions=(5, 4)):
    """A small light field with its frame, as plan and show read it."""
    frame = Frame(hogels=(16, 16), directions=directions, fov_deg=20, size=4.0, z=10.0, convergence=0.0)
    io.write_light_field(tmp_path / "lf.exr", torch.rand(3, *frame.image_shape), frame)
    return tmp_path / "lf.exr"


@pytest.mark.parametrize("argv,message", [
    (["--directions", "99"], "--directions 99: the capture {lf} has 5×4 directions; a budget is at most 4"),
    (["--directions", "2", "--border", "8"], "--border 8: cutting 8 hogels from each side leaves nothing"),
    (["--psnr", "nan"], "--psnr: a target in dB must be a finite number > 0, got nan"),
    (["--psnr", "-3"], "--psnr: a target in dB must be a finite number > 0, got -3.0"),
])
def test_plan_refuses_arguments_the_capture_cannot_meet(tmp_path, argv, message, capsys):
    """Was: --directions 99 (capture has 5), --border -1 accepted; --psnr nan a StopIteration traceback."""
    lf = _capture(tmp_path)
    assert main(["plan", str(lf), *argv, "-o", str(tmp_path / "p.json")]) == 2
    err = capsys.readouterr().err
    assert message.format(lf=lf) in err and "Traceback" not in err and not (tmp_path / "p.json").exists()


def test_plan_psnr_target_out_of_reach_still_reports(tmp_path, capsys):
    """A target no budget at the capture plane reaches prints the capture itself on that row (was: StopIteration)."""
    lf = _capture(tmp_path, directions=(2, 2))
    assert main(["plan", str(lf), "--psnr", "500", "--no-progress", "-o", str(tmp_path / "p.json")]) == 0
    assert Frame.load(tmp_path / "p.json").directions == (2, 2)


def test_version_and_help_name_nothing_outside_the_repository(capsys):
    from lftorch import __version__
    from lftorch.cli import build_parser

    with pytest.raises(SystemExit) as exit_:
        main(["--version"])
    assert exit_.value.code == 0 and capsys.readouterr().out.strip() == f"lftorch {__version__}"
    parser = build_parser()
    commands = next(a for a in parser._actions if isinstance(a, argparse._SubParsersAction)).choices
    assert set(commands) >= {"translate", "translate-folder", "plan", "show", "bench", "demo"}
    for name, sub in commands.items():  # was: plan --help cited "DESIGN.md §6", which is not in the repository
        text = parser.format_help() + sub.format_help()
        assert "DESIGN.md" not in text and "shared/" not in text, name
        assert all(action.help for action in sub._actions if action.dest != "help"), name  # was: IN_DIR had none


def test_show_writes_a_lossy_sheet_only_when_asked(tmp_path, capsys):
    """Was: show's error suggested a --lossy it did not have."""
    lf = _capture(tmp_path)
    assert main(["show", str(lf), "-o", str(tmp_path / "s.jpg"), "--views", "2", "--no-progress"]) == 2
    assert "--lossy" in capsys.readouterr().err and not (tmp_path / "s.jpg").exists()
    assert main(["show", str(lf), "-o", str(tmp_path / "s.jpg"), "--views", "2", "--no-progress", "--lossy"]) == 0
    assert io.read_image(tmp_path / "s.jpg").shape[0] == 3
