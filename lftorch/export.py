"""ONNX export of frame translation, with the checks a deployment needs, in every runtime that is installed.

The graph takes ``lf`` (float32 or float16 ``(B, C, H, W)``, dynamic batch) and ``dz`` (float32 ``(B,)``, one per
sample: another count is an error) and returns ``out`` (and ``mask``), every dim but the batch declared. It is the
export-only formulation of :mod:`lftorch.export_graph` (positions from ``dz`` inside the graph, an exact integer
plus a small float64 part, so Δz stays a runtime input; per axis a ``Gather`` of the taps' lines by int64 index,
weighted, or two ``GridSample`` passes: see :data:`DEFAULT_FORMULATION`), with every shape but the batch fixed
at export, so that engines that need shapes at load time (tract) run it.
``GridSample`` exists from opset 16; its modes are spelled ``bilinear``/``bicubic`` up to opset 19 and
``linear``/``cubic`` from 20 — torch's exporter writes the spelling of the opset it targets, and
:func:`inspect_graph` checks it. The frames travel in the model's metadata (``lftorch.src`` / ``lftorch.dst``,
JSON; ``lftorch.mode``, ``lftorch.formulation``, ``lftorch.precision``, ``lftorch.dz_range`` where it has one),
so a runtime without torch knows the geometry; the model's ``doc_string`` says the same in words.

Runtimes (:data:`RUNTIMES`): onnxruntime; ``reference``, the ONNX specification's own evaluator
(``onnx.reference.ReferenceEvaluator``: seconds on the gather graphs, its per-pixel GridSample half an hour
and more on the demo frames); OpenVINO (``pip install lftorch[openvino]``) through :func:`compile_openvino`,
which asks for float32 inference (its CPU default on CPUs with bf16 is bf16) and checks each call's inputs
(:func:`check_feed`); tract (PyPI ``tract``, one thread). JavaScript (onnxruntime-node, onnxruntime-web):
``examples/onnx_inference.mjs``.
"""

from __future__ import annotations

import functools
import importlib.util
import json
import os
import time
import warnings
from dataclasses import dataclass
from typing import Callable

import numpy as np
import torch

from .export_graph import FORMULATIONS, TranslationGraph
from .frame import Frame
from .kernels.taps import TAPS_PER_AXIS
from .translation import MODES, FrameTranslation

__all__ = ["export_onnx", "inspect_graph", "check_against_torch", "parity_tolerance", "compile_openvino",
           "runtime_session", "available_runtimes", "time_side_by_side", "GraphReport", "RUNTIMES", "OPENVINO_CONFIG",
           "MIN_OPSET", "DEFAULT_OPSET", "DEFAULT_FORMULATION", "GATHER_TEMPORARY_BYTES", "default_formulation",
           "PRECISIONS", "GRAPH_VERSION", "check_feed", "FLOAT16_TOLERANCE", "BILINEAR_WITH_DZ_RANGE"]

MIN_OPSET = 16  # the first opset with GridSample
DEFAULT_OPSET = 20
MAX_CONSTANT_BYTES = 1 << 20  # a grid or a light field baked into the graph would be far larger
RUNTIMES = ("onnxruntime", "reference", "openvino", "tract")
PRECISIONS = ("float32", "float16")
FLOAT16_TOLERANCE = 2e-3  # a float16 graph against torch's float32 on [0, 1] images
# The model_version of the graphs export_onnx writes: 2 since every shape but the batch is fixed at export and dz
# is tied to the batch (1: a row window computed from each call's dz).
GRAPH_VERSION = 2
_RUNTIME_MODULES = {"onnxruntime": "onnxruntime", "reference": "onnx", "openvino": "openvino", "tract": "tract"}
_MODE_SPELLING = {  # torch mode -> ONNX GridSample mode, (opset < 20, opset >= 20)
    "nearest": ("nearest", "nearest"), "bilinear": ("bilinear", "linear"), "bicubic": ("bicubic", "cubic")}
