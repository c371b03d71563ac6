"""OpenImageIO reading and writing: formats, scaling, atomic writes and errors that name the file."""

import hashlib
import json
import os
import re

import numpy as np
import pytest
import torch

from lftorch import Frame
from lftorch import io
from lftorch.frame import FrameError


def _image(channels=3, h=5, w=7):
    return torch.rand(channels, h, w, generator=torch.Generator().manual_seed(0))


@pytest.mark.parametrize("name,fmt,tolerance", [
    ("a.png", None, 0.5 / 255), ("a.png", "uint16", 0.5 / 65535), ("a.tif", None, 0.0),
    ("a.tif", "uint16", 0.5 / 65535), ("a.exr", None, 0.0), ("a.exr", "half", 1e-3),
])
def test_round_trip(tmp_path, name, fmt, tolerance):
    image = _image()
    io.write_image(tmp_path / name, image, format=fmt)
    back = io.read_image(tmp_path / name)
    assert back.shape == image.shape and back.dtype == torch.float32
    assert float((back - image).abs().max()) <= tolerance + 1e-7


def test_integer_files_are_scaled_to_unit_range(tmp_path):
    import OpenImageIO as oiio

    pixels = np.array([[[0], [255]], [[128], [64]]], dtype=np.uint8)
    out = oiio.ImageOutput.create(str(tmp_path / "g.png"))
    out.open(str(tmp_path / "g.png"), oiio.ImageSpec(2, 2, 1, "uint8"))
    out.write_image(pixels)
    out.close()
    back = io.read_image(tmp_path / "g.png")
    torch.testing.assert_close(back, torch.tensor([[[0, 255], [128, 64]]], dtype=torch.float32) / 255)


def test_png_refuses_out_of_range_values_unless_clipped(tmp_path):
    """Issue #10: values a format cannot hold are an error, no longer clipped silently; clip=True clips."""
    with pytest.raises(ValueError, match=r"c\.png: 2 value\(s\) a uint8 file cannot hold: 2 outside \[0, 1\]"):
        io.write_image(tmp_path / "c.png", torch.tensor([[[-0.5, 1.5]]]))
    assert not os.listdir(tmp_path)
    io.write_image(tmp_path / "c.png", torch.tensor([[[-0.5, 1.5, 1 + 0.4 / 255]]]), clip=True)
    assert io.read_image(tmp_path / "c.png").flatten().tolist() == [0.0, 1.0, 1.0]
    io.write_image(tmp_path / "d.png", torch.tensor([[[-0.4 / 255, 1 + 0.4 / 255]]]))  # rounds into range anyway
    assert io.read_image(tmp_path / "d.png").flatten().tolist() == [0.0, 1.0]


@pytest.mark.parametrize("name,like,expected", [
    ("a.png", None, "uint8"), ("a.exr", None, "float"), ("a.tif", None, "float"), ("a.bmp", "uint8", "uint8"),
    ("a.png", "uint16", "uint16"), ("a.png", "half", "uint16"), ("a.png", "float", "uint16"),
    ("a.exr", "uint8", "float"), ("a.exr", "half", "half"), ("a.tif", "half", "half"), ("a.hdr", "uint8", "float"),
])
def test_output_format_keeps_the_inputs_precision_where_the_type_allows(name, like, expected):
    assert io.output_format(name, like=like) == expected


@pytest.mark.parametrize("name,like", [("a.bmp", "uint16"), ("a.bmp", "float"), ("a.jpg", "half"), ("a.gif", "uint16")])
def test_output_format_refuses_to_drop_bits(name, like):
    """Was: 16-bit or float input into .bmp written 8-bit, exit 0."""
    with pytest.raises(ValueError, match=rf"{name}: a \.\w+ file stores at most uint8 pixels and the input is {like}"):
        io.output_format(name, like=like)


def test_temporary_files_have_a_recognisable_name_beside_the_target(tmp_path):
    with io.atomic_path(tmp_path / "moved.png") as tmp:
        assert os.path.dirname(tmp) == str(tmp_path)
        assert re.fullmatch(rf"\.moved{re.escape(io.TEMPORARY_MARK)}{os.getpid()}-[0-9a-f]{{8}}\.png",
                            os.path.basename(tmp))
        assert os.path.isfile(tmp)  # created first, so an unwritable folder fails before any work


