"""ONNX export: graph contents, agreement with torch and with the §2 reference in every runtime (onnxruntime,
the ONNX reference evaluator, OpenVINO where installed), rays without data, ties, and torch-free inference."""

import json
import math
import subprocess
import sys
from pathlib import Path

import numpy as np
import onnx
import pytest
import torch
from scipy import ndimage

from lftorch import Frame, FrameTranslation, io
from lftorch.export import (DEFAULT_FORMULATION, GRAPH_VERSION, OPENVINO_CONFIG, RUNTIMES, _openvino_core,
                            check_against_torch, compile_openvino,
                            export_onnx, inspect_graph, parity_tolerance, runtime_session)
from lftorch.export_graph import FORMULATIONS, STEPS, row_window
from lftorch.translation import MODES
from reference import translate_tensor_product

ROOT = Path(__file__).resolve().parents[1]
SRC = Frame(hogels=(9, 7), directions=(5, 6), fov_deg=(50, 35), size=(3.0, 2.2), center=(0.1, 0.0), convergence=5.0)
DST = SRC.replace(z=0.7, hogels=(6, 8), directions=(7, 4), size=(2.5, 2.0))
SPELLING = {("bilinear", 17): "bilinear", ("bicubic", 17): "bicubic", ("bilinear", 20): "linear",
            ("bicubic", 20): "cubic"}
_MODULES = {"onnxruntime": "onnxruntime", "reference": "onnx.reference", "openvino": "openvino", "tract": "tract"}


def _runtime(name: str) -> str:
    """``name``, after skipping the test (visibly, with -ra) where its runtime is not installed."""
    pytest.importorskip(_MODULES[name])
    return name


# (mode, formulation) of every graph export_onnx writes; nearest always gathers
VARIANTS = [("nearest", "gather")] + [(mode, f) for mode in ("bilinear", "bicubic") for f in FORMULATIONS]


def _slow_in_reference(formulation: str, runtime: str) -> bool:
    """Whether a case would run GridSample in the reference evaluator, whose GridSample is per-pixel Python."""
    return runtime == "reference" and formulation == "grid_sample"


@pytest.fixture(scope="module")
def models(tmp_path_factory):
    """One exported model per (mode, formulation, opset), with the mask output; (mode, opset): the default."""
    root = tmp_path_factory.mktemp("models")
    paths = {}
    for mode, formulation in VARIANTS:
        for opset in (17, 20):
            paths[mode, formulation, opset] = root / f"{mode}-{formulation}-{opset}.onnx"
            export_onnx(SRC, DST, paths[mode, formulation, opset], mode=mode, opset=opset, mask=True,
                        formulation=formulation)
            if formulation == DEFAULT_FORMULATION[mode]:
                paths[mode, opset] = paths[mode, formulation, opset]
    return paths


@pytest.mark.parametrize("opset", [17, 20])
@pytest.mark.parametrize("mode,formulation", VARIANTS)
def test_graph_contents(models, mode, formulation, opset):
    report = inspect_graph(models[mode, formulation, opset], mode)
    assert report.opset == opset
    if formulation == "gather":  # by int64 index; weighted sums elementwise (inspect_graph refuses a MatMul)
        assert report.grid_sample_modes == [] and "Gather" in report.op_types
        weighted = [n for n in onnx.load(models[mode, formulation, opset]).graph.node
                    if n.op_type == "ReduceSum" and n.name.startswith(("/row_pass/", "/column_pass/"))]
        assert len(weighted) == (0 if mode == "nearest" else 2)
    else:
        assert report.grid_sample_modes == [SPELLING[mode, opset]] * 2
    assert report.largest_constant_bytes < 4096
    model = onnx.load(models[mode, formulation, opset])
    assert [i.name for i in model.graph.input] == ["lf", "dz"]
    assert [o.name for o in model.graph.output] == ["out", "mask"]
    assert all(v.type.tensor_type.shape.dim[0].dim_param == "batch" for v in [*model.graph.input, *model.graph.output])
    # readable: declared output dims, named steps, a doc_string, the version, no Constant nodes (initializers)
    dims = [[d.dim_value for d in o.type.tensor_type.shape.dim[1:]] for o in model.graph.output]
    assert dims == [[3, *DST.image_shape], [1, *DST.image_shape]]
    steps = {n.name.split("/")[1] for n in model.graph.node if n.name.count("/") > 1}
    assert {"dz_per_sample", "positions_x", "positions_y", "row_pass", "column_pass"} <= steps <= set(STEPS)
    named = sum(n.name.split("/")[1] in STEPS for n in model.graph.node if n.name.count("/") > 1)
    assert named >= 0.95 * len(model.graph.node)
    assert not any(n.op_type == "Constant" for n in model.graph.node)
    assert mode in model.doc_string and "9x7 hogels" in model.doc_string
    assert f"out (batch, 3, {DST.image_shape[0]}, {DST.image_shape[1]})" in model.doc_string
    assert model.model_version == GRAPH_VERSION and model.producer_name == "lftorch"


