"""Light-field folders: a Dataset of integral images with JSON frames, and loaders for real captures.

- :class:`LightFieldFolder`: integral images in a folder tree (any OpenImageIO format), each with its
  frame as ``NAME.json`` beside it or one ``frame.json`` in its folder or a folder above it.
- :class:`HCIDataset`: labelled HCI scenes: light field, centre-view disparity and its valid mask.
- :func:`read_hci`: the HCI 4D Light Field Benchmark (``input_CamNNN.png`` + ``parameters.cfg``) as one
  frame on the focus plane, in millimetres, converging on the cameras' plane.
- :func:`read_views`: any folder of views — HCI, Stanford gantry ``out_YY_XX_<y>_<x>[_].png``, plenopticam
  ``RR_CC.png``, decoded Lytro ``*_RR_CC.png`` — as hogels = pixels, directions = views.
- :func:`read_pfm`, :func:`write_pfm`: PFM disparity maps (HCI's format), from :mod:`lftorch.io`.

**Camera order.** A camera to the right of (below) another sees each point of the frame with a smaller slope,
so in lftorch's *direction* order the direction index runs against the camera index: direction ``(ay, ax)`` is
camera ``(Ay-1-row, Ax-1-col)``. :func:`read_hci` and :func:`read_views` take ``order="direction"`` (the default)
or ``order="camera"`` (direction index = camera index, as training codes index views; the frame then has
``flip_directions``, so every lftorch operation still reads it exactly). A disparity is hogels per +1 index:
HCI's ground truth is the disparity in direction order, and its negative in camera order.
``lftorch.layout`` converts views and mosaics between the two orders.

Items of :class:`LightFieldFolder` and :class:`HCIDataset` batch with torch's default ``DataLoader`` collate:
importing this module registers :class:`~lftorch.Frame` with it (frames come out as lists).
"""

from __future__ import annotations

import configparser
import math
import os
import re
from pathlib import Path
from typing import Any, Callable, Sequence

import numpy as np
import torch
from torch import Tensor
from torch.utils.data import Dataset
from torch.utils.data._utils.collate import default_collate_fn_map

from . import io
from .frame import Frame
from .io import IMAGE_EXTENSIONS, read_pfm, write_pfm  # noqa: F401 - formats live in io; named here for HCI users
from .layout import ORDERS, frame_order, to_integral

__all__ = [
    "LightFieldFolder", "HCIDataset", "collate_light_fields", "IMAGE_EXTENSIONS", "FOLDER_FRAME",
    "read_hci", "hci_frame", "read_hci_parameters", "read_pfm", "write_pfm", "hci_disparity_to_depth",
    "hci_depth_to_disparity", "read_views", "lytro_frame", "VIEW_DEFAULTS", "CALIBRATION",
]

FOLDER_FRAME = "frame.json"


def captures_folder() -> Path:
    """Where the real captures are looked for: ``$LFTORCH_DATA`` if set, else ``../shared/data`` (relative to the
    working directory, as the README's blocks run from the repository's root)."""
    return Path(os.environ.get("LFTORCH_DATA") or "../shared/data")


def _collate_frames(batch: Sequence[Frame], *, collate_fn_map: dict | None = None) -> list[Frame]:
    """A batch of frames is the list of them: a frame is a value, not a tensor."""
    return list(batch)


default_collate_fn_map[Frame] = _collate_frames


# ------------------------------------------------------------------------------------------- datasets


def _frame_for(image: Path, root: Path) -> Path:
    """``NAME.json`` beside the image, else the nearest ``frame.json`` from its folder up to ``root``."""
    beside = io.frame_path(image)
    if beside.is_file():
        return beside
    for folder in [image.parent, *image.parent.parents]:
        if (folder / FOLDER_FRAME).is_file():
            return folder / FOLDER_FRAME
        if folder == root:
            break
    raise FileNotFoundError(f"{image}: no frame: neither {beside.name} beside it nor {FOLDER_FRAME} in "
                            f"{image.parent} or a folder above it up to {root}")


