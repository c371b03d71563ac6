"""Fault injection (issue #10): full disks, lying writers, read-only folders, outputs onto inputs, stale resumes,
bad names, kills. Each test states the guarantee it injects a fault against: nothing lost, nothing silently wrong.

Disk-full and read-only cases mount a small tmpfs (root may; elsewhere they skip saying so, and the lying-writer
test covers the same path without a mount).
"""

import contextlib
import hashlib
import json
import os
import signal
import subprocess
import sys
import time
import types
import warnings
from pathlib import Path

import pytest
import torch

import lftorch
from lftorch import Frame, atomic, imagefile, io, translate
from lftorch.cli import main
from lftorch.folder import LOCK_NAME, folder_lock, record_path

SMALL = Frame(hogels=(6, 5), directions=(4, 3), fov_deg=40, size=(2.0, 1.6), name="small")
DST = SMALL.replace(z=0.3, hogels=(5, 4), name="dst")
REPO = Path(__file__).resolve().parents[1]


def _light_fields(folder: Path, count: int, *, frame=SMALL, ext=".exr", fmt=None, seed=0, prefix="lf"):
    folder.mkdir(parents=True, exist_ok=True)
    gen = torch.Generator().manual_seed(seed)
    paths = []
    for k in range(count):
        path = folder / f"{prefix}{k:02d}{ext}"
        io.write_light_field(path, torch.rand(3, *frame.image_shape, generator=gen), frame, format=fmt)
        paths.append(path)
    return paths


def _temporaries(root: Path) -> list[Path]:
    return [p for p in Path(root).rglob("*") if io.TEMPORARY_MARK in p.name or ".tmp" in p.name]


def _digests(root: Path) -> dict[str, str]:
    """Every file under ``root`` (links not followed) by relative path -> SHA-256."""
    return {str(p.relative_to(root)): hashlib.sha256(p.read_bytes()).hexdigest()
            for p in sorted(Path(root).rglob("*")) if p.is_file() and not p.is_symlink()}


def _cli(*args) -> int:
    return main([os.fspath(a) for a in args])


@contextlib.contextmanager
def _tmpfs(path: Path, size: str = "2m", read_only: bool = False):
    """A small tmpfs at ``path``; skips (saying why) where mounting is not permitted."""
    path.mkdir(parents=True, exist_ok=True)
    proc = subprocess.run(["mount", "-t", "tmpfs", "-o", f"size={size}", "tmpfs", str(path)],
                          capture_output=True, text=True)
    if proc.returncode:
        pytest.skip(f"cannot mount a tmpfs ({proc.stderr.strip() or 'not permitted'}); the lying-writer test "
                    f"covers the failing write without one")
    try:
        if read_only:
            subprocess.run(["mount", "-o", "remount,ro", str(path)], check=True)
        yield path
    finally:
        subprocess.run(["umount", "-l", str(path)], check=False)


def _fill(folder: Path, leave: int) -> None:
    """Fill the file system of ``folder`` up to ``leave`` bytes free."""
    st = os.statvfs(folder)
    free = st.f_bavail * st.f_frsize
    with open(folder / "filler", "wb") as fh:
        fh.write(b"\0" * max(0, free - leave))


# ------------------------------------------------------------------------------ a failed write never breaks a file