@pytest.mark.parametrize("mode,formulation,opset,runtime", [
    (mode, formulation, opset, runtime) for mode, formulation in VARIANTS for opset in (17, 20) for runtime in RUNTIMES
    # the reference evaluator runs GridSample of opset 20 only (below)
    if opset >= 20 or runtime != "reference" or formulation == "gather"])
def test_every_runtime_agrees_with_torch(models, mode, formulation, opset, runtime):
    runtime = _runtime(runtime)
    for batch in (1, 3, 5) if runtime == "onnxruntime" else (1,):  # exported with batch 2; reference is slow
        assert check_against_torch(models[mode, formulation, opset], SRC, DST, batch=batch, seed=batch,
                                   runtime=runtime) <= 1e-5


@pytest.mark.parametrize("runtime", RUNTIMES)
@pytest.mark.parametrize("mode,formulation", VARIANTS[1:])
def test_every_runtime_agrees_with_the_float64_reference(models, mode, formulation, runtime):
    """Against tests/reference.py (per-axis formulas, tensor product of 1D weights, float64), not torch."""
    run = runtime_session(models[mode, formulation, 20], _runtime(runtime))
    lf = torch.rand(1, 3, *SRC.image_shape, generator=torch.Generator().manual_seed(3))
    out, mask = run({"lf": lf.numpy(), "dz": np.array([1.5], np.float32)})
    np.testing.assert_allclose(out[0], translate_tensor_product(lf[0].numpy(), SRC, DST, 1.5, mode), atol=1e-5)
    assert 0 < mask.mean() < 1  # the case has rays without data


@pytest.mark.parametrize("mode", ["bilinear", "bicubic"])
def test_a_dz_range_reads_only_its_rows_with_every_shape_static(tmp_path, mode):
    src = Frame(hogels=(8, 12), directions=(4, 6), fov_deg=40, size=(3.0, 4.0))
    dst = src.replace(z=0.3, hogels=(6, 5), directions=(3, 3), size=(2.0, 1.5), fov_deg=(30, 15))
    window = row_window(src, dst, (0.1, 0.5), mode)
    assert window is not None and window[0][1] - window[0][0] < 12  # fewer hogel rows than the source's
    assert row_window(src, dst, (0.1, 0.5), mode) != row_window(src, dst, (0.1, 3.0), mode)
    report = export_onnx(src, dst, tmp_path / "m.onnx", mode=mode, formulation="grid_sample", dz_range=(0.1, 0.5))
    assert not {"ReduceMin", "ReduceMax", "Range"} & set(report.op_types)  # nothing computed from the data
    meta = {p.key: p.value for p in onnx.load(tmp_path / "m.onnx").metadata_props}
    assert json.loads(meta["lftorch.dz_range"]) == pytest.approx([0.1, 0.5])
    for runtime in RUNTIMES:
        if runtime == "reference":  # its GridSample is per-pixel Python; the bounds are what is checked here
            continue
        assert check_against_torch(tmp_path / "m.onnx", src, dst, batch=3, runtime=_runtime(runtime)) <= 1e-5
        run = runtime_session(tmp_path / "m.onnx", runtime)
        lf = torch.rand(3, 3, *src.image_shape, generator=torch.Generator().manual_seed(2))
        dz = np.array([0.1, 0.5, 0.6], np.float32)  # both bounds inside (as float32), 0.6 outside: NaN
        out = run({"lf": lf.numpy(), "dz": dz})[0]
        want = FrameTranslation(src, dst, mode=mode)(lf[:2], dz=torch.from_numpy(dz[:2]).double())
        np.testing.assert_allclose(out[:2], want.numpy(), atol=1e-5)
        assert np.isnan(out[2]).all()
    for bad, message in [((0.5, 0.1), "dz_range must be finite"), ((0.1, math.inf), "dz_range must be finite"),
                         ((0.1,), "dz_range must be two numbers"), ("ab", "dz_range must be two numbers")]:
        with pytest.raises(ValueError, match=message):
            export_onnx(src, dst, tmp_path / "bad.onnx", dz_range=bad)
    assert not (tmp_path / "bad.onnx").exists()