class LightFieldFolder(Dataset):
    """Integral images under ``root`` (recursive, sorted), each with its :class:`~lftorch.Frame`.

    Args:
        root: the folder.
        transform: applied to each ``lf`` tensor.
        frame: use this frame for every image instead of the JSON files.
        extensions: image file endings to take (case-insensitive).
        files: take these files (paths under ``root``) instead of searching; e.g. to skip finished ones.
        on_error: ``"raise"`` (default), or ``"return"`` to get ``{"path": str, "error": str}`` items for files
            that cannot be loaded, so that one bad file does not stop a whole pass over the folder.

    An item is ``{"lf": (C, H, W) float32, "frame": Frame, "path": str}``; the default ``DataLoader`` collate
    batches them (``lf`` stacked, ``frame`` and ``path`` as lists), and :func:`collate_light_fields` also batches
    light fields of different shapes and ``on_error="return"`` items. Frames are resolved
    when the dataset is made, so a missing or invalid frame fails at once, naming the file; an image that
    cannot be read or does not fit its frame fails when loaded, naming the file.
    """

    def __init__(self, root: str | os.PathLike, transform: Callable[[Tensor], Tensor] | None = None, *,
                 frame: Frame | None = None, extensions: Sequence[str] = IMAGE_EXTENSIONS,
                 files: Sequence[str | os.PathLike] | None = None, on_error: str = "raise"):
        if on_error not in ("raise", "return"):
            raise ValueError(f"on_error must be 'raise' or 'return', got {on_error!r}")
        self.root = Path(root)
        self.on_error = on_error
        if not self.root.is_dir():
            raise FileNotFoundError(f"{self.root}: no such folder")
        exts = tuple(e.lower() for e in extensions)
        if files is None:
            files = sorted(p for p in self.root.rglob("*") if p.is_file() and p.suffix.lower() in exts
                           and not p.name.startswith("."))
        self.files = [Path(f) for f in files]
        self.transform = transform
        loaded: dict[Path, Frame] = {}
        self.frames: list[Frame | Exception] = []
        for path in self.files:
            if frame is not None:
                self.frames.append(frame)
                continue
            try:
                json_path = _frame_for(path, self.root)
                if json_path not in loaded:
                    loaded[json_path] = Frame.load(json_path)
                self.frames.append(loaded[json_path])
            except (OSError, ValueError) as exc:
                if on_error == "raise":
                    raise
                self.frames.append(exc)

    def __len__(self) -> int:
        return len(self.files)

    def __getitem__(self, index: int) -> dict[str, Any]:
        path, frame = self.files[index], self.frames[index]
        try:
            if isinstance(frame, Exception):
                raise frame
            lf, _ = io.read_light_field(path, frame)
        except (OSError, ValueError) as exc:
            if self.on_error == "raise":
                raise
            return {"path": str(path), "error": str(exc)}
        if self.transform is not None:
            lf = self.transform(lf)
        return {"lf": lf, "frame": frame, "path": str(path)}


def collate_light_fields(items: list[dict[str, Any]]) -> dict[str, Any]:
    """Batch dataset items: ``lf`` stacked to ``(B, C, H, W)`` when all shapes agree (else a list), and
    ``frame``/``path`` as lists — frames are values, not tensors. Other keys are gathered as lists."""
    out: dict[str, Any] = {key: [item[key] for item in items] for key in items[0]}
    tensors = out.get("lf")
    if tensors and all(isinstance(t, Tensor) for t in tensors) and len({t.shape for t in tensors}) == 1:
        out["lf"] = torch.stack(tensors)
    return out


# ------------------------------------------------------------------------------------------- HCI


def read_hci_parameters(path: str | os.PathLike) -> dict[str, dict[str, Any]]:
    """``parameters.cfg`` of the HCI benchmark as ``{section: {key: value}}``, numbers as int/float."""
    parser = configparser.ConfigParser()
    path = os.fspath(path)
    if not parser.read(path):
        raise FileNotFoundError(f"{path}: no such parameters file")

    def value(text: str) -> Any:
        for kind in (int, float):
            try:
                return kind(text)
            except ValueError:
                pass
        return text

    params = {section: {k: value(v) for k, v in parser[section].items()} for section in parser.sections()}
    for section, keys in (("intrinsics", ("focal_length_mm", "image_resolution_x_px", "image_resolution_y_px",
                                          "sensor_size_mm")),
                          ("extrinsics", ("num_cams_x", "num_cams_y", "baseline_mm", "focus_distance_m"))):
        for key in keys:
            if not isinstance(params.get(section, {}).get(key), (int, float)):
                raise ValueError(f"{path}: [{section}] {key} is missing or not a number")
    return params