def test_file_extension_takes_both_spellings():
    assert io.file_extension("exr") == io.file_extension(".exr") == ".exr"
    for bad in ("", ".", "a/b", ".tar.gz"):
        with pytest.raises(ValueError, match="is not a file extension"):
            io.file_extension(bad)
    with pytest.raises(ValueError, match="no writer for this file type"):
        io.file_extension("nosuchformat")


def test_input_guard_compares_resolved_names_and_inodes(tmp_path):
    (tmp_path / "lf.png").write_bytes(b"x")
    os.link(tmp_path / "lf.png", tmp_path / "hard.png")
    guard = io.InputGuard([("the input", tmp_path / "lf.png")])
    for alias in (tmp_path / "hard.png", tmp_path / "." / "lf.png"):
        with pytest.raises(ValueError, match="would overwrite the input"):
            guard.claim("the output", alias)
    guard.claim("the output", tmp_path / "o.png")
    guard.claim("the frame", tmp_path / "o.json", shared=True)
    guard.claim("the frame", tmp_path / "o.json", shared=True)  # one frame for several outputs is fine
    with pytest.raises(ValueError, match="would overwrite the output"):
        guard.claim("the mask", tmp_path / "o.png")


def test_errors_name_the_file(tmp_path):
    with pytest.raises(FileNotFoundError, match=r"nothing\.png: no such image file"):
        io.read_image(tmp_path / "nothing.png")
    (tmp_path / "corrupt.png").write_bytes(b"\x89PNG\r\n\x1a\n" + b"garbage" * 10)
    with pytest.raises(OSError, match=r"corrupt\.png: cannot"):
        io.read_image(tmp_path / "corrupt.png")
    with pytest.raises(ValueError, match=r"x\.png: write_image takes a \(C, H, W\) tensor"):
        io.write_image(tmp_path / "x.png", torch.zeros(1, 1, 2, 2))
    with pytest.raises(ValueError, match="unknown pixel format"):
        io.write_image(tmp_path / "x.png", torch.zeros(1, 2, 2), format="int7")


def test_failed_write_leaves_the_old_file_and_no_temporary(tmp_path):
    target = tmp_path / "keep.png"
    io.write_image(target, torch.zeros(1, 2, 2))
    before = target.read_bytes()
    with pytest.raises(OSError, match=r"keep\.unknownext|keep\.png|no OpenImageIO writer"):
        io.write_image(tmp_path / "keep.unknownext", torch.zeros(1, 2, 2))
    with pytest.raises(RuntimeError):
        with io.atomic_path(target) as tmp:
            with open(tmp, "wb") as fh:
                fh.write(b"half")
            raise RuntimeError("interrupted")
    assert target.read_bytes() == before
    assert sorted(os.listdir(tmp_path)) == ["keep.png"]


def test_written_files_get_the_usual_permissions(tmp_path):
    umask = os.umask(0o022)
    os.umask(umask)
    io.write_image(tmp_path / "p.png", torch.zeros(1, 2, 2))
    Frame(hogels=1, directions=1, fov_deg=10, size=1).save(tmp_path / "p.json")
    for name in ("p.png", "p.json"):
        assert (tmp_path / name).stat().st_mode & 0o777 == 0o666 & ~umask


def test_light_field_travels_with_its_frame(tmp_path):
    frame = Frame(hogels=(3, 2), directions=(2, 4), fov_deg=30, size=1, name="small")
    lf = _image(h=8, w=6)
    io.write_light_field(tmp_path / "lf.exr", lf, frame)
    assert (tmp_path / "lf.json").is_file()
    back, back_frame = io.read_light_field(tmp_path / "lf.exr")
    assert back_frame == frame and torch.equal(back, lf)
    with pytest.raises(ValueError, match=r"lf\.exr: image is 8×6 pixels, but its frame .* needs 8×8"):
        io.read_light_field(tmp_path / "lf.exr", frame.replace(hogels=(4, 2)))


PAIR = Frame(hogels=(3, 2), directions=(2, 2), fov_deg=40, size=(1.5, 1.0), name="pair")