@pytest.mark.parametrize("mode,formulation", VARIANTS)
def test_every_default_graph_has_only_static_shapes_but_the_batch(models, mode, formulation):
    """What engines that fix shapes at load need (tract refused the data-dependent row window): every Reshape's,
    Expand's and Range's shape input computed from shapes and constants only, never from lf's or dz's values."""
    model = onnx.load(models[mode, formulation, 20])
    producer = {out: n for n in model.graph.node for out in n.output}
    constants = {i.name for i in model.graph.initializer}

    known = {"lf": True, "dz": True}

    def from_data(name):  # whether a value depends on an input's values (Shape reads none)
        if name not in known:
            node = producer.get(name)
            known[name] = not (name in constants or node is None or node.op_type == "Shape") and \
                any(from_data(i) for i in node.input if i)
        return known[name]

    shape_input = {"Reshape": [1], "Expand": [1], "ConstantOfShape": [0], "Range": [0, 1, 2], "Slice": [1, 2]}
    shape_inputs = [n.input[k] for n in model.graph.node for k in shape_input.get(n.op_type, ())]
    assert shape_inputs and not any(from_data(name) for name in shape_inputs)


def test_dz_is_a_runtime_input(models):
    run = runtime_session(models["bilinear", 20])
    lf = torch.rand(2, 3, *SRC.image_shape)
    outs = [run({"lf": lf.numpy(), "dz": np.array([d, d], np.float32)})[0] for d in (0.7, -0.4)]
    assert np.abs(outs[0] - outs[1]).max() > 0.1
    expected = FrameTranslation(SRC, DST)(lf, dz=torch.tensor([-0.4, -0.4]))
    np.testing.assert_allclose(outs[1], expected.numpy(), atol=1e-5)


@pytest.mark.filterwarnings("ignore:invalid value encountered:RuntimeWarning")  # numpy, on the NaN positions
@pytest.mark.parametrize("mode,formulation,runtime", [(*variant, runtime) for variant in VARIANTS
                                                      for runtime in RUNTIMES
                                                      if not _slow_in_reference(variant[1], runtime)])
def test_non_finite_dz_gives_zero_and_mask_zero_for_its_sample_only(models, mode, formulation, runtime):
    run = runtime_session(models[mode, formulation, 20], _runtime(runtime))
    lf = torch.rand(4, 3, *SRC.image_shape, generator=torch.Generator().manual_seed(4))
    out, mask = run({"lf": lf.numpy(), "dz": np.array([math.nan, 0.5, math.inf, -math.inf], np.float32)})
    assert not np.any(out[[0, 2, 3]]) and not np.any(mask[[0, 2, 3]])
    want = FrameTranslation(SRC, DST, mode=mode)(lf[1:2], dz=torch.tensor([0.5]))
    np.testing.assert_allclose(out[1:2], want.numpy(), atol=1e-5)