# How each mode samples by default (export_onnx's formulation=; lftorch.export_graph describes both), where the
# gather's temporary fits GATHER_TEMPORARY_BYTES (default_formulation). Measured
# side by side (export/measure_runtimes.py, demo frames / training batch, 1 thread): bicubic gathers (20× closer
# to torch than GridSample's ~1e-5; 1.3× / 0.7× GridSample's onnxruntime time, 4.2× / 2.2× in OpenVINO, whose
# bicubic GridSample is fast; seconds instead of over an hour in the ONNX reference evaluator); nearest always
# gathers (exact copies); bilinear gathers too (2e-7), unless export_onnx is given a dz_range
# (BILINEAR_WITH_DZ_RANGE): a GridSample over every source row, the only static form without a range, is
# 1.3e-5 off in OpenVINO on the demo frames and no faster than gathering.
DEFAULT_FORMULATION = {"nearest": "gather", "bilinear": "gather", "bicubic": "gather"}
# Bilinear with a dz_range: GridSample over the rows that range needs (6e-6 on the demo frames), the fastest
# formulation measured in onnxruntime (about 2× less than gathering there).
BILINEAR_WITH_DZ_RANGE = "grid_sample"
# The most a gather graph's row pass may hold per sample, all taps before their sum: bicubic on the demo frames
# needs 0.43 GB, at Table 5.1's full size 6.9 GB (where the default falls back to GridSample).
GATHER_TEMPORARY_BYTES = 1 << 30
# What OpenVINO needs to compute the graph as written: float32 inference (its CPU plugin otherwise runs MatMul,
# among other ops, in bf16 where the CPU has it; lftorch's graphs have no MatMul, inspect_graph checks, and agree
# under the defaults too) and the accuracy execution mode (no low-precision transformations of its own choosing).
OPENVINO_CONFIG = {"INFERENCE_PRECISION_HINT": "f32", "EXECUTION_MODE_HINT": "ACCURACY"}


@dataclass
class GraphReport:
    """What an exported graph contains."""

    opset: int
    op_types: list[str]
    grid_sample_modes: list[str]
    largest_constant_bytes: int