def test_a_frame_file_records_its_image_and_a_pair_cut_short_is_refused(tmp_path):
    """The torn pair a kill between the two renames leaves (the new frame file, the old image) is an error naming
    both files, never read as a pair; the record is not part of the frame."""
    old, new = torch.rand(3, *PAIR.image_shape), torch.rand(3, *PAIR.image_shape)
    io.write_light_field(tmp_path / "a.exr", old, PAIR)
    io.write_light_field(tmp_path / "next" / "a.exr", new, PAIR.replace(z=0.5))
    recorded = json.loads((tmp_path / "next" / "a.json").read_text())["images"]
    data = (tmp_path / "next" / "a.exr").read_bytes()
    assert recorded == {"a.exr": {"size": len(data), "sha256": hashlib.sha256(data).hexdigest()}}
    assert Frame.load(tmp_path / "next" / "a.json") == PAIR.replace(z=0.5)  # the record is not the frame's
    os.replace(tmp_path / "next" / "a.json", tmp_path / "a.json")  # the frame renamed, the image not yet
    for frame in (None, PAIR.replace(z=0.5)):  # read beside, or given as the frame beside (a folder's loader)
        with pytest.raises(ValueError, match=re.escape(f"{tmp_path / 'a.exr'}: not the image its frame file "
                                                       f"{tmp_path / 'a.json'} was written with")):
            io.read_light_field(tmp_path / "a.exr", frame)
    lf, frame = io.read_light_field(tmp_path / "a.exr", PAIR)  # another frame, given: the file beside is not read
    assert frame == PAIR and torch.equal(lf, old)
    io.write_image(tmp_path / "a.exr", new)  # now the image it records: a whole pair again
    lf, frame = io.read_light_field(tmp_path / "a.exr")
    assert frame == PAIR.replace(z=0.5) and torch.equal(lf, new)


@pytest.mark.parametrize("recorded", [True, False])
@pytest.mark.parametrize("change", ["replaced", "rewritten in place"])
def test_the_hash_a_read_returns_is_of_the_pixels_it_returns(tmp_path, monkeypatch, recorded, change):
    """read_light_field(..., return_sha256=True) gives the file's SHA-256, hashed once for the caller and the check
    against its frame file's record (where it has one); a file another program changes between the hash and the
    decode is an error naming it, never pixels of one content with the hash of another."""
    old, new = torch.rand(3, *PAIR.image_shape), torch.rand(3, *PAIR.image_shape)
    path = tmp_path / "a.png"
    if recorded:
        io.write_light_field(path, old, PAIR)
    else:  # a frame file written otherwise: no record to check, the hash still taken
        PAIR.save(tmp_path / "a.json")
        io.write_image(path, old)
    io.write_image(tmp_path / "new.png", new, format="uint16")  # (another size than the uint8 a.png)
    lf, frame, digest = io.read_light_field(path, return_sha256=True)
    assert frame == PAIR and torch.equal(lf, io.read_image(path))
    assert digest == hashlib.sha256(path.read_bytes()).hexdigest()
    read_image = io.read_image

    def changed_first(name):  # the other program, between the hash and the decode
        if change == "replaced":
            os.replace(tmp_path / "new.png", name)
        else:
            (tmp_path / "a.png").write_bytes((tmp_path / "new.png").read_bytes())
        return read_image(name)

    monkeypatch.setattr(io, "read_image", changed_first)
    with pytest.raises(OSError, match=re.escape(f"{path}: changed while it was read")):
        io.read_light_field(path, return_sha256=True)


@pytest.mark.parametrize("when", ["read_json", "file_sha256"])
def test_a_pair_rewritten_while_it_is_read_is_not_taken_for_a_pair_cut_short(tmp_path, monkeypatch, when):
    """Was: a pair another program rewrote (write_light_field) once its frame file was read, or while its image was
    hashed, was an error saying the pair's write was cut short and to write it again or drop its record. Now it is
    the read's "changed while it was read"; read again, it is the new pair."""
    path, new = tmp_path / "a.png", torch.rand(3, *PAIR.image_shape)
    io.write_light_field(path, torch.rand(3, *PAIR.image_shape), PAIR)
    real = getattr(io, when)

    def rewritten_first(*args):  # the other program, once: after the frame file's read, or before the hash
        value = real(*args) if when == "read_json" else None
        monkeypatch.setattr(io, when, real)
        io.write_light_field(path, new, PAIR.replace(z=0.5))
        return value if when == "read_json" else real(*args)

    monkeypatch.setattr(io, when, rewritten_first)
    with pytest.raises(OSError, match=re.escape(f"{path}: changed while it was read")):
        io.read_light_field(path)
    lf, frame = io.read_light_field(path)
    assert frame == PAIR.replace(z=0.5) and torch.equal(lf, io.read_image(path))