class _LyingWriter:
    """OpenImageIO's PNG writer on a full disk: open, write and close report success, the file is cut short, and
    the error is only in ``geterror()``."""

    def __init__(self, real):
        self.real, self.name = real, None

    def open(self, name, spec):
        self.name = name
        return self.real.open(name, spec)

    def write_image(self, pixels):
        return self.real.write_image(pixels)

    def close(self):
        ok = self.real.close()
        with open(self.name, "r+b") as fh:
            fh.truncate(os.path.getsize(self.name) // 2)
        return ok

    def geterror(self):
        return "Write error at position 2100385, could only write 863/8192 bytes"


def test_a_writer_that_fails_mid_write_never_replaces_the_good_file(tmp_path, monkeypatch):
    target = tmp_path / "moved.png"
    io.write_light_field(target, torch.rand(3, *SMALL.image_shape), SMALL)
    before = _digests(tmp_path)
    real = imagefile._oiio()
    fake = types.SimpleNamespace(**{name: getattr(real, name) for name in dir(real) if not name.startswith("__")})
    fake.ImageOutput = types.SimpleNamespace(create=lambda name: _LyingWriter(real.ImageOutput.create(name)))
    monkeypatch.setattr(imagefile, "_oiio", lambda: fake)
    with pytest.raises(OSError, match=r"moved\.png: cannot write image: Write error"):
        io.write_light_field(target, torch.rand(3, *SMALL.image_shape), DST.replace(hogels=SMALL.hogels))
    assert _digests(tmp_path) == before and not _temporaries(tmp_path)  # image and frame as they were


def test_full_disk_keeps_the_previous_output(tmp_path, capsys):
    lf = torch.rand(3, 120, 160, generator=torch.Generator().manual_seed(3))  # ~60 kB as a PNG
    frame = Frame(hogels=(40, 30), directions=(4, 4), fov_deg=40, size=(4.0, 3.0))
    io.write_light_field(tmp_path / "in.png", lf, frame)
    frame.replace(z=0.2).save(tmp_path / "dst.json")
    with _tmpfs(tmp_path / "disk", size="1m") as disk:
        assert _cli("translate", tmp_path / "in.png", "--dst", tmp_path / "dst.json", "-o", disk / "moved.png") == 0
        good = _digests(disk)
        _fill(disk, leave=8 * 1024)
        capsys.readouterr()
        rc = _cli("translate", tmp_path / "in.png", "--dst", tmp_path / "dst.json", "-o", disk / "moved.png",
                  "--mode", "nearest")
        err = capsys.readouterr().err
        assert rc == 2 and f"{disk / 'moved.png'}: cannot write image: No space left on device" in err
        assert "Traceback" not in err and io.TEMPORARY_MARK not in err
        (disk / "filler").unlink()
        assert _digests(disk) == good and not _temporaries(disk)
        io.read_light_field(disk / "moved.png")  # still whole


def test_full_disk_folder_leaves_only_whole_outputs(tmp_path, capsys):
    frame = Frame(hogels=(24, 24), directions=(8, 8), fov_deg=40, size=(3.0, 3.0))
    sources = _light_fields(tmp_path / "in", 24, frame=frame, ext=".png")  # ~110 kB each: 2.6 MB in all
    frame.save(tmp_path / "dst.json")
    with _tmpfs(tmp_path / "disk", size="2m") as disk:
        rc = _cli("translate-folder", tmp_path / "in", disk / "out", "--dst", tmp_path / "dst.json",
                  "--workers", "0", "--no-progress")
        out = capsys.readouterr()
        assert rc == 1 and "No space left on device" in out.err
        written = sorted((disk / "out").glob("*.png"))
        assert 0 < len(written) < len(sources) and not _temporaries(disk)
        for path in written:  # every file under its final name is whole: the source's pixels exactly
            assert torch.equal(io.read_image(path), io.read_image(tmp_path / "in" / path.name))


def test_read_only_folder_says_why_with_the_users_path(tmp_path, capsys):
    _light_fields(tmp_path, 1)
    DST.save(tmp_path / "dst.json")
    with _tmpfs(tmp_path / "ro", read_only=True) as ro:
        with pytest.raises(OSError, match=rf"{ro / 'x.png'}: cannot write: Read-only file system"):
            io.write_image(ro / "x.png", torch.zeros(1, 2, 2))
        assert _cli("translate", tmp_path / "lf00.exr", "--dst", tmp_path / "dst.json", "-o", ro / "o.exr") == 2
        assert "Read-only file system" in capsys.readouterr().err
        for command in (["bench", "--quick"], ["demo"]):  # refused before the long run
            assert _cli(*command, "--out", ro / "results", "--no-progress") == 2
            err = capsys.readouterr().err
            assert f"{ro / 'results'}: cannot write" in err and "Read-only file system" in err


@pytest.mark.parametrize("blocker", ["folder", "read-only file"])
@pytest.mark.parametrize("quick", [True, False])
def test_bench_refuses_an_output_it_cannot_write_before_the_run(tmp_path, capsys, monkeypatch, blocker, quick):
    from lftorch import bench

    monkeypatch.setattr(bench, "run_bench", lambda *a, **k: pytest.fail("the bench ran before refusing its output"))
    last = bench.output_names(quick)[-1]  # the last file written: a late failure would lose every figure
    target = tmp_path / "results" / last
    target.parent.mkdir()
    if blocker == "folder":
        target.mkdir()
    else:
        target.write_text("old figures\n")
        target.chmod(0o444)
    assert _cli("bench", *(["--quick"] if quick else []), "--out", tmp_path / "results", "--no-progress") == 2
    assert f"{target}: cannot write" in capsys.readouterr().err
    assert blocker == "folder" or target.read_text() == "old figures\n"


# ------------------------------------------------------------------------------ no command overwrites its input


@pytest.mark.parametrize("case", ["output is input", "output beside input shares its frame", "mask onto input",
                                  "mask onto output", "mask onto input frame", "output onto destination frame",
                                  "output spelled another way", "output hard link to input",
                                  "output symlink to input", "output onto --src frame"])
def test_translate_never_writes_over_its_inputs(tmp_path, case, capsys):
    _light_fields(tmp_path, 1, ext=".png")
    lf = tmp_path / "lf00.png"
    DST.save(tmp_path / "dst.json")
    SMALL.save(tmp_path / "src.json")
    os.link(lf, tmp_path / "hard.png")
    os.symlink(lf, tmp_path / "soft.png")
    output, mask, extra = {
        "output is input": (lf, None, []),
        "output beside input shares its frame": (tmp_path / "lf00.exr", None, []),
        "mask onto input": (tmp_path / "o.png", lf, []),
        "mask onto output": (tmp_path / "o.png", tmp_path / "o.png", []),
        "mask onto input frame": (tmp_path / "o.png", tmp_path / "lf00.json", []),
        "output onto destination frame": (tmp_path / "dst.png", None, []),
        "output spelled another way": (tmp_path / "sub" / ".." / "lf00.png", None, []),
        "output hard link to input": (tmp_path / "hard.png", None, []),
        "output symlink to input": (tmp_path / "soft.png", None, []),
        "output onto --src frame": (tmp_path / "src.png", None, ["--src", tmp_path / "src.json"]),
    }[case]
    (tmp_path / "sub").mkdir()
    before = _digests(tmp_path)
    rc = _cli("translate", lf, "--dst", tmp_path / "dst.json", "-o", output, *(["--mask", mask] if mask else []),
              *extra)
    assert rc == 2 and "would overwrite" in capsys.readouterr().err
    assert _digests(tmp_path) == before


@pytest.mark.parametrize("output,mask,message", [
    ("o.xyz", None, "o.xyz: '.xyz': OpenImageIO has no writer"),
    ("o.png", "m.json", "m.json: '.json': OpenImageIO has no writer"),
    ("afile/o.png", None, "afile: cannot write into this folder: Not a directory"),
    ("frames/o.png", None, "o.json: cannot write: Is a directory"),
])
def test_outputs_that_cannot_be_written_are_refused_before_any_work(tmp_path, output, mask, message, capsys):
    _light_fields(tmp_path, 1)
    DST.save(tmp_path / "dst.json")
    (tmp_path / "afile").write_text("a file, not a folder")
    (tmp_path / "frames" / "o.json").mkdir(parents=True)  # where o.png's frame would go: a folder
    before = _digests(tmp_path)
    rc = _cli("translate", tmp_path / "lf00.exr", "--dst", tmp_path / "dst.json", "-o", tmp_path / output,
              *(["--mask", tmp_path / mask] if mask else []))
    assert rc == 2 and message in capsys.readouterr().err
    assert _digests(tmp_path) == before and not _temporaries(tmp_path)


def test_an_output_never_changes_the_frame_of_another_image_beside_it(tmp_path, capsys):
    """o.png's frame is o.json, which is also o.exr's: writing another frame there would re-frame o.exr silently."""
    _light_fields(tmp_path, 1, ext=".png")
    DST.save(tmp_path / "dst.json")
    DST.replace(z=-0.3, name="other").save(tmp_path / "other.json")
    lf, out = tmp_path / "lf00.png", tmp_path / "out"
    assert _cli("translate", lf, "--dst", tmp_path / "dst.json", "-o", out / "o.exr") == 0
    before = _digests(out)
    assert _cli("translate", lf, "--dst", tmp_path / "other.json", "-o", out / "o.png") == 2
    assert f"{out / 'o.json'}: is also the frame of {out / 'o.exr'}" in capsys.readouterr().err
    assert _digests(out) == before and io.read_light_field(out / "o.exr")[1] == DST
    # the same frame may be shared, and an image may replace itself with another frame
    assert _cli("translate", lf, "--dst", tmp_path / "dst.json", "-o", out / "o.png") == 0
    (out / "o.png").unlink()
    assert _cli("translate", lf, "--dst", tmp_path / "other.json", "-o", out / "o.exr") == 0


def test_a_folder_rerun_never_changes_the_frame_of_an_earlier_output_beside_it(tmp_path, capsys):
    """A rerun with --ext and another --dst into the same folder: out/lf00.exr beside out/lf00.png (first run)."""
    _light_fields(tmp_path / "in", 2, ext=".png")
    DST.save(tmp_path / "dst.json")
    DST.replace(z=-0.3, name="other").save(tmp_path / "other.json")
    run = ["translate-folder", tmp_path / "in", tmp_path / "out", "--workers", "0", "--no-progress"]
    assert _cli(*run, "--dst", tmp_path / "dst.json") == 0
    before = _digests(tmp_path / "out")
    assert _cli(*run, "--dst", tmp_path / "other.json", "--ext", "exr") == 1
    assert "failed 2" in capsys.readouterr().out
    assert _digests(tmp_path / "out") == before
    # outputs this run writes together (from in/lf00.png and in/lf00.exr) share their new frame
    _light_fields(tmp_path / "in", 1, ext=".exr")
    capsys.readouterr()
    run[2] = tmp_path / "out2"
    assert _cli(*run, "--dst", tmp_path / "dst.json") == 0 and _cli(*run, "--dst", tmp_path / "other.json") == 0
    assert "translated 3, skipped 0 (already done), failed 0" in capsys.readouterr().out.splitlines()[-1]
    assert all(io.read_light_field(tmp_path / "out2" / f"lf00.{e}")[1].name == "other" for e in ("png", "exr"))


@pytest.mark.parametrize("spelling", ["same", "dot", "symlink"])
def test_translate_folder_refuses_its_input_as_output(tmp_path, spelling, capsys):
    _light_fields(tmp_path / "in", 2)
    DST.save(tmp_path / "dst.json")
    os.symlink(tmp_path / "in", tmp_path / "alias")
    out = {"same": tmp_path / "in", "dot": tmp_path / "in" / ".", "symlink": tmp_path / "alias"}[spelling]
    before = _digests(tmp_path / "in")
    assert _cli("translate-folder", tmp_path / "in", out, "--dst", tmp_path / "dst.json", "--ext", ".exr",
                "--workers", "0", "--no-progress") == 2
    assert "the output folder is the input folder" in capsys.readouterr().err
    assert _digests(tmp_path / "in") == before


def test_output_folder_inside_the_input_is_never_read(tmp_path, capsys):
    _light_fields(tmp_path / "in", 3)
    DST.save(tmp_path / "dst.json")
    args = ["translate-folder", tmp_path / "in", tmp_path / "in" / "out", "--dst", tmp_path / "dst.json",
            "--workers", "0", "--no-progress"]
    assert _cli(*args) == 0 and _cli(*args) == 0
    assert "translated 0, skipped 3 (already done), failed 0" in capsys.readouterr().out
    assert not (tmp_path / "in" / "out" / "out").exists()


def test_an_output_that_would_land_on_an_input_fails_that_file(tmp_path, capsys):
    """IN = OUT/raw holding raw/a.exr and raw/raw/a.exr: the latter's output OUT/raw/a.exr is the former."""
    root = tmp_path / "out"
    _light_fields(root / "raw", 1, prefix="a")
    _light_fields(root / "raw" / "raw", 1, prefix="a", seed=1)
    DST.save(tmp_path / "dst.json")
    before = _digests(root / "raw")
    assert _cli("translate-folder", root / "raw", root, "--dst", tmp_path / "dst.json", "--workers", "0",
                "--no-progress") == 1
    captured = capsys.readouterr()
    assert "translated 1, skipped 0 (already done), failed 1" in captured.out
    assert f"{root / 'raw' / 'a00.exr'}: the output would overwrite the input" in captured.err
    assert _digests(root / "raw") == before


def test_two_inputs_one_output_fail_clearly(tmp_path, capsys):
    (tmp_path / "in").mkdir()
    for ext, seed in ((".png", 0), (".exr", 1)):
        io.write_light_field(tmp_path / "in" / f"a{ext}", torch.rand(3, *SMALL.image_shape,
                                                                     generator=torch.Generator().manual_seed(seed)),
                             SMALL)
    DST.save(tmp_path / "dst.json")
    assert _cli("translate-folder", tmp_path / "in", tmp_path / "out", "--dst", tmp_path / "dst.json", "--ext",
                "exr", "--workers", "0", "--no-progress") == 1
    captured = capsys.readouterr()
    assert "translated 1, skipped 0 (already done), failed 1" in captured.out
    assert "the output would overwrite the output" in captured.err
    out, _ = io.read_light_field(tmp_path / "out" / "a.exr")  # the one translated (a.exr sorts first)
    torch.testing.assert_close(out, translate(io.read_image(tmp_path / "in" / "a.exr"), SMALL, DST), atol=0,
                               rtol=0)


# ------------------------------------------------------------------------------ resume skips only what is done


def _change_destination(work):
    DST.replace(z=0.6).save(work / "dst.json")


def _truncate_output(work):
    out = work / "out" / "lf01.exr"
    out.write_bytes(out.read_bytes()[:500])


def _edit_output(work):
    out = work / "out" / "lf01.exr"
    data = bytearray(out.read_bytes())
    data[-10] ^= 0xFF
    out.write_bytes(bytes(data))


def _rewrite_source(work):
    io.write_light_field(work / "in" / "lf01.exr", torch.rand(3, *SMALL.image_shape), SMALL)


def _edit_source_frame(work):
    SMALL.replace(fov_deg=35).save(work / "in" / "lf01.json")


@pytest.mark.parametrize("change,expect_redone", [
    (_change_destination, 3), (lambda work: None, 0), (_truncate_output, 1), (_edit_output, 1),
    (lambda work: record_path(work / "out" / "lf01.exr").unlink(), 1),
    (lambda work: record_path(work / "out" / "lf01.exr").write_text("{ broken"), 1),
    (lambda work: (work / "out" / "lf01.json").unlink(), 1),
    (_rewrite_source, 1), (_edit_source_frame, 1),
], ids=["other --dst", "nothing", "truncated output", "edited output", "no record", "corrupt record",
        "output frame gone", "source rewritten", "source frame edited"])
def test_resume_redoes_exactly_what_changed(tmp_path, change, expect_redone, capsys):
    _light_fields(tmp_path / "in", 3)
    DST.save(tmp_path / "dst.json")
    args = ["translate-folder", tmp_path / "in", tmp_path / "out", "--dst", tmp_path / "dst.json", "--workers", "0",
            "--no-progress"]
    assert _cli(*args) == 0
    change(tmp_path)
    capsys.readouterr()
    assert _cli(*args) == 0
    line = capsys.readouterr().out
    assert f"translated {expect_redone}, skipped {3 - expect_redone} (already done)" in line
    assert (f"{expect_redone} of the translated replaced outputs made otherwise" in line) == bool(expect_redone)
    dst = Frame.load(tmp_path / "dst.json")
    for k in range(3):  # whatever happened, every output is now right
        lf, src = io.read_light_field(tmp_path / "in" / f"lf{k:02d}.exr")
        out, frame = io.read_light_field(tmp_path / "out" / f"lf{k:02d}.exr")
        assert frame == dst
        torch.testing.assert_close(out, translate(lf, src, dst), atol=0, rtol=0)


def test_resume_knows_a_source_by_its_content_not_its_mtime(tmp_path, capsys, monkeypatch):
    """Was: a source rewritten with its size kept and its mtime put back (os.utime) was skipped as done. Now the
    ctime that moved makes the source hashed: that one is redone, a chmod'ed one skipped; an untouched folder's
    resume hashes no source at all (its stats decide), and a source read is hashed once."""
    from lftorch import folder

    sources = _light_fields(tmp_path / "in", 3, ext=".pfm")  # uncompressed: a rewrite keeps the size
    DST.save(tmp_path / "dst.json")
    args = ["translate-folder", tmp_path / "in", tmp_path / "out", "--dst", tmp_path / "dst.json", "--workers", "0",
            "--no-progress"]
    assert _cli(*args) == 0
    hashed = []
    real_sha256 = io.file_sha256

    def counted(path):
        hashed.append(Path(path).parent.name)
        return real_sha256(path)

    monkeypatch.setattr(folder, "_sha256", counted)  # the resume's comparisons
    monkeypatch.setattr(io, "file_sha256", counted)  # the reads' (io._stamp)
    capsys.readouterr()
    assert _cli(*args) == 0 and "translated 0, skipped 3" in capsys.readouterr().out
    assert "in" not in hashed  # the cheap key decided

    before = os.stat(sources[1])
    io.write_light_field(sources[1], torch.rand(3, *SMALL.image_shape), SMALL)
    os.utime(sources[1], ns=(before.st_atime_ns, before.st_mtime_ns))
    after = os.stat(sources[1])
    assert (after.st_size, after.st_mtime_ns) == (before.st_size, before.st_mtime_ns)  # what the old key saw
    os.chmod(sources[2], 0o640)
    hashed.clear()
    assert _cli(*args) == 0
    assert "translated 1, skipped 2 (already done), failed 0; 1 of the translated replaced" in capsys.readouterr().out
    # the two whose ctime moved, to compare; the changed one once more, read: one hash for its new record and the
    # check against its frame file's record (was two)
    assert hashed.count("in") == 3
    lf, src = io.read_light_field(sources[1])
    torch.testing.assert_close(io.read_image(tmp_path / "out" / "lf01.pfm"), translate(lf, src, DST), atol=0,
                               rtol=0)


def test_a_source_changed_while_it_is_read_fails_and_the_next_run_translates_it(tmp_path, capsys, monkeypatch):
    """Was: a source's record took a hash taken before its read (which hashed it again for its frame file's record),
    so a source another program rewrote before it was decoded got a record claiming its old content. Now the read's
    one hash is the record's, and a source that changed before its decode fails, written nowhere; the next run
    translates it."""
    sources = _light_fields(tmp_path / "in", 2)
    DST.save(tmp_path / "dst.json")
    args = ["translate-folder", tmp_path / "in", tmp_path / "out", "--dst", tmp_path / "dst.json", "--workers", "0",
            "--no-progress"]
    new = torch.rand(3, *SMALL.image_shape)
    read_image, rewrites = io.read_image, []

    def rewritten_first(path):  # the other program, once, between the hash and the decode of the second source
        if Path(path) == sources[1] and not rewrites:
            rewrites.append(path)
            io.write_light_field(sources[1], new, SMALL)
        return read_image(path)

    monkeypatch.setattr(io, "read_image", rewritten_first)
    assert _cli(*args) == 1
    captured = capsys.readouterr()
    assert "translated 1, skipped 0 (already done), failed 1" in captured.out
    assert f"failed: {sources[1]}: changed while it was read" in captured.err
    assert not (tmp_path / "out" / "lf01.exr").exists() and not record_path(tmp_path / "out" / "lf01.exr").exists()
    assert _cli(*args) == 0 and "translated 1, skipped 1 (already done), failed 0" in capsys.readouterr().out
    torch.testing.assert_close(io.read_image(tmp_path / "out" / "lf01.exr"), translate(new, SMALL, DST), atol=0,
                               rtol=0)
    assert json.loads(record_path(tmp_path / "out" / "lf01.exr").read_text())["source"]["sha256"] == \
        hashlib.sha256(sources[1].read_bytes()).hexdigest()


def test_a_pair_rewritten_with_another_frame_during_a_run_fails_and_the_next_run_translates_it(tmp_path, capsys,
                                                                                              monkeypatch):
    """Was: a source pair another program rewrote with another frame after the run had found its frame was read
    with the old frame (given to the read, which then took the frame file beside for another one): its output was
    the new pixels translated as if on the old frame. Now it fails, written nowhere; the next run translates it."""
    sources = _light_fields(tmp_path / "in", 2)
    DST.save(tmp_path / "dst.json")
    args = ["translate-folder", tmp_path / "in", tmp_path / "out", "--dst", tmp_path / "dst.json", "--workers", "0",
            "--no-progress"]
    new, frame = torch.rand(3, *SMALL.image_shape), SMALL.replace(z=0.7)
    read_light_field = io.read_light_field

    def rewritten_first(path, *args, **kwargs):  # the other program, once, before the second source is loaded
        if Path(path) == sources[1]:
            monkeypatch.setattr(io, "read_light_field", read_light_field)
            io.write_light_field(sources[1], new, frame)
        return read_light_field(path, *args, **kwargs)

    monkeypatch.setattr(io, "read_light_field", rewritten_first)
    assert _cli(*args) == 1
    captured = capsys.readouterr()
    assert "translated 1, skipped 0 (already done), failed 1" in captured.out
    assert f"failed: {sources[1]}: its frame file lf01.json changed during the run" in captured.err
    assert not (tmp_path / "out" / "lf01.exr").exists()
    assert _cli(*args) == 0 and "translated 1, skipped 1 (already done), failed 0" in capsys.readouterr().out
    torch.testing.assert_close(io.read_image(tmp_path / "out" / "lf01.exr"), translate(new, frame, DST), atol=0,
                               rtol=0)


@pytest.mark.parametrize("flags", [["--mode", "nearest"], ["--format", "half"], ["--clip"]])
def test_resume_with_other_settings_redoes_all(tmp_path, flags, capsys):
    _light_fields(tmp_path / "in", 2)
    DST.save(tmp_path / "dst.json")
    args = ["translate-folder", tmp_path / "in", tmp_path / "out", "--dst", tmp_path / "dst.json", "--workers", "0",
            "--no-progress"]
    assert _cli(*args) == 0 and _cli(*args, *flags) == 0
    assert "translated 2, skipped 0 (already done)" in capsys.readouterr().out.splitlines()[-1]


def test_resume_after_an_lftorch_upgrade_redoes_all(tmp_path, capsys, monkeypatch):
    _light_fields(tmp_path / "in", 2)
    DST.save(tmp_path / "dst.json")
    args = ["translate-folder", tmp_path / "in", tmp_path / "out", "--dst", tmp_path / "dst.json", "--workers", "0",
            "--no-progress"]
    assert _cli(*args) == 0
    monkeypatch.setattr(lftorch, "__version__", "99.0")
    assert _cli(*args) == 0
    assert "translated 2, skipped 0 (already done)" in capsys.readouterr().out.splitlines()[-1]


# ------------------------------------------------------------------------------ one bad file never stops the others


def test_non_utf8_file_names_are_translated(tmp_path, capsys):
    name = os.fsdecode(b"caf\xe9.exr")
    _light_fields(tmp_path / "in", 2)
    io.write_light_field(tmp_path / "in" / name, torch.rand(3, *SMALL.image_shape), SMALL)
    DST.save(tmp_path / "dst.json")
    assert _cli("translate-folder", tmp_path / "in", tmp_path / "out", "--dst", tmp_path / "dst.json",
                "--workers", "2", "--batch", "2", "--no-progress") == 0
    assert "translated 3, skipped 0 (already done), failed 0" in capsys.readouterr().out
    out, frame = io.read_light_field(tmp_path / "out" / name)
    torch.testing.assert_close(out, translate(io.read_image(tmp_path / "in" / name), SMALL, DST), atol=0, rtol=0)
    assert _cli("translate", tmp_path / "in" / name, "--dst", tmp_path / "dst.json", "-o",
                tmp_path / os.fsdecode(b"r\xe9sultat.png"), "--clip") == 0
    assert os.fsdecode(b"r\xe9sultat.png") in os.listdir(tmp_path)


def test_any_exception_while_loading_fails_only_that_file(tmp_path, monkeypatch, capsys):
    _light_fields(tmp_path / "in", 4)
    DST.save(tmp_path / "dst.json")
    real = io.read_image

    def flaky(path):
        if Path(path).name == "lf02.exr":
            raise TypeError("an error no one planned for")
        return real(path)

    monkeypatch.setattr(io, "read_image", flaky)  # workers are forked: they see it too
    assert _cli("translate-folder", tmp_path / "in", tmp_path / "out", "--dst", tmp_path / "dst.json",
                "--workers", "2", "--batch", "1", "--no-progress") == 1
    captured = capsys.readouterr()
    assert "translated 3, skipped 0 (already done), failed 1" in captured.out
    assert "lf02.exr: TypeError: an error no one planned for" in captured.err


# ------------------------------------------------------------------------------ precision


@pytest.mark.parametrize("source_ext,source_fmt,out_ext,expect", [
    (".png", "uint16", ".png", "uint16"), (".png", "uint8", ".png", "uint8"), (".png", "uint8", ".exr", "float"),
    (".png", "uint16", ".exr", "float"), (".exr", "float", ".png", "uint16"), (".exr", "half", ".exr", "half"),
    (".tif", "uint16", ".tif", "uint16"), (".exr", "float", ".tif", "float"),
])
def test_output_keeps_the_inputs_precision(tmp_path, source_ext, source_fmt, out_ext, expect):
    lf = torch.rand(3, *SMALL.image_shape, generator=torch.Generator().manual_seed(5))
    io.write_light_field(tmp_path / f"in{source_ext}", lf, SMALL, format=source_fmt)
    SMALL.save(tmp_path / "same.json")
    assert _cli("translate", tmp_path / f"in{source_ext}", "--dst", tmp_path / "same.json", "-o",
                tmp_path / f"out{out_ext}", "--mode", "nearest") == 0
    assert io.image_format(tmp_path / f"out{out_ext}") == expect
    if (source_fmt, expect) != ("float", "uint16"):  # a frame onto itself: every value survives exactly
        assert torch.equal(io.read_image(tmp_path / f"out{out_ext}"), io.read_image(tmp_path / f"in{source_ext}"))


@pytest.mark.parametrize("value", [float("nan"), float("inf"), 1.5, -0.25])
def test_values_an_integer_format_cannot_hold_are_refused_unless_clip(tmp_path, value, capsys):
    lf = torch.rand(3, *SMALL.image_shape)
    lf[0, 2, 3] = value
    io.write_light_field(tmp_path / "hdr.exr", lf, SMALL)
    SMALL.save(tmp_path / "same.json")
    args = ["translate", tmp_path / "hdr.exr", "--dst", tmp_path / "same.json", "--mode", "nearest"]
    assert _cli(*args, "-o", tmp_path / "out.png") == 2
    assert f"{tmp_path / 'out.png'}: 1 value(s) a uint16 file cannot hold" in capsys.readouterr().err
    assert not (tmp_path / "out.png").exists() and not (tmp_path / "out.json").exists()
    assert _cli(*args, "-o", tmp_path / "out.png", "--clip") == 0
    clipped = io.read_image(tmp_path / "out.png")[0, 2, 3]
    assert float(clipped) == {1.5: 1.0, -0.25: 0.0, float("inf"): 1.0}.get(value, 0.0)
    assert _cli(*args, "-o", tmp_path / "kept.exr") == 0  # a float file holds it: kept as it is
    kept = io.read_image(tmp_path / "kept.exr")[0, 2, 3]
    assert (torch.isnan(kept) if value != value else kept == value)


def test_half_output_refuses_values_beyond_its_range(tmp_path):
    with pytest.raises(ValueError, match=r"1 value\(s\) a half file cannot hold: 1 beyond ±65504"):
        io.write_image(tmp_path / "x.exr", torch.tensor([[[1e5, 1.0]]]), format="half")
    io.write_image(tmp_path / "x.exr", torch.tensor([[[1e5, 1.0]]]), format="half", clip=True)
    assert io.read_image(tmp_path / "x.exr").flatten().tolist() == [65504.0, 1.0]
    with pytest.raises(ValueError, match=r"a \.png file cannot store float pixels; use uint8 or uint16"):
        io.write_image(tmp_path / "x.png", torch.zeros(1, 2, 2), format="float")


# ------------------------------------------------------------------------------ impossible and nonsense inputs


@pytest.mark.parametrize("change,message", [
    ({"hogels": [10**7, 10**7]}, "GiB"),
    ({"hogels": 1e300}, "key 'hogels': 1e+300 is beyond the supported 16777216 per axis"),
    ({"hogels": None}, "key(s) ['hogels']: null is not a value"),
    ({"z": None}, "key(s) ['z']: null is not a value"),
    ({"size": [1e300, 1]}, "key 'size': 1e+300 is beyond the supported 1e+15"),
])
def test_impossible_destinations_fail_at_once_naming_the_file(tmp_path, change, message, capsys):
    _light_fields(tmp_path, 1)
    (tmp_path / "bad.json").write_text(json.dumps({**DST.to_dict(), **change}))
    assert _cli("translate", tmp_path / "lf00.exr", "--dst", tmp_path / "bad.json", "-o", tmp_path / "o.exr") == 2
    err = capsys.readouterr().err
    assert message in err and "Traceback" not in err
    assert "GiB" in message or str(tmp_path / "bad.json") in err
    assert not (tmp_path / "o.exr").exists()


def test_a_destination_that_sees_nothing_is_an_error(tmp_path, capsys):
    _light_fields(tmp_path / "in", 2)
    DST.replace(center=(50.0, 0.0)).save(tmp_path / "away.json")
    assert _cli("translate", tmp_path / "in" / "lf00.exr", "--dst", tmp_path / "away.json", "-o",
                tmp_path / "o.exr") == 2
    assert "sees no ray of the source" in capsys.readouterr().err and not (tmp_path / "o.exr").exists()
    assert _cli("translate-folder", tmp_path / "in", tmp_path / "out", "--dst", tmp_path / "away.json",
                "--workers", "0", "--no-progress") == 1
    captured = capsys.readouterr()
    assert "translated 0, skipped 0 (already done), failed 2" in captured.out
    assert "the output would be all zeros, not written" in captured.err
    assert not list((tmp_path / "out").glob("*.exr"))


@pytest.mark.parametrize("layout", ["empty", "only frames", "missing"])
def test_no_input_is_an_error(tmp_path, layout, capsys):
    folder = tmp_path / "in"
    if layout != "missing":
        folder.mkdir()
    if layout == "only frames":
        SMALL.save(folder / "frame.json")
    DST.save(tmp_path / "dst.json")
    assert _cli("translate-folder", folder, tmp_path / "out", "--dst", tmp_path / "dst.json", "--no-progress") == 2
    err = capsys.readouterr().err
    assert str(folder) in err and ("no integral images found" in err or "no such folder" in err)


def test_folder_links_are_followed_and_loops_reported(tmp_path, capsys):
    _light_fields(tmp_path / "elsewhere", 2)
    _light_fields(tmp_path / "in", 1)
    os.symlink(tmp_path / "elsewhere", tmp_path / "in" / "linked")
    os.symlink(tmp_path / "in", tmp_path / "elsewhere" / "back")  # in/linked/back -> in: a loop
    DST.save(tmp_path / "dst.json")
    assert _cli("translate-folder", tmp_path / "in", tmp_path / "out", "--dst", tmp_path / "dst.json",
                "--workers", "0", "--no-progress") == 0
    captured = capsys.readouterr()
    assert "translated 3, skipped 0 (already done), failed 0" in captured.out
    assert f"not followed (a folder link back to a folder above it): {tmp_path / 'in' / 'linked' / 'back'}" in \
        captured.err
    assert (tmp_path / "out" / "linked" / "lf01.exr").is_file()


# ------------------------------------------------------------------------------ killed runs leave nothing behind


def test_stale_temporaries_are_removed_and_live_ones_kept(tmp_path):
    _light_fields(tmp_path / "in", 1)
    DST.save(tmp_path / "dst.json")
    (tmp_path / "out").mkdir()
    dead = subprocess.run([sys.executable, "-c", "import os; print(os.getpid())"], capture_output=True,
                          text=True).stdout.strip()
    live = subprocess.Popen([sys.executable, "-c", "import time; time.sleep(60)"])
    try:
        names = {"dead": f".lf00{io.TEMPORARY_MARK}{dead}-0123abcd.exr",
                 "live": f".lf01{io.TEMPORARY_MARK}{live.pid}-0123abcd.exr",
                 # a user's own files that look like temporaries but carry no lftorch mark (was: deleted)
                 "user": ".notes.0123456789ab.tmp", "user2": ".lf00.0123456789ab.tmp.exr",
                 "deep": f"sub/.x{io.TEMPORARY_MARK.rstrip('-')}-{dead}.exr"}
        for name in names.values():
            (tmp_path / "out" / name).parent.mkdir(exist_ok=True)
            (tmp_path / "out" / name).write_bytes(b"partial")
        assert _cli("translate-folder", tmp_path / "in", tmp_path / "out", "--dst", tmp_path / "dst.json",
                    "--workers", "0", "--no-progress") == 0
        left = {str(p.relative_to(tmp_path / "out")) for p in _temporaries(tmp_path / "out") if p.is_file()}
        assert left == {names[k] for k in ("live", "user", "user2", "deep")}  # a live rank's, and the user's
        (tmp_path / names["dead"]).write_bytes(b"partial")
        assert _cli("translate", tmp_path / "in" / "lf00.exr", "--dst", tmp_path / "dst.json", "-o",
                    tmp_path / "single.exr") == 0
        assert not (tmp_path / names["dead"]).exists()
    finally:
        live.kill()
        live.wait()


def test_ctrl_c_prints_one_line_and_leaves_no_temporary(tmp_path, monkeypatch, capsys):
    _light_fields(tmp_path / "in", 5)
    DST.save(tmp_path / "dst.json")
    real, calls = atomic._fsync, []

    def interrupted(path, directory=False):
        calls.extend([path] if str(path).endswith(".exr") else [])
        if len(calls) == 5:  # inside the third output's write (each image is synced twice): its temporaries exist
            raise KeyboardInterrupt
        return real(path, directory)

    monkeypatch.setattr(atomic, "_fsync", interrupted)
    args = ["translate-folder", tmp_path / "in", tmp_path / "out", "--dst", tmp_path / "dst.json", "--workers", "0",
            "--no-progress"]
    assert _cli(*args) == 130
    captured = capsys.readouterr()
    assert captured.err.count("\n") == 1 and "Traceback" not in captured.err
    assert captured.err.startswith("lftorch translate-folder: interrupted: translated 2, skipped 0 (already done)")
    assert "run the same command again to resume" in captured.err
    assert not _temporaries(tmp_path / "out")
    monkeypatch.setattr(atomic, "_fsync", real)
    assert _cli(*args) == 0
    assert "translated 3, skipped 2 (already done), failed 0" in capsys.readouterr().out


def _start(args, env=None):
    return subprocess.Popen([sys.executable, "-m", "lftorch", *map(os.fspath, args)], cwd=REPO, text=True,
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, start_new_session=True, env=env)


def _signal_after_first_record(proc, out: Path, sig, already: int = 0, timeout=60.0):
    """Send ``sig`` to ``proc``'s process group once ``out`` holds more than ``already`` records."""
    deadline = time.monotonic() + timeout
    while len(list(out.glob("*.lftorch.json"))) <= already:
        assert proc.poll() is None, proc.communicate()
        assert time.monotonic() < deadline
        time.sleep(0.002)
    os.killpg(proc.pid, sig)
    return proc.communicate(timeout=timeout)


_KILL_AT_RENAME = """
import os, signal, sys
real, renamed = os.replace, []
def replace(a, b):
    real(a, b)
    renamed.append(b)
    if len(renamed) == int(sys.argv[1]):
        os.kill(os.getpid(), signal.SIGKILL)
os.replace = replace
from lftorch.cli import main
main(sys.argv[2:])
"""


@pytest.mark.slow  # a process per rename
def test_translate_killed_at_any_rename_leaves_a_pair_or_a_clear_error(tmp_path):
    """Was: a SIGKILL between the image's rename and the frame's left the new image with the old frame, read as a
    pair. Killed after each rename in turn, the output reads as the old pair or the new one, or fails naming both
    files; the torn case is among them."""
    _light_fields(tmp_path, 1)
    DST.save(tmp_path / "dst.json")
    DST.replace(z=0.6, name="next").save(tmp_path / "next.json")
    lf, src = io.read_light_field(tmp_path / "lf00.exr")
    pairs = {"old": (translate(lf, src, DST), DST), "new": (translate(lf, src, DST.replace(z=0.6, name="next")),
                                                           DST.replace(z=0.6, name="next"))}
    outcomes = []
    for kill_at in range(1, 10):
        out = tmp_path / f"kill{kill_at}" / "out.exr"
        assert _cli("translate", tmp_path / "lf00.exr", "--dst", tmp_path / "dst.json", "-o", out) == 0
        proc = subprocess.run([sys.executable, "-c", _KILL_AT_RENAME, str(kill_at), "translate", tmp_path / "lf00.exr",
                               "--dst", tmp_path / "next.json", "-o", out], cwd=REPO, capture_output=True, text=True)
        try:
            image, frame = io.read_light_field(out)
            outcomes.append(next(name for name, (want, want_frame) in pairs.items()
                                 if frame == want_frame and torch.equal(image, want)))
        except ValueError as exc:
            assert str(exc).startswith(f"{out}: not the image its frame file {out.with_suffix('.json')} was written")
            outcomes.append("refused")
        if proc.returncode == 0:  # fewer renames than kill_at: the whole write ran
            break
        assert proc.returncode == -signal.SIGKILL, proc.stderr
    assert outcomes[0] == "old" and outcomes[-1] == "new" and "refused" in outcomes, outcomes
    assert set(outcomes) == {"old", "new", "refused"}, outcomes


@pytest.mark.slow
def test_sigkill_then_sigterm_then_resume_is_byte_identical(tmp_path, capsys):
    frame = Frame(hogels=(24, 24), directions=(8, 8), fov_deg=40, size=(3.0, 3.0))
    count = 30
    _light_fields(tmp_path / "in", count, frame=frame)
    frame.replace(z=0.2, hogels=(20, 20)).save(tmp_path / "dst.json")
    args = ["translate-folder", tmp_path / "in", tmp_path / "out", "--dst", tmp_path / "dst.json", "--workers", "2",
            "--batch", "1", "--no-progress"]
    assert _cli(*args[:2], tmp_path / "reference", *args[3:]) == 0
    capsys.readouterr()

    _signal_after_first_record(_start(args), tmp_path / "out", signal.SIGKILL)
    done = len(list((tmp_path / "out").glob("*.lftorch.json")))
    assert done < count  # killed mid-run

    proc = _start(args)
    _, err = _signal_after_first_record(proc, tmp_path / "out", signal.SIGTERM, already=done)
    took_over, summary = err.splitlines()  # the killed run's lock, taken over; the one-line summary
    assert proc.returncode == 130 and "Traceback" not in err, err
    assert took_over.startswith(f"{tmp_path / 'out'}: taking over the lock of a run that was killed (pid ")
    assert summary.startswith("lftorch translate-folder: interrupted: translated ")
    assert not _temporaries(tmp_path / "out") and not _lock_files(tmp_path / "out")

    proc = _start(args)
    out, err = proc.communicate(timeout=120)
    assert proc.returncode == 0, err
    assert "failed 0" in out and "skipped 0 " not in out
    assert _digests(tmp_path / "out") == _digests(tmp_path / "reference")  # byte for byte, records included
    assert not _temporaries(tmp_path / "out") and "taking over" not in err  # the SIGTERM'd run released it


# ------------------------------------------------------------------------------ formats that change values


def test_a_cut_png_is_a_clean_error_naming_it(tmp_path, capfd):
    """A cut PNG: lftorch's error names the file (libpng may print its own line before it: native code's stderr is
    left alone, since collecting file descriptor 2 would also hold back other threads' output, progress bars among
    it, and lose it on a crash)."""
    _light_fields(tmp_path, 1, ext=".png")
    data = (tmp_path / "lf00.png").read_bytes()
    (tmp_path / "lf00.png").write_bytes(data[:len(data) // 2])
    SMALL.save(tmp_path / "lf00.json")  # a frame written otherwise, recording no image: the decoder finds the cut
    capfd.readouterr()
    assert _cli("translate", tmp_path / "lf00.png", "--dst", tmp_path / "lf00.json", "-o", tmp_path / "o.png") == 2
    err = capfd.readouterr().err.strip().splitlines()
    assert err[-1].startswith(f"lftorch translate: error: {tmp_path / 'lf00.png'}: cannot read")
    assert not (tmp_path / "o.png").exists()


@pytest.mark.parametrize("channels", [1, 3])
def test_pfm_reads_top_row_first(tmp_path, channels):
    """PFM stores rows bottom-up; OpenImageIO's reader returned them so (an upside-down light field, silently)."""
    image = torch.rand(channels, 5, 7, generator=torch.Generator().manual_seed(channels))
    pixels = image.permute(1, 2, 0).numpy()[::-1].astype("<f4")  # the bytes as the format says, written by hand
    (tmp_path / "hand.pfm").write_bytes(b"PF\n" if channels == 3 else b"Pf\n")
    with open(tmp_path / "hand.pfm", "ab") as fh:
        fh.write(b"7 5\n-1.0\n" + pixels.tobytes())
    torch.testing.assert_close(io.read_image(tmp_path / "hand.pfm"), image, atol=0, rtol=0)
    io.write_image(tmp_path / "ours.pfm", image)
    torch.testing.assert_close(io.read_image(tmp_path / "ours.pfm"), image, atol=0, rtol=0)


@pytest.mark.parametrize("ext", [".jpg", ".webp", ".gif", ".hdr"])
def test_file_types_that_change_values_are_written_only_when_asked(tmp_path, ext, capsys):
    """JPEG and WebP moved values of a noisy light field by up to 0.77, GIF by 0.15 (and added a channel), Radiance
    HDR wrote -1 as 0; all without a word. Refused unless --lossy; with it, written."""
    _light_fields(tmp_path, 2, ext=".png")
    DST.save(tmp_path / "dst.json")
    before = _digests(tmp_path)
    assert _cli("translate", tmp_path / "lf00.png", "--dst", tmp_path / "dst.json", "-o", tmp_path / f"o{ext}") == 2
    assert f"o{ext}: a {ext} file does not keep the values written" in capsys.readouterr().err
    folder = ["translate-folder", tmp_path, tmp_path / "out", "--dst", tmp_path / "dst.json", "--ext", ext,
              "--workers", "0", "--no-progress"]
    assert _cli(*folder) == 2 and "does not keep the values written" in capsys.readouterr().err
    assert _digests(tmp_path) == before and not (tmp_path / "out").exists()
    with pytest.raises(ValueError, match="does not keep the values written"):
        io.write_image(tmp_path / f"x{ext}", torch.rand(3, 4, 5))
    assert _cli("translate", tmp_path / "lf00.png", "--dst", tmp_path / "dst.json", "-o", tmp_path / f"o{ext}",
                "--lossy") == 0
    assert _cli(*folder, "--lossy") == 0 and (tmp_path / "out" / f"lf01{ext}").is_file()


def test_a_link_to_nothing_is_reported_not_left_out(tmp_path, capsys):
    _light_fields(tmp_path / "in", 1)
    os.symlink(tmp_path / "gone.exr", tmp_path / "in" / "lf01.exr")
    DST.save(tmp_path / "dst.json")
    assert _cli("translate-folder", tmp_path / "in", tmp_path / "out", "--dst", tmp_path / "dst.json",
                "--workers", "0", "--no-progress") == 1
    captured = capsys.readouterr()
    assert "translated 1, skipped 0 (already done), failed 1" in captured.out
    assert f"{tmp_path / 'in' / 'lf01.exr'}: a link to nothing ({tmp_path / 'gone.exr'})" in captured.err


def test_folder_and_plan_name_wrong_inputs_and_never_overwrite_theirs(tmp_path, capsys):
    _light_fields(tmp_path, 1)
    DST.save(tmp_path / "dst.json")
    assert _cli("translate-folder", tmp_path / "lf00.exr", tmp_path / "out", "--dst", tmp_path / "dst.json") == 2
    assert "lf00.exr: not a folder (translate takes one light field)" in capsys.readouterr().err
    before = _digests(tmp_path)
    assert _cli("plan", "--frame", tmp_path / "lf00.json", "--near", "1", "--far", "2",
                "-o", tmp_path / "." / "lf00.json") == 2  # was: the light field's frame replaced by the plan
    assert "the planned frame would overwrite the input frame" in capsys.readouterr().err
    assert _digests(tmp_path) == before


@pytest.mark.parametrize("case,message", [
    ("output without extension", "o: '' is not a file extension: the name has none"),  # was: "'.' is not a file ..."
    ("input is a folder", "a folder, not an image file"),  # was: "no such image file"
    ("truncated input", "cannot read image: "),  # was: three lines of libpng's
])
def test_cli_errors_say_what_is_wrong_in_one_line(tmp_path, case, message, capsys):
    _light_fields(tmp_path, 1, ext=".png")
    DST.save(tmp_path / "dst.json")
    (tmp_path / "folder.png").mkdir()
    (tmp_path / "cut.png").write_bytes((tmp_path / "lf00.png").read_bytes()[:300])
    SMALL.save(tmp_path / "cut.json")
    source, output = {"output without extension": ("lf00.png", "o"), "input is a folder": ("folder.png", "o.png"),
                      "truncated input": ("cut.png", "o.png")}[case]
    assert _cli("translate", tmp_path / source, "--dst", tmp_path / "dst.json", "-o", tmp_path / output) == 2
    err = capsys.readouterr().err
    assert message in err and err.count("\n") == 1, err


def test_a_run_that_fails_leaves_no_empty_output_folders(tmp_path, capsys):
    """The writability check made the output's folders before the run failed (a missing input, no images)."""
    DST.save(tmp_path / "dst.json")
    (tmp_path / "empty").mkdir()
    assert _cli("translate", tmp_path / "missing.png", "--dst", tmp_path / "dst.json",
                "-o", tmp_path / "new" / "deeper" / "o.png") == 2
    assert _cli("translate-folder", tmp_path / "empty", tmp_path / "newout" / "deeper", "--dst",
                tmp_path / "dst.json", "--no-progress") == 2
    assert "no such image file" in capsys.readouterr().err
    assert sorted(p.name for p in tmp_path.iterdir()) == ["dst.json", "empty"]


# ------------------------------------------------------------------------------ issue 21: one guarded writer everywhere


def _hci_like(folder: Path) -> None:
    """A 2×2 camera folder of 6×5-pixel views (input_CamNNN.png, no parameters: a plain folder of views)."""
    folder.mkdir(parents=True)
    for k in range(4):
        image = torch.rand(3, 5, 6, generator=torch.Generator().manual_seed(k))
        io.write_image(folder / f"input_Cam{k:03d}.png", image)


@pytest.mark.parametrize("case", ["onto the input", "onto the second input", "onto a view of a folder",
                                  "onto the input's frame", "onto a read-only file"])
def test_show_never_writes_over_what_it_reads(tmp_path, case, capsys):
    """Was: `lftorch show IN -o IN` replaced the input with the sheet (also a view of a folder, the second input)."""
    _light_fields(tmp_path, 2, ext=".png")
    _hci_like(tmp_path / "views")
    (tmp_path / "kept.png").write_bytes((tmp_path / "lf01.png").read_bytes())
    (tmp_path / "kept.png").chmod(0o444)
    inputs, output = {
        "onto the input": ([tmp_path / "lf00.png"], tmp_path / "lf00.png"),
        "onto the second input": ([tmp_path / "lf00.png", tmp_path / "lf01.png"], tmp_path / "lf01.png"),
        "onto a view of a folder": ([tmp_path / "views"], tmp_path / "views" / "input_Cam002.png"),
        "onto the input's frame": ([tmp_path / "lf00.png"], tmp_path / "lf00.json"),
        "onto a read-only file": ([tmp_path / "lf00.png"], tmp_path / "kept.png"),
    }[case]
    before = _digests(tmp_path)
    assert _cli("show", *inputs, "-o", output, "--views", "2", "--no-progress") == 2
    err = capsys.readouterr().err
    assert str(output) in err and ("would overwrite" in err or "read-only" in err or "no writer" in err), err
    assert _digests(tmp_path) == before and not _temporaries(tmp_path)


def test_plan_never_replaces_the_frame_of_an_image_beside_its_output(tmp_path, capsys):
    """Was: `plan -o b.json` replaced the frame of b.png, which then no longer loaded as it was."""
    _light_fields(tmp_path, 1, ext=".png", prefix="b")  # b00.png with b00.json
    before = _digests(tmp_path)
    assert _cli("plan", "--frame", tmp_path / "b00.json", "--near", "1", "--far", "2", "-o", tmp_path / "x.json") == 0
    capsys.readouterr()
    os.link(tmp_path / "b00.png", tmp_path / "other.png")  # other.json is now the frame of other.png
    SMALL.replace(name="other").save(tmp_path / "other.json")
    before = _digests(tmp_path)
    assert _cli("plan", "--frame", tmp_path / "b00.json", "--near", "1", "--far", "2", "-o",
                tmp_path / "other.json") == 2
    assert f"{tmp_path / 'other.json'}: is the frame of {tmp_path / 'other.png'}" in capsys.readouterr().err
    assert _digests(tmp_path) == before


@pytest.mark.parametrize("command", ["translate", "plan", "write_image", "write_light_field frame"])
def test_a_read_only_file_is_never_replaced(tmp_path, command, capsys):
    """Was: `-o` over a 0444 file replaced it silently (root may; the mode says keep)."""
    _light_fields(tmp_path, 1)
    DST.save(tmp_path / "dst.json")
    target = {"translate": "o.exr", "plan": "p.json", "write_image": "w.png", "write_light_field frame": "l.json"}
    path = tmp_path / target[command]
    path.write_bytes(b"the user's own file")
    path.chmod(0o444)
    before = _digests(tmp_path)
    if command == "translate":
        assert _cli("translate", tmp_path / "lf00.exr", "--dst", tmp_path / "dst.json", "-o", path) == 2
        assert f"{path}: cannot write: the file is read-only (mode 444)" in capsys.readouterr().err
    elif command == "plan":
        assert _cli("plan", "--frame", tmp_path / "dst.json", "--near", "1", "--far", "2", "-o", path) == 2
        assert "read-only" in capsys.readouterr().err
    else:
        with pytest.raises(OSError, match=rf"{path.name}: cannot write: the file is read-only"):
            if command == "write_image":
                io.write_image(path, torch.zeros(3, 2, 2))
            else:
                io.write_light_field(tmp_path / "l.exr", torch.zeros(3, *SMALL.image_shape), SMALL)
    assert _digests(tmp_path) == before and not _temporaries(tmp_path)


@pytest.mark.parametrize("ext", [".png", ".exr", ".ppm", ".tif", ".pfm"])
def test_small_writes_on_a_full_disk_fail_and_keep_the_old_file(tmp_path, ext):
    """Was: a small PNG (EXR, PPM) on a full disk returned success and left a 0-byte or cut file. The message
    names the user's path, never the hidden temporary."""
    with _tmpfs(tmp_path / "disk", size="64k") as disk:
        io.write_image(disk / f"small{ext}", torch.full((3, 4, 4), 0.25), format="float" if ext in (".exr", ".tif",
                                                                                                  ".pfm") else None)
        good = (disk / f"small{ext}").read_bytes()
        _fill(disk, leave=0)
        with pytest.raises(OSError) as failed:
            io.write_image(disk / f"small{ext}", torch.rand(3, 8, 8), format="float" if ext in (".exr", ".tif",
                                                                                              ".pfm") else None)
        assert str(disk / f"small{ext}") in str(failed.value) and io.TEMPORARY_MARK not in str(failed.value)
        assert (disk / f"small{ext}").read_bytes() == good and not _temporaries(disk)


def test_mask_and_sheet_on_a_full_disk_are_errors(tmp_path, capsys):
    _light_fields(tmp_path, 1, ext=".png")
    DST.save(tmp_path / "dst.json")
    with _tmpfs(tmp_path / "disk", size="64k") as disk:
        _fill(disk, leave=0)
        assert _cli("translate", tmp_path / "lf00.png", "--dst", tmp_path / "dst.json", "-o",
                    tmp_path / "o.png", "--mask", disk / "mask.png") == 2
        assert f"{disk / 'mask.png'}: cannot write" in capsys.readouterr().err
        assert _cli("show", tmp_path / "lf00.png", "-o", disk / "sheet.png", "--views", "2", "--no-progress") == 2
        assert f"{disk / 'sheet.png'}" in capsys.readouterr().err
        assert not (disk / "mask.png").exists() and not (disk / "sheet.png").exists() and not _temporaries(disk)


def test_two_folder_runs_into_one_output_folder_exclude_each_other(tmp_path, capsys):
    """Was: two runs with different --dst both exited 0 saying they had translated everything."""
    _light_fields(tmp_path / "in", 2)
    DST.save(tmp_path / "dst.json")
    args = ["translate-folder", tmp_path / "in", tmp_path / "out", "--dst", tmp_path / "dst.json", "--workers", "0",
            "--no-progress"]
    with folder_lock(tmp_path / "out", "pid 1 on another run"):  # another run holds it
        assert _cli(*args) == 2
        assert f"{tmp_path / 'out'}: in use by another translate-folder run (pid 1 on another run)" in \
            capsys.readouterr().err
        assert not list((tmp_path / "out").glob("*.exr"))
        assert (tmp_path / "out" / LOCK_NAME).read_text() == "pid 1 on another run"  # its lock left as it was
    assert _cli(*args) == 0 and "translated 2" in capsys.readouterr().out  # free again once that run ends
    assert _cli(*args) == 0 and "skipped 2" in capsys.readouterr().out  # a run's own lock never stops its rerun


def test_wait_starts_when_the_other_run_ends(tmp_path):
    """A run holding the folder in another process: --wait says so and waits for it, then translates."""
    _light_fields(tmp_path / "in", 1)
    DST.save(tmp_path / "dst.json")
    (tmp_path / "out").mkdir()
    code = ("import os, sys, time; from pathlib import Path; from lftorch.folder import folder_lock\n"
            "with folder_lock(Path(sys.argv[1]), 'pid x'):\n    print('held', flush=True)\n"
            "    while not os.path.exists(sys.argv[2]): time.sleep(0.05)")
    other = subprocess.Popen([sys.executable, "-c", code, str(tmp_path / "out"), str(tmp_path / "release")],
                             stdout=subprocess.PIPE, text=True, cwd=REPO)
    try:
        assert other.stdout.readline().strip() == "held"
        proc = _start(["translate-folder", tmp_path / "in", tmp_path / "out", "--dst", tmp_path / "dst.json",
                       "--workers", "0", "--no-progress", "--wait"])
        assert "in use by another run (pid x); waiting for it to finish" in proc.stderr.readline()
        assert proc.poll() is None and not list((tmp_path / "out").glob("*.exr"))  # still waiting
        (tmp_path / "release").touch()
        out, err = proc.communicate(timeout=120)
        assert proc.returncode == 0 and "translated 1" in out, err
    finally:
        (tmp_path / "release").touch()
        other.wait()


def _lock_files(folder: Path) -> list[str]:
    return sorted(p.name for p in folder.glob(LOCK_NAME + "*"))


def test_a_run_removes_its_lock_files_on_every_way_out(tmp_path, capsys, monkeypatch):
    """Was: .lftorch-lock and .lftorch-lock-mutex stayed in every output folder. Now they go when the run ends:
    done, with a failed file, stopped by an error, or by Ctrl-C."""
    _light_fields(tmp_path / "in", 2)
    DST.save(tmp_path / "dst.json")
    args = ["translate-folder", tmp_path / "in", tmp_path / "out", "--dst", tmp_path / "dst.json", "--workers", "0",
            "--no-progress"]
    assert _cli(*args) == 0 and not _lock_files(tmp_path / "out")
    (tmp_path / "in" / "lf01.exr").write_bytes(b"not an image")
    assert _cli(*args) == 1 and not _lock_files(tmp_path / "out")

    def stop(kind):
        def raising(*_args, **_kwargs):
            raise kind("stopped mid-run")
        return raising

    for kind, code in ((OSError, 2), (KeyboardInterrupt, 130)):
        with monkeypatch.context() as patch:
            patch.setattr(lftorch.folder, "_run", stop(kind))
            assert _cli(*args) == code and not _lock_files(tmp_path / "out")


def test_the_last_process_of_a_run_removes_the_lock_and_never_another_runs(tmp_path):
    """Ranks of one run share the lock: the first to end leaves it to the others; the last removes it."""
    with folder_lock(tmp_path, "torchrun r x2"):
        with folder_lock(tmp_path, "torchrun r x2"):
            pass
        assert _lock_files(tmp_path) == [LOCK_NAME, LOCK_NAME + "-mutex"]
        assert (tmp_path / LOCK_NAME).read_text() == "torchrun r x2"
    assert not _lock_files(tmp_path)


def test_two_torchrun_launches_with_the_default_run_id_never_share_a_folder(tmp_path, capsys, monkeypatch):
    """Was: a launch without --rdzv-id has the run id "none" (torchrun --master-port, or --rdzv-endpoint), so the
    ranks of a second launch into the same folder took the first's lock for their own and wrote beside it. Now a
    launch is also known by its rendezvous address; the ranks of one launch still share the folder."""
    _light_fields(tmp_path / "in", 2)
    DST.save(tmp_path / "dst.json")
    args = ["translate-folder", tmp_path / "in", tmp_path / "out", "--dst", tmp_path / "dst.json", "--workers", "0",
            "--no-progress"]
    launch = {"TORCHELASTIC_RUN_ID": "none", "MASTER_ADDR": "127.0.0.1", "MASTER_PORT": "29500", "WORLD_SIZE": "2"}
    for name, value in {**launch, "RANK": "0"}.items():
        monkeypatch.setenv(name, value)
    with folder_lock(tmp_path / "out", lftorch.folder._run_key(2)):  # rank 0 of the first launch, at work
        monkeypatch.setenv("RANK", "1")
        monkeypatch.setenv("MASTER_PORT", "29501")  # rank 1 of a second launch
        assert _cli(*args) == 2
        assert (f"{tmp_path / 'out'}: in use by another translate-folder run (torchrun none x2 at 127.0.0.1:29500 on "
                f"{os.uname().nodename})") in capsys.readouterr().err
        assert not list((tmp_path / "out").glob("*.exr"))
        monkeypatch.setenv("MASTER_PORT", "29500")  # rank 1 of the first launch
        assert _cli(*args) == 0 and "translated 1" in capsys.readouterr().out
    # two machines: each its own launch at its loopback address, or two ranks of one launch at the first's address
    keys = {}
    for address in ("127.0.0.1", "node0.cluster"):
        monkeypatch.setenv("MASTER_ADDR", address)
        for machine in ("node0", "node1"):
            monkeypatch.setattr(os, "uname", lambda machine=machine: types.SimpleNamespace(nodename=machine))
            keys[address, machine] = lftorch.folder._run_key(2)
    assert keys["127.0.0.1", "node0"] != keys["127.0.0.1", "node1"]
    assert keys["node0.cluster", "node0"] == keys["node0.cluster", "node1"]


def test_the_lock_of_a_killed_run_is_taken_over_saying_whose(tmp_path):
    _light_fields(tmp_path / "in", 1)
    DST.save(tmp_path / "dst.json")
    code = ("import sys; from pathlib import Path; from lftorch.folder import folder_lock\n"
            "with folder_lock(Path(sys.argv[1]), 'pid 4242 on elsewhere'):\n    print('held', flush=True)\n"
            "    sys.stdin.read()")
    other = subprocess.Popen([sys.executable, "-c", code, str(tmp_path / "out")], stdin=subprocess.PIPE,
                             stdout=subprocess.PIPE, text=True, cwd=REPO)
    assert other.stdout.readline().strip() == "held"
    other.kill()
    other.wait()
    assert (tmp_path / "out" / LOCK_NAME).read_text() == "pid 4242 on elsewhere"  # left behind by the kill
    proc = _start(["translate-folder", tmp_path / "in", tmp_path / "out", "--dst", tmp_path / "dst.json",
                   "--workers", "0", "--no-progress"])
    out, err = proc.communicate(timeout=120)
    assert proc.returncode == 0 and "translated 1" in out, err
    assert f"{tmp_path / 'out'}: taking over the lock of a run that was killed (pid 4242 on elsewhere" in err
    assert not _lock_files(tmp_path / "out")


@contextlib.contextmanager
def _run_with_workers(tmp_path: Path):
    """A translate-folder run of 30 light fields with 2 loader workers, once it has written its first output; its
    process group is killed on the way out."""
    frame = Frame(hogels=(24, 24), directions=(8, 8), fov_deg=40, size=(3.0, 3.0))
    _light_fields(tmp_path / "in", 30, frame=frame)
    frame.replace(z=0.2, hogels=(20, 20)).save(tmp_path / "dst.json")
    proc = _start(["translate-folder", tmp_path / "in", tmp_path / "out", "--dst", tmp_path / "dst.json",
                   "--workers", "2", "--batch", "1", "--no-progress"])
    try:
        deadline = time.monotonic() + 60
        while not list((tmp_path / "out").glob("*.lftorch.json")):
            assert proc.poll() is None and time.monotonic() < deadline, proc.communicate()
            time.sleep(0.002)
        yield proc
    finally:
        with contextlib.suppress(ProcessLookupError):
            os.killpg(proc.pid, signal.SIGKILL)
        proc.communicate()


def test_a_run_killed_alone_leaves_no_lock_with_its_loader_workers(tmp_path):
    """Was: the loader's workers, forked while the run held the folder, held its lock with it: a run killed alone
    (kill -9 of its pid, the OOM killer) left them holding it until they saw their parent gone (up to 5 s), and a
    run started meanwhile stopped as "in use by another run", naming the dead one. Now the workers let go of it."""
    import fcntl

    with _run_with_workers(tmp_path) as proc:
        os.kill(proc.pid, signal.SIGKILL)  # the run's own process only
        assert proc.wait() == -signal.SIGKILL
        os.killpg(proc.pid, 0)  # its workers are still there (a process group without members raises)
        lock = os.open(tmp_path / "out" / LOCK_NAME, os.O_RDWR)
        try:
            fcntl.flock(lock, fcntl.LOCK_EX | fcntl.LOCK_NB)  # free at once
        finally:
            os.close(lock)


def test_a_run_whose_loader_worker_is_killed_ends(tmp_path):
    """Was: a loader worker killed (kill -9, the OOM killer's choice) made the run raise, and its exit then waited
    forever for the other workers, which ignore the SIGTERM multiprocessing stops them with. Now they are stopped
    before the error leaves the run: it ends, saying so, and the folder is free."""
    with _run_with_workers(tmp_path) as proc:
        workers = Path(f"/proc/{proc.pid}/task/{proc.pid}/children").read_text().split()
        os.kill(int(workers[0]), signal.SIGKILL)
        _, err = proc.communicate(timeout=30)
        assert proc.returncode == 1 and "RuntimeError: DataLoader worker (pid" in err and workers[0] in err
        assert not _lock_files(tmp_path / "out")


def test_earlier_outputs_inside_the_input_are_never_inputs(tmp_path, capsys):
    """Was: outputs an earlier run wrote inside IN (IN/out1) were read as inputs by a run into IN/out2."""
    _light_fields(tmp_path / "in", 2)
    DST.save(tmp_path / "dst.json")
    run = ["translate-folder", tmp_path / "in", None, "--dst", tmp_path / "dst.json", "--workers", "0",
           "--no-progress"]
    assert _cli(*[a if a is not None else tmp_path / "in" / "out1" for a in run]) == 0
    capsys.readouterr()
    assert _cli(*[a if a is not None else tmp_path / "in" / "out2" for a in run]) == 0
    captured = capsys.readouterr()
    assert "translated 2, skipped 0 (already done), failed 0" in captured.out
    assert "left out 2 image(s) with a record beside them" in captured.err
    assert sorted(p.name for p in (tmp_path / "in" / "out2").glob("*.exr")) == ["lf00.exr", "lf01.exr"]


@pytest.mark.parametrize("variables,message", [
    ({"RANK": "one"}, "RANK='one' is not an integer"), ({"WORLD_SIZE": "2.5"}, "WORLD_SIZE='2.5' is not an integer"),
    ({"RANK": "3", "WORLD_SIZE": "2"}, "RANK=3, WORLD_SIZE=2"), ({"WORLD_SIZE": "0"}, "WORLD_SIZE=0"),
])
def test_rank_variables_are_named_when_wrong(tmp_path, variables, message, monkeypatch, capsys):
    _light_fields(tmp_path / "in", 1)
    DST.save(tmp_path / "dst.json")
    for name, value in variables.items():
        monkeypatch.setenv(name, value)
    assert _cli("translate-folder", tmp_path / "in", tmp_path / "out", "--dst", tmp_path / "dst.json",
                "--no-progress") == 2
    assert message in capsys.readouterr().err and not (tmp_path / "out").exists()


def test_channel_names_are_kept_or_refused(tmp_path, capsys):
    """Was: an EXR's R, G, B, Z written as R, G, B, A."""
    lf = torch.rand(4, *SMALL.image_shape)
    io.write_light_field(tmp_path / "rgbz.exr", lf, SMALL, channels=("R", "G", "B", "Z"))
    assert io.channel_names(tmp_path / "rgbz.exr") == ("R", "G", "B", "Z")
    DST.save(tmp_path / "dst.json")
    assert _cli("translate", tmp_path / "rgbz.exr", "--dst", tmp_path / "dst.json", "-o", tmp_path / "o.exr") == 0
    assert io.channel_names(tmp_path / "o.exr") == ("R", "G", "B", "Z")
    assert _cli("translate", tmp_path / "rgbz.exr", "--dst", tmp_path / "dst.json", "-o", tmp_path / "o.png",
                "--clip") == 2
    assert "o.png: a .png file cannot keep the channel names R, G, B, Z (it stores R, G, B, A)" in \
        capsys.readouterr().err
    assert not (tmp_path / "o.png").exists() and not _temporaries(tmp_path)
    assert _cli("translate-folder", tmp_path, tmp_path / "out", "--dst", tmp_path / "dst.json", "--workers", "0",
                "--no-progress") == 0
    assert io.channel_names(tmp_path / "out" / "rgbz.exr") == ("R", "G", "B", "Z")


@pytest.mark.parametrize("fmt", ["uint16", "float"])
def test_a_bit_depth_the_output_cannot_hold_is_refused_unless_named(tmp_path, fmt, capsys):
    """Was: float or 16-bit input into .bmp written 8-bit with exit 0."""
    io.write_light_field(tmp_path / "in.tif", torch.rand(3, *SMALL.image_shape), SMALL, format=fmt)
    SMALL.save(tmp_path / "same.json")
    args = ["translate", tmp_path / "in.tif", "--dst", tmp_path / "same.json", "--mode", "nearest"]
    assert _cli(*args, "-o", tmp_path / "o.bmp") == 2
    assert f"o.bmp: a .bmp file stores at most uint8 pixels and the input is {fmt}" in capsys.readouterr().err
    assert not (tmp_path / "o.bmp").exists()
    assert _cli(*args, "-o", tmp_path / "o.bmp", "--format", "uint8") == 0 and io.image_format(tmp_path / "o.bmp") == \
        "uint8"
    assert _cli("translate-folder", tmp_path, tmp_path / "out", "--dst", tmp_path / "same.json", "--ext", "bmp",
                "--workers", "0", "--no-progress") == 1
    assert "stores at most uint8 pixels" in capsys.readouterr().err


def test_onnx_example_never_writes_over_its_input_nor_a_users_tmp_file(tmp_path):
    """Was: `examples/onnx_inference.py m.onnx o.png o.png` replaced its input, and it clobbered result.tmp.exr.
    Also: a float input written into PNG was 8-bit and clipped without a word."""
    pytest.importorskip("onnxruntime")
    from lftorch.export import export_onnx

    src = Frame(hogels=(4, 3), directions=(3, 2), fov_deg=30, size=(2.0, 1.5))
    export_onnx(src, src.replace(z=0.1), tmp_path / "m.onnx")
    lf = torch.rand(3, *src.image_shape)
    lf[0, 0, 0] = 1.7
    io.write_image(tmp_path / "in.exr", lf)
    (tmp_path / "result.tmp.exr").write_bytes(b"the user's")
    env = {**os.environ, "PYTHONPATH": str(REPO)}  # lftorch as installed, without relying on the install
    run = lambda *a: subprocess.run([sys.executable, str(REPO / "examples" / "onnx_inference.py"),  # noqa: E731
                                     *map(str, a)], capture_output=True, text=True, cwd=tmp_path, env=env)
    before = _digests(tmp_path)
    for output in ("in.exr", "m.onnx"):
        proc = run(tmp_path / "m.onnx", tmp_path / "in.exr", tmp_path / output)
        assert proc.returncode == 1 and "would overwrite" in proc.stderr
    proc = run(tmp_path / "m.onnx", tmp_path / "in.exr", tmp_path / "o.png")
    assert proc.returncode == 1 and "a uint16 file cannot hold" in proc.stderr  # 1.7 is no PNG value
    assert _digests(tmp_path) == before
    assert run(tmp_path / "m.onnx", tmp_path / "in.exr", tmp_path / "o.png", "--clip").returncode == 0
    assert io.image_format(tmp_path / "o.png") == "uint16"  # a float input keeps 16 bits in a PNG
    assert run(tmp_path / "m.onnx", tmp_path / "in.exr", tmp_path / "result.exr").returncode == 0
    assert (tmp_path / "result.tmp.exr").read_bytes() == b"the user's"
    assert [p.name for p in _temporaries(tmp_path)] == ["result.tmp.exr"]  # the user's own, and nothing of ours


def test_export_never_writes_the_model_over_a_frame_it_reads(tmp_path):
    SMALL.save(tmp_path / "src.json")
    DST.save(tmp_path / "dst.json")
    before = _digests(tmp_path)
    proc = subprocess.run([sys.executable, str(REPO / "export" / "export_onnx.py"), "--src", str(tmp_path / "src.json"),
                           "--dst", str(tmp_path / "dst.json"), "-o", str(tmp_path / "src.json")],
                          capture_output=True, text=True, cwd=REPO)
    assert proc.returncode == 1 and "the model would overwrite the source frame" in proc.stderr, proc.stderr
    assert _digests(tmp_path) == before


# ----------------------------------------------------------------------- review r4: every writer, faults injected


@pytest.mark.parametrize("mask", ["read-only", "a folder"])
def test_a_mask_that_cannot_be_written_leaves_the_previous_output(tmp_path, mask, capsys):
    """Was: `translate -o o.png --mask m.png` with m.png read-only (or a folder) replaced o.png and its frame, then
    failed on the mask: the command failed and the previous output was gone all the same."""
    _light_fields(tmp_path, 1)
    DST.save(tmp_path / "dst.json")
    assert _cli("translate", tmp_path / "lf00.exr", "--dst", tmp_path / "dst.json", "-o", tmp_path / "o.exr",
                "--mask", tmp_path / "m.png") == 0
    if mask == "read-only":
        (tmp_path / "m.png").chmod(0o444)
    else:
        (tmp_path / "m.png").unlink()
        (tmp_path / "m.png").mkdir()
    before = _digests(tmp_path)
    assert _cli("translate", tmp_path / "lf00.exr", "--dst", tmp_path / "dst.json", "-o", tmp_path / "o.exr",
                "--mask", tmp_path / "m.png", "--mode", "nearest") == 2
    err = capsys.readouterr().err
    assert f"{tmp_path / 'm.png'}: cannot write: " in err and err.count("\n") == 1, err
    assert _digests(tmp_path) == before and not _temporaries(tmp_path)


@pytest.mark.parametrize("command", ["translate", "show"])
def test_an_output_that_is_a_folder_is_named_as_one(tmp_path, command, capsys):
    """Was: `-o results` (an existing folder) said "'' is not a file extension", and `show` named no path."""
    _light_fields(tmp_path, 1, ext=".png")
    DST.save(tmp_path / "dst.json")
    (tmp_path / "results").mkdir()
    before = _digests(tmp_path)
    args = (["translate", tmp_path / "lf00.png", "--dst", tmp_path / "dst.json"] if command == "translate" else
            ["show", tmp_path / "lf00.png", "--views", "2", "--no-progress"])
    assert _cli(*args, "-o", tmp_path / "results") == 2
    assert f"{tmp_path / 'results'}: cannot write: Is a directory" in capsys.readouterr().err
    assert _digests(tmp_path) == before


def test_plan_refuses_an_unwritable_output_folder_before_the_search(tmp_path, monkeypatch, capsys):
    """Was: `plan LF --directions N -o /read-only/p.json` ran the whole search (minutes on a real capture), then
    failed to write."""
    import lftorch.plan

    _light_fields(tmp_path, 1)
    monkeypatch.setattr(lftorch.plan, "frame_for_light_field", lambda *a, **k: pytest.fail("searched first"))
    with _tmpfs(tmp_path / "ro", size="64k", read_only=True) as ro:
        assert _cli("plan", tmp_path / "lf00.exr", "--directions", "2", "-o", ro / "p.json", "--no-progress") == 2
        assert f"{ro}: cannot write into this folder: Read-only file system" in capsys.readouterr().err


def test_a_folder_run_onto_a_full_disk_names_the_file(tmp_path, capsys):
    """Was: "lftorch translate-folder: error: [Errno 28] No space left on device", naming nothing (the lock file,
    the run's first write, failed)."""
    _light_fields(tmp_path / "in", 1)
    DST.save(tmp_path / "dst.json")
    with _tmpfs(tmp_path / "disk", size="64k") as disk:
        _fill(disk, leave=0)
        assert _cli("translate-folder", tmp_path / "in", disk / "out", "--dst", tmp_path / "dst.json",
                    "--no-progress") == 2
        err = capsys.readouterr().err
        assert f"{disk / 'out' / '.lftorch-lock'}: cannot write which run holds the folder: No space left" in err, err
        assert not _temporaries(disk) and not list((disk / "out").glob("lf*")) and not _lock_files(disk / "out")


@pytest.mark.parametrize("case", ["a bad frame file", "the model path is a folder"])
def test_export_script_errors_are_one_line_naming_the_file(tmp_path, case):
    """Was: a traceback (FrameError, WriteError) where every other writer prints one line naming the file."""
    DST.save(tmp_path / "dst.json")
    (tmp_path / "src.json").write_text('{"hogels": [6, 5], "directions": [4, 3], "fov_deg": 40}')
    (tmp_path / "model.onnx").mkdir()
    if case == "the model path is a folder":
        SMALL.save(tmp_path / "src.json")
    before = _digests(tmp_path)
    proc = subprocess.run([sys.executable, str(REPO / "export" / "export_onnx.py"), "--src", str(tmp_path / "src.json"),
                           "--dst", str(tmp_path / "dst.json"), "-o", str(tmp_path / "model.onnx")],
                          capture_output=True, text=True, cwd=REPO)
    expected = {"a bad frame file": f"{tmp_path / 'src.json'}: missing key(s) ['size']",
                "the model path is a folder": f"{tmp_path / 'model.onnx'}: cannot write: Is a directory"}[case]
    assert proc.returncode == 1 and f"export_onnx: FAILED: {expected}" in proc.stderr, proc.stderr
    assert "Traceback" not in proc.stderr and _digests(tmp_path) == before and not _temporaries(tmp_path)


def test_export_refuses_a_channel_count_below_one(tmp_path):
    """Was: a RuntimeError from deep inside the tracer ("cannot reshape tensor of 0 elements")."""
    from lftorch.export import export_onnx

    with pytest.raises(ValueError, match="channels must be an integer >= 1, got 0"):
        export_onnx(SMALL, DST, tmp_path / "m.onnx", channels=0)
    assert not list(tmp_path.iterdir())


@pytest.mark.parametrize("version", ["v7", "v7.3"])
def test_an_lftoolbox_file_on_a_full_disk_keeps_the_old_one_and_names_the_users_path(tmp_path, version):
    """Was (v7.3): h5py's reason named the hidden temporary (``filename = '.a.lftorch-tmp-...mat'``)."""
    pytest.importorskip("h5py")
    from lftorch.lftoolbox import write_lftoolbox

    lf = torch.rand(3, *SMALL.image_shape)
    with _tmpfs(tmp_path / "disk", size="64k") as disk:
        write_lftoolbox(disk / "a.mat", lf, SMALL, version=version)
        good = (disk / "a.mat").read_bytes()
        _fill(disk, leave=0)
        with pytest.raises(OSError) as failed:
            write_lftoolbox(disk / "a.mat", lf, SMALL, version=version)
        assert str(disk / "a.mat") in str(failed.value) and io.TEMPORARY_MARK not in str(failed.value)
        assert (disk / "a.mat").read_bytes() == good and not _temporaries(disk)


@pytest.mark.parametrize("command", ["show", "plan"])
def test_show_and_plan_remove_what_killed_runs_left_beside_their_output(tmp_path, command):
    """Was: only translate and translate-folder removed them; a killed `show` left its hidden temporary for good."""
    _light_fields(tmp_path, 1, ext=".png")
    dead = subprocess.run([sys.executable, "-c", "import os; print(os.getpid())"], capture_output=True,
                          text=True).stdout.strip()
    stale, ours = (tmp_path / "out" / f".{name}{io.TEMPORARY_MARK}{pid}-0123abcd.png"
                   for name, pid in (("sheet", dead), ("other", os.getpid())))
    stale.parent.mkdir()
    for leftover in (stale, ours):
        leftover.write_bytes(b"partial")
    args = (["show", tmp_path / "lf00.png", "-o", tmp_path / "out" / "sheet.png", "--views", "2", "--no-progress"]
            if command == "show" else
            ["plan", "--frame", tmp_path / "lf00.json", "--near", "1", "--far", "2", "-o", tmp_path / "out" / "p.json"])
    assert _cli(*args) == 0
    assert not stale.exists() and ours.read_bytes() == b"partial"  # a running process's temporary is kept


def test_a_light_field_is_never_written_with_a_frame_that_does_not_fit_it(tmp_path):
    """Was: write_light_field wrote a 4×4 image with a frame needing 12×24, a pair read_light_field then refused."""
    io.write_light_field(tmp_path / "lf.png", torch.rand(3, *SMALL.image_shape), SMALL)
    before = _digests(tmp_path)
    with pytest.raises(ValueError, match=rf"lf.png: image is 4×4 pixels, but its .* needs "
                                         rf"{SMALL.image_shape[0]}×{SMALL.image_shape[1]}"):
        io.write_light_field(tmp_path / "lf.png", torch.rand(3, 4, 4), SMALL)
    assert _digests(tmp_path) == before and not _temporaries(tmp_path)
    assert io.read_light_field(tmp_path / "lf.png")[1] == SMALL


def test_a_mask_that_fails_on_a_full_disk_leaves_the_previous_output(tmp_path, capsys):
    """Was: the output and its frame were replaced, then the mask failed: a new output beside the old mask."""
    work = tmp_path / "work"
    _light_fields(work, 1, ext=".png")
    DST.save(work / "dst.json")
    with _tmpfs(tmp_path / "disk", size="64k") as disk:
        assert _cli("translate", work / "lf00.png", "--dst", work / "dst.json", "-o", work / "o.png",
                    "--mask", disk / "mask.png") == 0
        before, mask = _digests(work), (disk / "mask.png").read_bytes()
        _fill(disk, leave=0)
        assert _cli("translate", work / "lf00.png", "--dst", work / "dst.json", "-o", work / "o.png",
                    "--mask", disk / "mask.png", "--mode", "nearest") == 2
        err = capsys.readouterr().err
        assert f"{disk / 'mask.png'}: cannot write" in err and io.TEMPORARY_MARK not in err, err
        assert _digests(work) == before and (disk / "mask.png").read_bytes() == mask
        assert not _temporaries(tmp_path)


# ------------------------------------------------------------------------------ the kernel cache on a bad disk


@pytest.fixture
def tiny_kernel(monkeypatch, tmp_path):
    """build.py's machinery on a one-line library (fast to compile); no cache fault told yet, nothing loaded."""
    from lftorch.kernels import build

    (tmp_path / "kernels").mkdir()
    (tmp_path / "kernels" / "tiny.cpp").write_text('extern "C" int lftorch_answer() { return 42; }\n')
    monkeypatch.setattr(build, "__file__", str(tmp_path / "kernels" / "build.py"))
    monkeypatch.setattr(build, "_unwritable", {})
    build.load.cache_clear()
    yield build
    build.load.cache_clear()


@pytest.mark.parametrize("case,reason", [("a file", "a file, not a folder"), ("full", "No space left on device"),
                                         ("read-only", "Read-only file system")])
def test_an_unwritable_kernel_cache_stops_the_build_and_is_told_once(tiny_kernel, tmp_path, monkeypatch, case,
                                                                     reason):
    """Was: "[Errno 17] File exists: ..." naming no cache; on a full disk the avx2 build failed and the scalar one
    was tried after it (as long, failing the same way)."""
    build = tiny_kernel
    with contextlib.ExitStack() as stack:
        if case == "a file":
            cache = tmp_path / "cache"
            cache.write_text("not a folder")
        else:
            disk = stack.enter_context(_tmpfs(tmp_path / "disk", size="64k", read_only=case == "read-only"))
            cache = disk if case == "read-only" else disk / "cache"
            if case == "full":
                _fill(disk, leave=0)
        monkeypatch.setenv("LFTORCH_CACHE", str(cache))
        compiled = []
        real = build._compile
        monkeypatch.setattr(build, "_compile", lambda *args: compiled.append(args[-1]) or real(*args))
        with pytest.warns(build.KernelUnavailableWarning) as told:
            assert build.load("tiny") is None
        assert len(told) == 1
        message = str(told[0].message)
        assert f"the kernel cache {cache} cannot be written: {reason}" in message and "LFTORCH_CACHE=" in message
        assert len(compiled) <= 1  # no next vector path tried
        build.load.cache_clear()
        with warnings.catch_warnings():
            warnings.simplefilter("error")  # told once: later loads take the torch path quietly, building nothing
            assert build.load("tiny") is None
        assert len(compiled) <= 1


def test_a_full_cache_still_loads_the_libraries_it_holds(tiny_kernel, tmp_path, monkeypatch):
    build = tiny_kernel
    (tmp_path / "kernels" / "held.cpp").write_text('extern "C" int lftorch_answer() { return 7; }\n')
    with _tmpfs(tmp_path / "disk", size="256k") as disk:
        monkeypatch.setenv("LFTORCH_CACHE", str(disk))
        assert build.load("held").lftorch_answer() == 7  # built while there was room
        _fill(disk, leave=0)
        with pytest.warns(build.KernelUnavailableWarning, match="No space left on device"):
            assert build.load("tiny") is None
        build.load.cache_clear()
        with warnings.catch_warnings():
            warnings.simplefilter("error")
            assert build.load("held").lftorch_answer() == 7 and build.load("tiny") is None


def test_every_kernel_door_takes_its_torch_path_under_an_unwritable_cache(tmp_path, monkeypatch):
    from lftorch import bench, depth_translate
    from lftorch.augment import maps
    from lftorch.kernels import build, depth, fused
    from lftorch.translation import PLANS

    (tmp_path / "cache").write_text("not a folder")
    monkeypatch.setenv("LFTORCH_CACHE", str(tmp_path / "cache"))
    monkeypatch.setattr(build, "_unwritable", {})
    build.load.cache_clear()
    PLANS.clear()  # plans made with the libraries loaded before
    try:
        lf = torch.rand(1, 3, *SMALL.image_shape, generator=torch.Generator().manual_seed(0))
        with pytest.warns(build.KernelUnavailableWarning) as told:
            out = translate(lf, SMALL, DST)
            guided = depth_translate(lf, SMALL, DST, torch.zeros(1, 1, *reversed(SMALL.hogels)))
            doors = [fused._library(), fused._tables_library(), depth._library(), maps._library(),
                     bench._probe_library()]
        assert len(told) == 1 and str(tmp_path / "cache") in str(told[0].message)
        assert doors == [None] * 5
        torch.testing.assert_close(out, translate(lf, SMALL, DST, kernel="grid_sample"), atol=0, rtol=0)
        torch.testing.assert_close(guided, out, atol=1e-5, rtol=0)  # zero disparity: the planar translation
    finally:
        build.load.cache_clear()
        PLANS.clear()