def export_onnx(src: Frame, dst: Frame, path: str | os.PathLike, *, mode: str = "bilinear",
                opset: int = DEFAULT_OPSET, mask: bool = False, channels: int = 3,
                formulation: str | None = None, precision: str = "float32",
                dz_range: tuple[float, float] | None = None) -> GraphReport:
    """Export the translation ``src -> dst`` (Δz a runtime input, ``dst.z - src.z`` the traced one) to
    ``path`` and check its graph (:func:`inspect_graph`); nothing is left at ``path`` if a check fails.

    Every shape in the graph is known at load time but the batch (engines such as tract need that), and ``dz``
    is reshaped to ``lf``'s batch first, so a ``dz`` of another count is an error in every runtime.

    Args:
        mode: ``"nearest"``, ``"bilinear"`` or ``"bicubic"``.
        opset: ONNX opset, at least :data:`MIN_OPSET`.
        mask: also output the validity mask.
        channels: channels of ``lf``, >= 1 (the graph keeps them fixed).
        formulation: how bilinear/bicubic sample, ``"grid_sample"`` or ``"gather"``
            (:data:`~lftorch.export_graph.FORMULATIONS`); default :func:`default_formulation`.
        precision: ``"float32"``, or ``"float16"``: ``lf``, ``out`` and ``mask`` float16, the taps gathered and
            weighted in float16 (the ``gather`` formulation; positions still float64); ``dz`` stays float32.
        dz_range: ``(lo, hi)``, the Δz the graph will be given: the ``grid_sample`` formulation then reads only the
            source rows that range needs (:func:`~lftorch.export_graph.row_window`, 2-3× less work on the demo
            frames); a sample whose Δz is outside it comes out NaN, and the range is in the model's metadata
            (``lftorch.dz_range``) for a caller to check first. None: every row, any Δz.

    Raises:
        ValueError: an unknown mode, formulation or precision, an opset without GridSample, a bad ``dz_range``,
            float16 with ``formulation="grid_sample"``, or a graph that breaks a check.
    """
    if opset < MIN_OPSET:
        raise ValueError(f"opset {opset} has no GridSample; use opset >= {MIN_OPSET}")
    if mode not in MODES:
        raise ValueError(f"mode must be one of {MODES}, got {mode!r}")
    if precision not in PRECISIONS:
        raise ValueError(f"precision must be one of {PRECISIONS}, got {precision!r}")
    if isinstance(channels, bool) or not isinstance(channels, int) or channels < 1:
        raise ValueError(f"channels must be an integer >= 1, got {channels!r}")
    from .io import atomic_path

    if precision == "float16" and formulation == "grid_sample":
        raise ValueError("precision='float16' needs formulation='gather': GridSample's float16 grid would move "
                         "positions by up to a sample (torch traces its grid in the input's dtype)")
    formulation = "gather" if precision == "float16" else formulation or default_formulation(src, dst, mode, channels,
                                                                                       dz_range)
    if formulation not in FORMULATIONS:
        raise ValueError(f"formulation must be one of {FORMULATIONS}, got {formulation!r}")
    formulation = "gather" if mode == "nearest" else formulation
    if precision == "float16" and _gather_temporary_bytes(src, dst, mode, channels, 2) > GATHER_TEMPORARY_BYTES:
        raise ValueError(f"precision='float16' gathers, and {mode}'s row pass would hold "
                         f"{_gather_temporary_bytes(src, dst, mode, channels, 2) / 2**30:.1f} GiB per sample (more "
                         f"than GATHER_TEMPORARY_BYTES, {GATHER_TEMPORARY_BYTES / 2**30:g} GiB): export float32")
    module = TranslationGraph(src, dst, mode=mode, return_mask=mask, formulation=formulation, dz_range=dz_range)
    dtype = torch.float16 if precision == "float16" else torch.float32
    lf = torch.rand(2, channels, *src.image_shape).to(dtype)
    dz = torch.full((2,), dst.z - src.z, dtype=torch.float32)
    outputs = ["out", "mask"] if mask else ["out"]
    with atomic_path(path) as tmp, warnings.catch_warnings():
        # The tracer warns about Python-side shape arithmetic; it holds for every batch size.
        warnings.simplefilter("ignore", torch.jit.TracerWarning)
        warnings.simplefilter("ignore", DeprecationWarning)
        torch.onnx.export(module, (lf, dz), tmp, input_names=["lf", "dz"], output_names=outputs,

                          dynamic_axes={name: {0: "batch"} for name in ["lf", "dz", *outputs]},
                          opset_version=opset, dynamo=False)
        entries = {"lftorch.src": json.dumps(src.to_dict()), "lftorch.dst": json.dumps(dst.to_dict()),
                   "lftorch.mode": mode, "lftorch.formulation": formulation, "lftorch.precision": precision}
        if module.dz_range is not None:
            entries["lftorch.dz_range"] = json.dumps(list(module.dz_range))
        _finish_model(tmp, module, channels, entries)
        report = inspect_graph(tmp, mode)
    return report


def default_formulation(src: Frame, dst: Frame, mode: str, channels: int = 3,
                        dz_range: tuple[float, float] | None = None) -> str:
    """:data:`DEFAULT_FORMULATION` of ``mode`` (:data:`BILINEAR_WITH_DZ_RANGE` for bilinear with a ``dz_range``),
    except ``"grid_sample"`` where a weighted gather's row pass would hold more than :data:`GATHER_TEMPORARY_BYTES`
    per sample (float32 ``C × rows out × taps × columns in``)."""
    formulation = BILINEAR_WITH_DZ_RANGE if mode == "bilinear" and dz_range is not None else DEFAULT_FORMULATION[mode]
    if formulation == "gather" and _gather_temporary_bytes(src, dst, mode, channels, 4) > GATHER_TEMPORARY_BYTES:
        return "grid_sample"
    return formulation


def _gather_temporary_bytes(src: Frame, dst: Frame, mode: str, channels: int, item: int) -> int:
    """Bytes of a gather graph's row pass per sample, all taps before their sum (nearest's one tap: none extra)."""
    taps = TAPS_PER_AXIS[mode] ** 2
    return 0 if taps == 1 else item * channels * dst.image_shape[0] * taps * src.image_shape[1]