def hci_frame(params: dict[str, dict[str, Any]], name: str | None = None) -> Frame:
    """The frame of an HCI capture: on the focus plane, lengths in mm.

    Hogels are the pixels as the (shifted-sensor) cameras see the focus plane at distance ``F``: pitch
    ``sensor_mm·F/(focal_mm·max(W, H))``. Directions are the cameras: neighbours ``baseline`` apart see a
    point of the frame with slopes ``baseline/F`` apart, so ``tan(fov/2) = num_cams/2 · baseline/F``. All
    rays of a camera meet at its centre on the cameras' plane ``z = 0``: ``convergence = 0``, ``z = F``.
    """
    intr, extr = params["intrinsics"], params["extrinsics"]
    width, height = intr["image_resolution_x_px"], intr["image_resolution_y_px"]
    focus = extr["focus_distance_m"] * 1000.0
    pitch = intr["sensor_size_mm"] * focus / (intr["focal_length_mm"] * max(width, height))
    cams = (extr["num_cams_x"], extr["num_cams_y"])
    fov = tuple(2 * math.degrees(math.atan(n / 2 * extr["baseline_mm"] / focus)) for n in cams)
    return Frame(hogels=(width, height), directions=cams, fov_deg=fov, size=(width * pitch, height * pitch),
                 z=focus, convergence=0.0, name=name or params.get("meta", {}).get("scene"))


def _hci_conversion(params: dict[str, dict[str, Any]]) -> tuple[float, float, float]:
    """``(β, F, sensor_mm)`` of the benchmark's disparity ↔ depth conversion, ``β = baseline·focal·max(W, H)``."""
    intr, extr = params["intrinsics"], params["extrinsics"]
    beta = extr["baseline_mm"] * intr["focal_length_mm"] * max(intr["image_resolution_x_px"],
                                                               intr["image_resolution_y_px"])
    return beta, extr["focus_distance_m"] * 1000.0, intr["sensor_size_mm"]


def hci_disparity_to_depth(disparity: Tensor | np.ndarray, params: dict[str, dict[str, Any]]):
    """The benchmark's conversion: ``depth_mm = β·F / (d·F·sensor_mm + β)``, ``β = baseline·focal·max(W, H)``."""
    beta, focus, sensor = _hci_conversion(params)
    return beta * focus / (disparity * focus * sensor + beta)


def hci_depth_to_disparity(depth_mm: Tensor | np.ndarray | float, params: dict[str, dict[str, Any]]):
    """Inverse of :func:`hci_disparity_to_depth`."""
    beta, focus, sensor = _hci_conversion(params)
    return (beta * focus / depth_mm - beta) / (focus * sensor)


def read_hci(folder: str | os.PathLike, *, order: str = "direction") -> tuple[Tensor, Frame]:
    """An HCI benchmark scene: ``(lf (3, H·Ay, W·Ax), frame)`` from ``input_CamNNN.png`` and ``parameters.cfg``.

    Translating ``frame`` by Δz refocuses to depth ``F + Δz`` (mm from the cameras' plane).

    Args:
        folder: the scene's folder.
        order: ``"direction"`` (lftorch's: direction ``(ay, ax)`` is camera ``(8-row, 8-col)`` of HCI's 9×9, and
            the ground-truth disparity is lftorch's disparity of this frame) or ``"camera"`` (direction index =
            camera index, ``input_Cam000`` first, as training codes index views; the frame has ``flip_directions``
            and lftorch's disparity on it is minus HCI's). See the module docstring.
    """
    folder = Path(folder)
    frame = _in_order(hci_frame(read_hci_parameters(folder / "parameters.cfg")), order)
    return _read_camera_grid(folder, _hci_views(folder), frame, order), frame


def _in_order(frame: Frame, order: str) -> Frame:
    """The frame of a view folder read in ``order``: camera order reverses the direction index."""
    if order not in ORDERS:
        raise ValueError(f"order must be one of {ORDERS}, got {order!r}")
    return frame if order == "direction" else frame.replace(flip_directions=(True, True))