@pytest.mark.filterwarnings("ignore:invalid value encountered:RuntimeWarning")  # numpy, on inf · 0 in the taps
@pytest.mark.parametrize("runtime", RUNTIMES)
@pytest.mark.parametrize("mode,formulation", VARIANTS)
def test_inf_in_the_source_never_reaches_rays_without_data(tmp_path, mode, formulation, runtime):
    src = Frame(hogels=(6, 4), directions=(3, 3), fov_deg=40, size=(6.0, 4.0))
    dst = src.replace(center=(2.3, 0.0))  # the right part of the destination sees nothing
    export_onnx(src, dst, tmp_path / "m.onnx", mode=mode, mask=True, channels=1, formulation=formulation)
    lf = torch.rand(1, 1, *src.image_shape, generator=torch.Generator().manual_seed(1))
    lf[..., -1] = math.inf  # the source's right edge, which the cubic taps of rays without data read
    out, mask = runtime_session(tmp_path / "m.onnx", _runtime(runtime))({"lf": lf.numpy(),
                                                                         "dz": np.zeros(1, np.float32)})
    assert 0 < mask.mean() < 1
    assert np.all(out[mask == 0] == 0)  # no NaN (inf · 0), no inf
    assert np.all(np.isfinite(out[..., :3]))  # destination hogel 0: its cubic taps (hogels 1-4) are finite


# One row of hogels with one direction each along x (pitch 1): hogel index = position.
ROW = Frame(hogels=(10, 1), directions=(1, 1), fov_deg=40, size=(10, 1))


@pytest.mark.parametrize("runtime", RUNTIMES)
@pytest.mark.parametrize("src,dst,positions", [
    (ROW, ROW.replace(center=(0.5, 0.0)), np.arange(10) + 0.5),  # a half-hogel shift: every position a tie
    (Frame(hogels=1, directions=(12, 1), fov_deg=(40, 20), size=1),  # 12 -> 6 directions: each output a tie
     Frame(hogels=1, directions=(6, 1), fov_deg=(40, 20), size=1), 2 * np.arange(6) + 0.5),
], ids=["half-hogel-shift", "direction-decimation"])
def test_nearest_rounds_ties_half_up_like_scipy_in_every_runtime(tmp_path, src, dst, positions, runtime):
    export_onnx(src, dst, tmp_path / "m.onnx", mode="nearest", channels=1)
    lf = np.arange(float(src.image_shape[1]), dtype=np.float32).reshape(1, 1, 1, -1)
    out = runtime_session(tmp_path / "m.onnx", _runtime(runtime))({"lf": lf, "dz": np.zeros(1, np.float32)})[0]
    scipy_order_0 = ndimage.map_coordinates(lf[0, 0, 0], [positions], order=0, mode="nearest")
    assert out[0, 0, 0].tolist() == scipy_order_0.tolist() == np.floor(positions + 0.5).clip(max=lf.size - 1).tolist()


def test_compile_openvino_asks_for_float32_and_takes_overrides(models):
    pytest.importorskip("openvino")
    compiled = compile_openvino(models["bilinear", 20], INFERENCE_NUM_THREADS=1)
    assert str(compiled.get_property("INFERENCE_PRECISION_HINT")) in ("<Type: 'float32'>", "f32", "float32")
    assert str(compiled.get_property("EXECUTION_MODE_HINT")).endswith("ACCURACY")
    assert compiled.get_property("INFERENCE_NUM_THREADS") == 1


@pytest.mark.parametrize("mode,formulation", VARIANTS)
def test_openvino_with_its_defaults_agrees_too(models, mode, formulation):
    """The graph's own precision: OpenVINO compiled without compile_openvino's settings (bf16 where the CPU has it)
    agrees with torch as well — positions are integers plus small float64 parts, the weighted sums elementwise."""
    pytest.importorskip("openvino")
    # lftorch's one Core, not a second: two Cores' CPU plugins can leave a freed signal stack (see _openvino_core)
    compiled = _openvino_core().compile_model(str(models[mode, formulation, 20]), "CPU")
    lf = torch.rand(2, 3, *SRC.image_shape, generator=torch.Generator().manual_seed(5))
    dz = torch.tensor([0.45, 0.9])
    got = compiled({"lf": lf.numpy(), "dz": dz.numpy()})["out"]
    want = FrameTranslation(SRC, DST, mode=mode)(lf, dz=dz.double())
    np.testing.assert_allclose(got, want.numpy(), atol=1e-5)