def _finish_model(path: str, module: TranslationGraph, channels: int, metadata: dict[str, str]) -> None:
    """Make the traced model at ``path`` readable: ``metadata``, a ``doc_string`` naming the frames, mode and inputs,
    the producer and :data:`GRAPH_VERSION`, every output's dims declared (batch × channels × H' × W'), and the
    tracer's ``Constant`` nodes (plain data: shapes, scalars, the positions' constants) moved into initializers."""
    import onnx
    from onnx import numpy_helper

    from . import __version__

    model = onnx.load(path)
    for key, value in metadata.items():
        entry = model.metadata_props.add()
        entry.key, entry.value = key, value
    src, dst, graph = module.src, module.dst, model.graph
    graph.name = f"lftorch_translation_{module.mode}"
    window = "" if module.window is None else (
        f"; reads source rows of hogels {module.window[0]} and directions {module.window[1]} only, for Δz in "
        f"{list(module.dz_range)}: a sample with a Δz outside that comes out NaN")
    model.doc_string = graph.doc_string = (
        f"lftorch frame translation, {module.mode} ({module.formulation}, {metadata['lftorch.precision']}): "
        f"{src.name or 'src'} {src.hogels[0]}x{src.hogels[1]} hogels of {src.directions[0]}x{src.directions[1]} "
        f"directions -> {dst.name or 'dst'} {dst.hogels[0]}x{dst.hogels[1]} of "
        f"{dst.directions[0]}x{dst.directions[1]}. Inputs: lf (batch, {channels}, {src.image_shape[0]}, "
        f"{src.image_shape[1]}) integral images, dz (batch,) float32 Δz per sample (traced at {dst.z - src.z:g}); "
        f"output out (batch, {channels}, {dst.image_shape[0]}, {dst.image_shape[1]})"
        f"{', mask (batch, 1, H, W): 1 where the ray had data' if module.return_mask else ''}{window}. "
        f"The frames are in metadata_props lftorch.src / lftorch.dst (JSON).")
    model.producer_name, model.producer_version, model.model_version = "lftorch", __version__, GRAPH_VERSION
    for output, planes in zip(graph.output, (channels, 1)):  # out, mask
        dims = output.type.tensor_type.shape.dim
        for dim, value in zip(dims[1:], (planes, *dst.image_shape)):
            dim.ClearField("dim_param")
            dim.dim_value = value
    constants = [n for n in graph.node if n.op_type == "Constant" and n.attribute[0].name == "value"]
    for node in constants:
        graph.initializer.append(numpy_helper.from_array(numpy_helper.to_array(node.attribute[0].t), node.output[0]))
        graph.node.remove(node)
    onnx.save(model, path)


def _metadata(model) -> dict[str, str]:
    return {p.key: p.value for p in model.metadata_props}


def inspect_graph(path: str | os.PathLike, mode: str | None = None) -> GraphReport:
    """Check an exported model and say what it contains.

    Checks: ``onnx.checker`` (full, so every op is one of the declared opset); the model's mode is ``mode``
    (if given); no ``MatMul`` (OpenVINO's CPU plugin runs it in bf16 by default, whatever the model says);
    positions never computed in float32: every GridSample's grid cast to float32 from float64
    as the last step, its mode spelled as its opset requires (two of them; none for nearest, whose indices
    are cast to int64 from float64); no constant over :data:`MAX_CONSTANT_BYTES`.

    Raises:
        ValueError: naming ``path`` and the check that failed.
    """
    import onnx
    from onnx import numpy_helper

    model = onnx.load(os.fspath(path))
    onnx.checker.check_model(model, full_check=True)
    meta = _metadata(model)
    model_mode = meta.get("lftorch.mode")
    if mode is not None and model_mode != mode:
        raise ValueError(f"{path}: the model's mode is {model_mode!r}, expected {mode!r}")
    opset = next(o.version for o in model.opset_import if o.domain in ("", "ai.onnx"))
    nodes = list(model.graph.node)
    grid_nodes = [n for n in nodes if n.op_type == "GridSample"]
    modes = [onnx.helper.get_attribute_value(a).decode() for n in grid_nodes for a in n.attribute if a.name == "mode"]
    if model_mode not in MODES:
        raise ValueError(f"{path}: no lftorch.mode in the model's metadata (got {model_mode!r}): not an lftorch model")
    gathers = meta.get("lftorch.formulation", "gather" if model_mode == "nearest" else "grid_sample") == "gather"
    expected = [] if gathers else [_MODE_SPELLING[model_mode][opset >= 20]] * 2
    if modes != expected:
        raise ValueError(f"{path}: GridSample modes {modes}, expected {expected} for mode {model_mode!r} "
                         f"at opset {opset}")
    if any(n.op_type == "MatMul" for n in nodes):  # OpenVINO's CPU defaults run MatMul in bf16, 0.05-1 off
        raise ValueError(f"{path}: the graph has a MatMul, which a runtime may compute in reduced precision")
    _check_positions_float64(path, model, grid_nodes)
    tensors = list(model.graph.initializer) + [
        a.t for n in nodes if n.op_type == "Constant" for a in n.attribute if a.name == "value"]
    largest = max((numpy_helper.to_array(t).nbytes for t in tensors), default=0)
    if largest > MAX_CONSTANT_BYTES:
        raise ValueError(f"{path}: a constant of {largest} bytes is baked into the graph")
    return GraphReport(opset, sorted({n.op_type for n in nodes}), modes, largest)