class HCIDataset(Dataset):
    """Labelled HCI scenes: every folder under ``root`` (or ``root`` itself) with ``parameters.cfg`` and
    ``input_CamNNN.png`` views, read in ``order`` (:func:`read_hci`).

    An item is ``{"lf": (3, H·9, W·9) float32, "disparity": (1, H, W) float32, "mask": (1, H, W) float32,
    "frame": Frame, "path": str}``: the centre view's ground-truth disparity (``gt_disp_lowres.pfm``) as lftorch's
    disparity on the item's frame — HCI's values in direction order, their negatives in camera order, where the
    index runs the other way — and ``mask`` 1 where it is given and finite. A scene without
    ground truth (the benchmark's test scenes) has ``disparity`` 0 and ``mask`` 0, so that any batch collates.
    Items batch with the default ``DataLoader`` collate and feed :class:`lftorch.augment.LightFieldAugmentation`
    as they are (``aug(batch["lf"], disparity=batch["disparity"], mask=batch["mask"])``).

    Args:
        root: a scene folder, or a folder of them (searched recursively, sorted).
        transform: applied to each item (a dict), e.g. a crop to keep memory down.
        order: ``"direction"`` (the default) or ``"camera"`` (views indexed as the files are, as training codes
            index them); the frame carries it (``flip_directions``), so layout functions never apply it twice.
    """

    GROUND_TRUTH = "gt_disp_lowres.pfm"

    def __init__(self, root: str | os.PathLike, transform: Callable[[dict[str, Any]], dict[str, Any]] | None = None,
                 *, order: str = "direction"):
        if order not in ORDERS:
            raise ValueError(f"order must be one of {ORDERS}, got {order!r}")
        self.order = order
        root = Path(root)
        if not root.is_dir():
            raise FileNotFoundError(f"{root}: no such folder")
        candidates = [root, *sorted(p for p in root.rglob("*") if p.is_dir())]
        self.scenes = [p for p in candidates if (p / "parameters.cfg").is_file() and (p / "input_Cam000.png").is_file()]
        if not self.scenes:
            raise FileNotFoundError(f"{root}: no HCI scene (a folder with parameters.cfg and input_Cam000.png)")
        self.transform = transform

    def __len__(self) -> int:
        return len(self.scenes)

    def __getitem__(self, index: int) -> dict[str, Any]:
        folder = self.scenes[index]
        lf, frame = read_hci(folder, order=self.order)
        shape = (1, frame.hogels[1], frame.hogels[0])
        disparity, mask = torch.zeros(shape), torch.zeros(shape)
        if (folder / self.GROUND_TRUTH).is_file():
            gt = read_pfm(folder / self.GROUND_TRUTH)
            if tuple(gt.shape) != shape[1:]:
                raise ValueError(f"{folder / self.GROUND_TRUTH}: disparity of {gt.shape[1]}×{gt.shape[0]} pixels "
                                 f"for views of {shape[2]}×{shape[1]}")
            mask = torch.isfinite(gt)[None].float()
            sign = 1.0 if frame_order(frame)[0] == "direction" else -1.0  # hogels per +1 index: the index's sense
            disparity = torch.where(mask > 0, sign * gt[None], 0.0)
        item = {"lf": lf, "disparity": disparity, "mask": mask, "frame": frame, "path": str(folder)}
        return item if self.transform is None else self.transform(item)


# ------------------------------------------------------------------------------------------- views

_HCI = re.compile(r"input_Cam(\d{3})\.png$", re.IGNORECASE)
_STANFORD = re.compile(r"out_(\d+)_(\d+)_(-?[\d.]+)_(-?[\d.]+)_?\.png$", re.IGNORECASE)
_LYTRO = re.compile(r"_(\d+)_(\d+)\.png$", re.IGNORECASE)
_PLENOPTICAM = re.compile(r"(\d+)_(\d+)\.(png|tiff?)", re.IGNORECASE)  # the whole name: 0-based row_col

# Frames of view folders whose capture does not say its geometry (Stanford, a Lytro folder without its calibration):
# lengths in pixels of the views at the frame, a 10° spread of directions, parallel rays. Override any of them with
# keyword arguments.
VIEW_DEFAULTS = {"fov_deg": 10.0, "z": 0.0}
CALIBRATION = "CalInfo.json"  # the Light Field Toolbox calibration a decoded Lytro folder carries