def test_parity_tolerance_is_1e_5_for_small_frames_and_grows_with_width():
    assert parity_tolerance(SRC) == 1e-5
    wide = SRC.replace(hogels=200, directions=60)
    assert parity_tolerance(wide) == pytest.approx(4 * 2**-23 * 200)


def test_graph_checks_refuse_what_they_should(tmp_path, models):
    with pytest.raises(ValueError, match="opset 15 has no GridSample"):
        export_onnx(SRC, DST, tmp_path / "m.onnx", opset=15)
    with pytest.raises(ValueError, match="mode must be one of"):
        export_onnx(SRC, DST, tmp_path / "m.onnx", mode="linear")
    assert not (tmp_path / "m.onnx").exists()
    path = models["bilinear", "grid_sample", 20]
    with pytest.raises(ValueError, match="the model's mode is 'bilinear', expected 'bicubic'"):
        inspect_graph(path, "bicubic")

    def tampered(name, change, source=path):
        model = onnx.load(source)
        change(model)
        onnx.save(model, tmp_path / name)
        return tmp_path / name

    def respell(model):  # GridSample spelled for another opset than the model's
        grid_sample = next(n for n in model.graph.node if n.op_type == "GridSample")
        next(a for a in grid_sample.attribute if a.name == "mode").s = b"bilinear"

    with pytest.raises(ValueError, match="GridSample modes"):
        inspect_graph(tampered("spelled.onnx", respell))

    def float32_before(model, cast):  # the positions cast by ``cast`` computed in float32 up to it
        nodes = list(model.graph.node)
        nodes.insert(nodes.index(cast), onnx.helper.make_node("Cast", [cast.input[0]], ["early"],
                                                              to=onnx.TensorProto.FLOAT))
        cast.input[0] = "early"
        del model.graph.node[:]
        model.graph.node.extend(nodes)

    def float32_grid(model):
        grid_sample = next(n for n in model.graph.node if n.op_type == "GridSample")
        float32_before(model, next(n for n in model.graph.node if grid_sample.input[1] in n.output))

    with pytest.raises(ValueError, match="not a float64 grid cast to float32"):
        inspect_graph(tampered("float32.onnx", float32_grid))

    def float32_index(model):
        to_int64 = [n for n in model.graph.node if n.op_type == "Cast" and n.attribute[0].i == onnx.TensorProto.INT64]
        float32_before(model, to_int64[-1])

    with pytest.raises(ValueError, match="casts a FLOAT position to an index"):
        inspect_graph(tampered("index.onnx", float32_index, models["nearest", 20]))

    def matmul(model):  # a product that a runtime may run in bf16 (OpenVINO's CPU defaults do)
        node = next(n for n in model.graph.node if n.op_type == "Mul")
        model.graph.node.append(onnx.helper.make_node("MatMul", [node.output[0], node.output[0]], ["squared"]))

    with pytest.raises(ValueError, match="the graph has a MatMul"):
        inspect_graph(tampered("matmul.onnx", matmul))

    def drop_metadata(model):
        del model.metadata_props[:]

    with pytest.raises(ValueError, match="not an lftorch model"):
        inspect_graph(tampered("foreign.onnx", drop_metadata))

    def big_constant(model):  # a model whose graph bakes in a big constant is refused
        model.graph.initializer.append(onnx.numpy_helper.from_array(np.zeros(300_000, np.float32), name="big"))

    with pytest.raises(ValueError, match="constant of 1200000 bytes"):
        inspect_graph(tampered("big.onnx", big_constant))