def _check_positions_float64(path, model, grid_nodes) -> None:
    """Every GridSample grid is a float64 grid cast to float32; every float cast to int64 is float64."""
    import onnx

    inferred = onnx.shape_inference.infer_shapes(model)
    types = {v.name: v.type.tensor_type.elem_type
             for v in [*inferred.graph.value_info, *inferred.graph.input, *inferred.graph.output]}
    producer = {out: n for n in model.graph.node for out in n.output}
    cast_to = lambda node: [onnx.helper.get_attribute_value(a) for a in node.attribute if a.name == "to"]  # noqa: E731
    for node in grid_nodes:
        cast = producer.get(node.input[1])
        if not (cast is not None and cast.op_type == "Cast" and cast_to(cast) == [onnx.TensorProto.FLOAT]
                and types.get(cast.input[0]) == onnx.TensorProto.DOUBLE):
            raise ValueError(f"{path}: GridSample {node.name}'s grid is not a float64 grid cast to float32")
    floats = (onnx.TensorProto.FLOAT, onnx.TensorProto.FLOAT16, onnx.TensorProto.BFLOAT16)
    for node in model.graph.node:
        if node.op_type == "Cast" and cast_to(node) == [onnx.TensorProto.INT64] and types.get(node.input[0]) in floats:
            raise ValueError(f"{path}: {node.name} casts a {onnx.TensorProto.DataType.Name(types[node.input[0]])} "
                             f"position to an index")


def parity_tolerance(src: Frame, precision: str = "float32") -> float:
    """How far an exported graph may differ from torch on input in ``[0, 1]``: 1e-5, or more for wide frames;
    :data:`FLOAT16_TOLERANCE` for a float16 graph (its input, taps and output rounded to 11 significant bits).

    Both sample a float32 grid, whose normalised coordinates carry ~``n·ε₃₂`` of index rounding for an axis of
    ``n`` samples; torch normalises over the window it reads and the graph over other bounds, so the two round
    differently, by up to ``4·ε₃₂·max(N, A)`` index units — a value difference of as much on random data.
    Small frames (the tests') stay at 1e-5.
    """
    if precision == "float16":
        return FLOAT16_TOLERANCE
    widest = max(*src.hogels, *src.directions)
    return max(1e-5, 4 * float(torch.finfo(torch.float32).eps) * widest)


def available_runtimes() -> list[str]:
    """The :data:`RUNTIMES` whose Python package is installed."""
    return [r for r in RUNTIMES if importlib.util.find_spec(_RUNTIME_MODULES[r]) is not None]


def check_feed(path: str | os.PathLike, input_shapes: dict[str, tuple], feed: dict[str, np.ndarray]) -> None:
    """Check ``feed`` against the model's inputs before a runtime sees it: every input given, of its declared
    dims (``input_shapes``: name -> dims, a str for a symbolic one), and ``dz``'s count ``lf``'s batch.

    The graph checks the batch itself (:func:`~lftorch.export_graph.TranslationGraph`'s ``dz_per_sample``) in
    every runtime but one case: OpenVINO 2026.5 with ``INFERENCE_NUM_THREADS=1`` runs on past a failed shape
    check and returns the previous call's output or an empty tensor, so :func:`compile_openvino` checks here.

    Raises:
        ValueError: naming ``path``, the input and the shapes.
    """
    missing = sorted(set(input_shapes) - set(feed))
    if missing:
        raise ValueError(f"{path}: missing input(s) {missing}; the model takes {sorted(input_shapes)}")
    for name, dims in input_shapes.items():
        shape = np.shape(feed[name])
        if len(shape) != len(dims) or any(isinstance(d, int) and d != n for d, n in zip(dims, shape)):
            raise ValueError(f"{path}: input {name!r} has shape {shape}, the model takes {tuple(dims)}")
    if "dz" in input_shapes and np.shape(feed["dz"])[0] != np.shape(feed["lf"])[0]:
        raise ValueError(f"{path}: dz has {np.shape(feed['dz'])[0]} values for a batch of {np.shape(feed['lf'])[0]} "
                         f"light fields (one Δz per sample)")