def _hci_views(folder: Path) -> dict[tuple[int, int], Path]:
    cams = {int(m.group(1)): p for p in folder.iterdir() if (m := _HCI.search(p.name))}
    side = math.isqrt(len(cams))
    if not cams or side * side != len(cams) or set(cams) != set(range(side * side)):
        raise ValueError(f"{folder}: HCI views input_Cam000.png … must form a square grid, found {len(cams)}")
    return {divmod(k, side): p for k, p in cams.items()}


def _grid_of(folder: Path) -> tuple[str, dict[tuple[int, int], Path]]:
    """Which layout the folder has, and its views by (row, col) from 0."""
    names = sorted(p for p in folder.iterdir() if p.is_file())
    if any(_HCI.search(p.name) for p in names):
        return "hci", _hci_views(folder)
    stanford = {(int(m.group(1)), int(m.group(2))): p for p in names if (m := _STANFORD.search(p.name))}
    if stanford:
        return "stanford", stanford
    plenopticam = {(int(m.group(1)), int(m.group(2))): p for p in names if (m := _PLENOPTICAM.fullmatch(p.name))}
    if plenopticam:
        return "plenopticam", plenopticam
    lytro = {(int(m.group(1)) - 1, int(m.group(2)) - 1): p for p in names if (m := _LYTRO.search(p.name))}
    if lytro:
        return "lytro", lytro
    raise ValueError(f"{folder}: no views found (expected input_CamNNN.png, out_YY_XX_<y>_<x>.png, RR_CC.png or "
                     f"*_RR_CC.png)")


def _read_camera_grid(folder: Path, views: dict[tuple[int, int], Path], frame: Frame, order: str) -> Tensor:
    if frame_order(frame) != (order, order):  # the frame carries the order; the two must say the same
        raise ValueError(f"{folder}: the frame's direction order {frame_order(frame)} is not the {order!r} order asked")
    rows = sorted({r for r, _ in views})
    cols = sorted({c for _, c in views})
    if len(views) != len(rows) * len(cols):
        raise ValueError(f"{folder}: views do not fill a {len(rows)}×{len(cols)} grid ({len(views)} found)")
    images = {}
    for key, path in views.items():
        images[key] = io.read_image(path)
    shapes = {img.shape for img in images.values()}
    if len(shapes) != 1:
        raise ValueError(f"{folder}: views differ in shape: {sorted(shapes)}")
    channels, height, width = shapes.pop()
    if (width, height) != frame.hogels or (len(cols), len(rows)) != frame.directions:
        raise ValueError(f"{folder}: {len(rows)}×{len(cols)} views of {width}×{height} pixels do not fit the "
                         f"{frame.describe()}")
    grid = torch.stack([torch.stack([images[(r, c)] for c in cols], dim=1) for r in rows], dim=1)  # camera order
    # laid out in the frame's order (its flip_directions): reversed where it runs against the cameras'
    return to_integral(grid, order="camera", frame=frame)


def read_views(folder: str | os.PathLike, *, order: str = "direction", **frame_overrides: Any) -> tuple[Tensor, Frame]:
    """A folder of views as ``(lf (C, H·Ay, W·Ax), frame)``: hogels = pixels, directions = views.

    Recognises HCI (``input_CamNNN.png``; the frame from ``parameters.cfg`` when present, see :func:`read_hci`),
    Stanford gantry (``out_YY_XX_<y>_<x>[_].png``), plenopticam (``RR_CC.png`` or ``.tiff``, 0-based row and
    column, e.g. ``00_00.png``) and decoded Lytro (``*_RR_CC.png``, 1-based row and column). Where the capture
    does not give its geometry the frame has :data:`VIEW_DEFAULTS` and size = the views' pixel counts;
    ``frame_overrides`` (``fov_deg=…``, ``size=…``, ``z=…``, ``convergence=…``) replace any parameter.

    ``order``: ``"direction"`` (default; direction ``(ay, ax)`` is camera ``(Ay-1-row, Ax-1-col)``) or
    ``"camera"`` (direction index = the files' row and column; the frame has ``flip_directions``), see the
    module docstring.
    """
    folder = Path(folder)
    if not folder.is_dir():
        raise FileNotFoundError(f"{folder}: no such folder")
    kind, views = _grid_of(folder)
    rows = len({r for r, _ in views})
    cols = len({c for _, c in views})
    _, height, width = _image_shape(next(iter(views.values())))
    if kind == "hci" and (folder / "parameters.cfg").is_file():
        frame = _in_order(hci_frame(read_hci_parameters(folder / "parameters.cfg")), order)
    elif kind == "lytro" and (folder / CALIBRATION).is_file():
        frame = lytro_frame(folder / CALIBRATION, hogels=(width, height), directions=(cols, rows), order=order,
                            name=folder.name)
    else:
        frame = _in_order(Frame(hogels=(width, height), directions=(cols, rows), size=(float(width), float(height)),
                                name=folder.name, **VIEW_DEFAULTS), order)
    if frame_overrides:
        frame = frame.replace(**frame_overrides)
    return _read_camera_grid(folder, views, frame, order), frame


