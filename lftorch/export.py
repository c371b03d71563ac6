"""ONNX export of :class:`~lftorch.FrameTranslation`, with the checks a deployment needs.

The graph takes ``lf`` (float32 ``(B, C, H, W)``, dynamic batch) and ``dz`` (float32 ``(B,)``) and
returns ``out`` (and ``mask``). The sampling grid is built inside the graph from ``dz`` in float64, as
in torch, so Δz stays a runtime input. ``GridSample`` exists from opset 16; its modes are spelled
``bilinear``/``bicubic`` up to opset 19 and ``linear``/``cubic`` from 20 — torch's exporter writes the
spelling of the opset it targets, and :func:`inspect_graph` checks it. The frames travel in the model's
metadata (``lftorch.src`` / ``lftorch.dst``, JSON), so a runtime without torch knows the geometry.
"""

from __future__ import annotations

import json
import os
import warnings
from dataclasses import dataclass

import numpy as np
import torch

from .frame import Frame
from .translate import FrameTranslation

__all__ = ["export_onnx", "inspect_graph", "check_against_torch", "parity_tolerance", "GraphReport", "MIN_OPSET",
           "DEFAULT_OPSET"]

MIN_OPSET = 16  # the first opset with GridSample
DEFAULT_OPSET = 20
MAX_CONSTANT_BYTES = 1 << 20  # a grid or a light field baked into the graph would be far larger
_MODE_SPELLING = {  # torch mode -> ONNX GridSample mode, (opset < 20, opset >= 20)
    "nearest": ("nearest", "nearest"), "bilinear": ("bilinear", "linear"), "bicubic": ("bicubic", "cubic")}


@dataclass
class GraphReport:
    """What an exported graph contains."""

    opset: int
    op_types: list[str]
    grid_sample_modes: list[str]
    largest_constant_bytes: int


def export_onnx(src: Frame, dst: Frame, path: str | os.PathLike, *, mode: str = "bilinear",
                opset: int = DEFAULT_OPSET, mask: bool = False, channels: int = 3) -> GraphReport:
    """Export ``FrameTranslation(src, dst, mode)`` to ``path`` and check its graph (:func:`inspect_graph`).

    Raises:
        ValueError: the opset has no GridSample, or the graph breaks one of the checks.
    """
    if opset < MIN_OPSET:
        raise ValueError(f"opset {opset} has no GridSample; use opset >= {MIN_OPSET}")
    from .io import atomic_path

    module = FrameTranslation(src, dst, mode=mode, return_mask=mask).eval()
    lf = torch.rand(2, channels, *src.image_shape)
    dz = torch.full((2,), dst.z - src.z, dtype=torch.float32)
    outputs = ["out", "mask"] if mask else ["out"]
    with atomic_path(path) as tmp, warnings.catch_warnings():
        # The tracer warns about Python-side shape checks; they hold for every batch size.
        warnings.simplefilter("ignore", torch.jit.TracerWarning)
        warnings.simplefilter("ignore", DeprecationWarning)
        torch.onnx.export(module, (lf, dz), tmp, input_names=["lf", "dz"], output_names=outputs,
                          dynamic_axes={name: {0: "batch"} for name in ["lf", "dz", *outputs]},
                          opset_version=opset, dynamo=False)
        _add_metadata(tmp, src, dst, mode)
        report = inspect_graph(tmp, mode)
    return report


def _add_metadata(path: str, src: Frame, dst: Frame, mode: str) -> None:
    import onnx

    model = onnx.load(path)
    for key, value in (("lftorch.src", json.dumps(src.to_dict())), ("lftorch.dst", json.dumps(dst.to_dict())),
                       ("lftorch.mode", mode)):
        entry = model.metadata_props.add()
        entry.key, entry.value = key, value
    onnx.save(model, path)


def inspect_graph(path: str | os.PathLike, mode: str) -> GraphReport:
    """Check an exported model and say what it contains.

    Checks: ``onnx.checker`` (full, so every op is one of the declared opset), the GridSample mode spelled
    as its opset requires for ``mode``, and no constant over :data:`MAX_CONSTANT_BYTES`.
    """
    import onnx
    from onnx import numpy_helper

    model = onnx.load(os.fspath(path))
    onnx.checker.check_model(model, full_check=True)
    opset = next(o.version for o in model.opset_import if o.domain in ("", "ai.onnx"))
    nodes = list(model.graph.node)
    modes = [onnx.helper.get_attribute_value(a).decode() for n in nodes if n.op_type == "GridSample"
             for a in n.attribute if a.name == "mode"]
    expected = _MODE_SPELLING[mode][opset >= 20]
    if not modes or any(m != expected for m in modes):
        raise ValueError(f"{path}: GridSample modes {modes}, expected {expected!r} for mode {mode!r} at opset {opset}")
    tensors = list(model.graph.initializer) + [
        a.t for n in nodes if n.op_type == "Constant" for a in n.attribute if a.name == "value"]
    largest = max((numpy_helper.to_array(t).nbytes for t in tensors), default=0)
    if largest > MAX_CONSTANT_BYTES:
        raise ValueError(f"{path}: a constant of {largest} bytes is baked into the graph")
    return GraphReport(opset, sorted({n.op_type for n in nodes}), modes, largest)


def parity_tolerance(src: Frame) -> float:
    """How far onnxruntime may differ from torch on input in ``[0, 1]``: 1e-5, or more for wide frames.

    Both sample a float32 grid, whose normalised coordinates carry ~``n·ε₃₂`` of index rounding for an axis of
    ``n`` samples; torch crops the source to a window and the graph does not crop columns, so the two round
    differently, by up to ``4·ε₃₂·max(N, A)`` index units — a value difference of as much on random data.
    Small frames (the tests') stay at 1e-5.
    """
    widest = max(*src.hogels, *src.directions)
    return max(1e-5, 4 * float(torch.finfo(torch.float32).eps) * widest)


def check_against_torch(path: str | os.PathLike, src: Frame, dst: Frame, *, mode: str = "bilinear",
                        batch: int = 3, channels: int = 3, tolerance: float | None = None, threads: int | None = None,
                        seed: int = 0) -> float:
    """Run the model in onnxruntime on random input against torch; return the max |ORT − torch|.

    ``batch`` should differ from the exported batch (2) and every sample gets its own Δz. ``tolerance``
    defaults to :func:`parity_tolerance`.

    Raises:
        AssertionError: the difference exceeds ``tolerance``.
    """
    import onnxruntime as ort

    gen = torch.Generator().manual_seed(seed)
    lf = torch.rand(batch, channels, *src.image_shape, generator=gen)
    dz = (dst.z - src.z) + 0.5 * (torch.rand(batch, generator=gen) - 0.5)
    options = ort.SessionOptions()
    if threads:
        options.intra_op_num_threads = threads
    session = ort.InferenceSession(os.fspath(path), options, providers=["CPUExecutionProvider"])
    got = session.run(None, {"lf": lf.numpy(), "dz": dz.numpy()})
    want = FrameTranslation(src, dst, mode=mode, return_mask=len(got) == 2)(lf, dz=dz)
    want = want if isinstance(want, tuple) else (want,)
    diff = max(float(np.abs(g - w.numpy()).max()) for g, w in zip(got, want))
    tolerance = parity_tolerance(src) if tolerance is None else tolerance
    if not diff <= tolerance:
        raise AssertionError(f"{path}: onnxruntime and torch differ by {diff:.3g} > {tolerance:g}")
    return diff