def test_frame_files_without_a_record_and_shared_frames_still_read(tmp_path):
    PAIR.save(tmp_path / "old.json")  # as written before, or by hand: taken as it is
    io.write_image(tmp_path / "old.exr", torch.rand(3, *PAIR.image_shape))
    assert io.read_light_field(tmp_path / "old.exr")[1] == PAIR
    png, exr = torch.rand(3, *PAIR.image_shape), torch.rand(3, *PAIR.image_shape)
    io.write_light_field(tmp_path / "b.png", png, PAIR)
    io.write_light_field(tmp_path / "b.exr", exr, PAIR)  # b.json is both images' frame: it records both
    assert sorted(json.loads((tmp_path / "b.json").read_text())["images"]) == ["b.exr", "b.png"]
    torch.testing.assert_close(io.read_light_field(tmp_path / "b.png")[0], png, atol=0.5 / 255, rtol=0)
    assert torch.equal(io.read_light_field(tmp_path / "b.exr")[0], exr)


@pytest.mark.parametrize("images", [[], {"a.exr": {"size": -1, "sha256": "0" * 64}}, {"a.exr": {"size": 3}},
                                    {"a.exr": {"size": 3, "sha256": "xyz"}}])
def test_a_malformed_image_record_is_an_error_naming_the_key_and_file(tmp_path, images):
    (tmp_path / "a.json").write_text(json.dumps({**PAIR.to_dict(), "images": images}))
    with pytest.raises(FrameError, match=re.escape(f"{tmp_path / 'a.json'}: key 'images': expected")):
        Frame.load(tmp_path / "a.json")


def test_a_record_of_no_json_value_given_to_from_dict_is_the_same_error():
    """Frame.from_dict takes any mapping: a record holding what JSON cannot write (a set) is quoted, not a
    TypeError from quoting it."""
    with pytest.raises(FrameError, match=r"key 'images': expected .*got \{\"a.exr\": \"\{1\}\"\}"):
        Frame.from_dict({**PAIR.to_dict(), "images": {"a.exr": {1}}})


def test_a_broken_frame_file_beside_is_replaced_without_its_records(tmp_path):
    (tmp_path / "c.json").write_text('{"hogels": [3, 2], "images": []}')  # not a frame: nothing of it is kept
    io.write_light_field(tmp_path / "c.exr", torch.rand(3, *PAIR.image_shape), PAIR)
    assert sorted(json.loads((tmp_path / "c.json").read_text())["images"]) == ["c.exr"]
    assert io.read_light_field(tmp_path / "c.exr")[1] == PAIR


def test_two_writers_of_images_sharing_a_frame_file_keep_both_records(tmp_path):
    """a.png and a.exr share a.json: two writers at once each read its records, added their own and saved, so one
    could save over the other's new record and a correct pair then read as cut short (7 of 60 reads before)."""
    import threading

    frame = Frame(hogels=(8, 8), directions=(3, 3), fov_deg=(20, 20), size=(1, 1), z=0.0)
    paths = [tmp_path / "a.png", tmp_path / "a.exr"]
    for path, other in (paths, paths[::-1]):
        io.write_light_field(path, torch.rand(3, 24, 24), frame, also_written=[other])
    for _ in range(20):
        writers = [threading.Thread(target=io.write_light_field, args=(path, torch.rand(3, 24, 24), frame),
                                    kwargs=dict(also_written=[other])) for path, other in (paths, paths[::-1])]
        for w in writers:
            w.start()
        for w in writers:
            w.join()
        for path in paths:
            io.read_light_field(path)  # (refused, naming both files, where a record was lost)