class _CheckedOpenVino:
    """An ``openvino.CompiledModel`` whose call checks the feed first (:func:`check_feed`); everything else is the
    compiled model's (``outputs``, ``create_infer_request``, …; an infer request is not checked)."""

    def __init__(self, path: str, compiled):
        import onnx

        self._path, self._compiled = path, compiled
        # from the ONNX file: OpenVINO renames an input after an op it folds into it (dz after its Cast)
        self._shapes = {i.name: tuple(d.dim_param or d.dim_value for d in i.type.tensor_type.shape.dim)
                        for i in onnx.load(path, load_external_data=False).graph.input}

    def __call__(self, feed: dict[str, np.ndarray], *args, **kwargs):
        check_feed(self._path, self._shapes, feed)
        return self._compiled(feed, *args, **kwargs)

    def __getattr__(self, name):
        return getattr(self._compiled, name)


def compile_openvino(path: str | os.PathLike, device: str = "CPU", **config):
    """Compile an exported model with OpenVINO as the operator needs it: an ``openvino.CompiledModel`` whose call
    checks its feed first (:func:`check_feed`).

    Applies :data:`OPENVINO_CONFIG` (float32 inference precision, the accuracy execution mode) under
    ``config``, which may override or add any OpenVINO property (``INFERENCE_NUM_THREADS=2``, …). Run it as
    ``compiled({"lf": lf, "dz": dz})["out"]`` with numpy arrays (the README has a complete example).
    """
    core = _openvino_core()
    path = os.fspath(path)
    return _CheckedOpenVino(path, core.compile_model(core.read_model(path), device, {**OPENVINO_CONFIG, **config}))


@functools.lru_cache(maxsize=None)
def _openvino_core():
    """The one ``openvino.Core`` of this process, kept until exit.

    Not one Core per compile: each Core's CPU plugin, when created, points the calling thread's signal stack
    (``sigaltstack``) at a buffer of its own and, when destroyed, frees that buffer and puts back the signal stack
    it found. Two Cores destroyed in the order they were made (not the reverse) leave the thread's signal stack on
    the freed buffer of one of them (OpenVINO's libopenvino_intel_cpu_plugin.so, seen with gdb on sigaltstack: set
    from create_plugin_engine, re-set from ~ICompiledModel). Every Python signal handler runs on that stack
    (CPython installs them with SA_ONSTACK), so the next signal Python catches (SIGCHLD, after torch's DataLoader
    has set its handler, when a subprocess ends) has the kernel write its frame into freed memory: a corrupted
    heap, or a SIGSEGV (si_code SI_KERNEL) where the buffer was unmapped. tests/test_export_runtimes.py runs the
    minimal case in a subprocess. One Core: one plugin, one signal stack, valid for the process's life."""
    import openvino as ov

    return ov.Core()


def _tract_session(path: str) -> Callable[[dict[str, np.ndarray]], list[np.ndarray]]:
    """tract (one thread), optimised at load; its inputs in the model's order."""
    import onnx
    import tract

    names = [i.name for i in onnx.load(path, load_external_data=False).graph.input]
    runnable = tract.onnx().load(path).into_model().into_runnable()
    return lambda feed: [t.to_numpy() for t in runnable.run([feed[name] for name in names])]