def test_export_script_checks_each_runtime_and_times_them(tmp_path):
    SRC.save(tmp_path / "src.json")
    DST.save(tmp_path / "dst.json")
    script = [sys.executable, str(ROOT / "export" / "export_onnx.py"), "--src", str(tmp_path / "src.json"),
              "--dst", str(tmp_path / "dst.json"), "-o", str(tmp_path / "m.onnx")]
    proc = subprocess.run([*script, "--mode", "nearest", "--check", ",".join(RUNTIMES), "--time", "--rounds", "1"],
                          capture_output=True, text=True)
    assert proc.returncode == 0, proc.stderr
    assert "opset 20, Gather by index" in proc.stdout
    for runtime in RUNTIMES:
        installed = f"{runtime} vs torch (batch 3, Δz per sample): max |difference|" in proc.stdout
        assert installed != (f"{runtime}: not installed, not checked" in proc.stdout)
        assert installed == (f"  {runtime:<12}" in proc.stdout)  # timed beside torch
    assert "  torch " in proc.stdout
    meta = {p.key: p.value for p in onnx.load(tmp_path / "m.onnx").metadata_props}
    assert Frame.from_dict(json.loads(meta["lftorch.dst"])) == DST
    # opset 18 spells GridSample for its opset; a runtime that disagrees fails the script; one that cannot run
    # the model says so
    proc = subprocess.run([*script, "--mode", "bicubic", "--formulation", "grid_sample", "--opset", "18",
                           "--check", "onnxruntime,reference", "--tolerance", "0"], capture_output=True, text=True)
    assert proc.returncode == 1 and "onnxruntime and torch differ by" in proc.stderr
    assert "opset 18, GridSample mode 'bicubic'" in proc.stdout
    assert "reference: not checked: " in proc.stdout and "opset 20 and later only" in proc.stdout
    bad = subprocess.run([*script, "--check", "onnxruntime,tensorrt"], capture_output=True, text=True)
    assert bad.returncode == 2 and "unknown runtime(s) ['tensorrt']" in bad.stderr


# Runs a script as `python SCRIPT ...` does (its folder first on sys.path), with torch made unimportable.
_NO_TORCH = "import os, sys, runpy; sys.modules['torch'] = None; sys.argv = sys.argv[1:]; " \
            "sys.path.insert(0, os.path.dirname(sys.argv[0])); runpy.run_path(sys.argv[0], run_name='__main__')"


@pytest.mark.parametrize("example,runtime,suffix", [("onnx_inference.py", "onnxruntime", ".exr"),
                                                    ("onnx_inference.py", "onnxruntime", ".pfm"),
                                                    ("openvino_inference.py", "openvino", ".exr")])
def test_inference_examples_need_no_torch_and_refuse_non_finite_dz(tmp_path, models, example, runtime, suffix):
    # a PFM stores its rows bottom-up: the example must read it top row first, as lftorch does
    _runtime(runtime)
    lf = torch.rand(3, *SRC.image_shape)
    io.write_image(tmp_path / f"in{suffix}", lf)
    run = lambda *args: subprocess.run([sys.executable, "-c", _NO_TORCH, str(ROOT / "examples" / example),  # noqa: E731
                                        str(models["bicubic", 20]), str(tmp_path / f"in{suffix}"), *args],
                                       capture_output=True, text=True)
    proc = run(str(tmp_path / "out.exr"), "--dz", "0.3")
    assert proc.returncode == 0, proc.stderr
    expected = FrameTranslation(SRC, DST, mode="bicubic")(lf, dz=torch.tensor([0.3]))
    np.testing.assert_allclose(io.read_image(tmp_path / "out.exr").numpy(), expected.numpy(), atol=1e-5)
    for dz in ("nan", "inf"):
        proc = run(str(tmp_path / f"{dz}.exr"), "--dz", dz)
        assert proc.returncode == 1 and "--dz must be finite" in proc.stderr
        assert not (tmp_path / f"{dz}.exr").exists()


def test_openvino_example_compiles_as_compile_openvino_does():
    sys.path.insert(0, str(ROOT / "examples"))
    try:
        pytest.importorskip("openvino")
        import openvino_inference
    finally:
        sys.path.remove(str(ROOT / "examples"))
    assert openvino_inference.FLOAT32 == OPENVINO_CONFIG