def lytro_frame(calibration: str | os.PathLike, hogels: Sequence[int], directions: Sequence[int], *,
                order: str = "direction", calibrated_hogels: Sequence[int] | None = None,
                name: str | None = None) -> Frame:
    """The frame of decoded Lytro views ``*_RR_CC.png`` from the Light Field Toolbox calibration beside them.

    The calibration's ``EstCamIntrinsicsH`` maps 1-based ``[i, j, k, l, 1]`` (pixel under a lenslet, lenslet) to
    rays (metres, :mod:`lftorch.lftoolbox`). View ``RR_CC`` is pixel ``j = RR, i = CC`` under every lenslet, and its
    pixels are the lenslets of the decode the calibration was made for, resized to ``hogels`` pixels over the same
    extent (pixel edges aligned, as image resizers do): ``calibrated_hogels`` lenslets, by default those of its
    ``LensletGridModel`` made square as the toolbox's decoder does (``round(UMax·HSpacing/VSpacing)`` × ``VMax``
    for a horizontal hex grid). A folder of views decoded otherwise needs its own frame (``read_views(...,
    fov_deg=…, size=…)`` or a frame file).

    Args:
        calibration: the ``CalInfo.json``.
        hogels, directions: the views' pixel counts ``(W, H)`` and the view grid ``(columns, rows)``.
        order: ``"direction"`` or ``"camera"``, as :func:`read_views`.
        calibrated_hogels: the lenslet counts ``(Nk, Nl)`` of the calibrated decode (default: from the grid model).

    Raises:
        FrameError: the calibration is not an LFToolbox one, not separable, or without a grid model; naming the file.
    """
    from .frame import FrameError, read_json
    from .lftoolbox import frame_from_lftoolbox, read_calinfo

    if order not in ORDERS:
        raise ValueError(f"order must be one of {ORDERS}, got {order!r}")
    path = os.fspath(calibration)
    h = read_calinfo(path).copy()
    if calibrated_hogels is None:
        grid = read_json(path, "calibration file").get("LensletGridModel")
        try:
            calibrated_hogels = (round(grid["UMax"] * grid["HSpacing"] / grid["VSpacing"]), round(grid["VMax"]))
        except (TypeError, KeyError, ZeroDivisionError):
            raise FrameError(f"{path}: no LensletGridModel with UMax, VMax, HSpacing and VSpacing; pass "
                             f"calibrated_hogels=(Nk, Nl), the lenslet counts the calibration was made for") from None
    for col, (n_view, n_cal) in zip((2, 3), zip(hogels, calibrated_hogels)):
        scale = n_cal / n_view  # calibrated lenslet k = scale·(k' − ½) + ½, 1-based, for view pixel k'
        h[:4, 4] += h[:4, col] * (0.5 - 0.5 * scale)
        h[:4, col] *= scale
    if order == "direction":  # direction index runs against the view index: i = A + 1 − i'
        for col, count in zip((0, 1), directions):
            h[:4, 4] += h[:4, col] * (count + 1)
            h[:4, col] *= -1
    return frame_from_lftoolbox(h, hogels=hogels, directions=directions, name=name)


def _image_shape(path: Path) -> tuple[int, int, int]:
    import OpenImageIO as oiio

    image = oiio.ImageInput.open(str(path))
    if image is None:
        raise OSError(f"{path}: cannot open image: {oiio.geterror()}")
    spec = image.spec()
    image.close()
    return spec.nchannels, spec.height, spec.width


# BasicLFSR's .h5 patch files: their own module (lftorch.basiclfsr), found here beside the other datasets
from .basiclfsr import BasicLFSRPatches  # noqa: E402

__all__ += ["BasicLFSRPatches"]