def runtime_session(path: str | os.PathLike, runtime: str = "onnxruntime", *,
                    threads: int | None = None) -> Callable[[dict[str, np.ndarray]], list[np.ndarray]]:
    """``run(feed) -> outputs`` (in the model's output order) for the model at ``path`` in ``runtime``
    (``threads``: onnxruntime's and OpenVINO's; tract and the reference evaluator use one).

    Raises:
        ValueError: an unknown runtime, or a model the runtime cannot run (the reference evaluator: opset < 20).
    """
    path = os.fspath(path)
    if runtime == "tract":
        return _tract_session(path)
    if runtime == "onnxruntime":
        import onnxruntime as ort

        options = ort.SessionOptions()
        if threads:
            options.intra_op_num_threads = threads
        session = ort.InferenceSession(path, options, providers=["CPUExecutionProvider"])
        return lambda feed: session.run(None, feed)
    if runtime == "reference":
        import onnx
        from onnx.reference import ReferenceEvaluator

        model = onnx.load(path)
        opset = next(o.version for o in model.opset_import if o.domain in ("", "ai.onnx"))
        # onnx 1.23's GridSample knows linear/cubic only, not bilinear/bicubic of opsets 16-19
        if opset < 20 and any(n.op_type == "GridSample" for n in model.graph.node):
            raise ValueError(f"{path}: the ONNX reference evaluator runs GridSample of opset 20 and later only; "
                             f"this model is opset {opset} (export with opset 20 to check it there)")
        evaluator = ReferenceEvaluator(model)
        return lambda feed: evaluator.run(None, feed)
    if runtime == "openvino":
        compiled = compile_openvino(path, **({"INFERENCE_NUM_THREADS": threads} if threads else {}))
        return lambda feed: [np.asarray(compiled(feed)[o]) for o in compiled.outputs]
    raise ValueError(f"runtime must be one of {RUNTIMES}, got {runtime!r}")


def time_side_by_side(runs: dict[str, Callable[[], object]], rounds: int, warm_up: bool = True) -> dict[str, float]:
    """Minimum milliseconds of each callable over ``rounds`` interleaved rounds (after one warm-up run each):
    on a shared machine, ratios of such minima are what can be compared."""
    best = {}
    for name, run in runs.items():
        if warm_up:
            run()
        best[name] = float("inf")
    for _ in range(rounds):
        for name, run in runs.items():
            start = time.perf_counter()
            run()
            best[name] = min(best[name], (time.perf_counter() - start) * 1e3)
    return best


def check_against_torch(path: str | os.PathLike, src: Frame, dst: Frame, *, mode: str | None = None,
                        batch: int = 3, channels: int = 3, tolerance: float | None = None, threads: int | None = None,
                        seed: int = 0, runtime: str = "onnxruntime") -> float:
    """Run the model in ``runtime`` on random input against torch's :class:`~lftorch.FrameTranslation`;
    return the max |runtime − torch| over the outputs.

    ``batch`` should differ from the exported batch (2) and every sample gets its own Δz. ``mode``
    defaults to the model's; ``tolerance`` to :func:`parity_tolerance`.

    Raises:
        AssertionError: the difference exceeds ``tolerance``.
    """
    import onnx

    meta = _metadata(onnx.load(os.fspath(path), load_external_data=False))
    mode = mode or meta["lftorch.mode"]
    precision = meta.get("lftorch.precision", "float32")
    gen = torch.Generator().manual_seed(seed)
    lf = torch.rand(batch, channels, *src.image_shape, generator=gen)
    if "lftorch.dz_range" in meta:  # a row-window graph: Δz within the range it was exported for
        lo, hi = json.loads(meta["lftorch.dz_range"])
        dz = (lo + (hi - lo) * torch.rand(batch, generator=gen, dtype=torch.float64)).float()
    else:
        dz = ((dst.z - src.z) + 0.5 * (torch.rand(batch, generator=gen) - 0.5)).float()
    feed_lf = lf.half() if precision == "float16" else lf
    got = runtime_session(path, runtime, threads=threads)({"lf": feed_lf.numpy(), "dz": dz.numpy()})
    want = FrameTranslation(src, dst, mode=mode, return_mask=len(got) == 2)(lf, dz=dz.double())
    want = want if isinstance(want, tuple) else (want,)
    diff = max(float(np.abs(g.astype(np.float32) - w.numpy()).max()) for g, w in zip(got, want))
    tolerance = parity_tolerance(src, precision) if tolerance is None else tolerance
    if not diff <= tolerance:
        raise AssertionError(f"{path}: {runtime} and torch differ by {diff:.3g} > {tolerance:g}")
    return diff
