"""The exported graph where a deployment meets it: a batch/Δz mismatch an error in every runtime, float16 graphs,
and JavaScript (onnxruntime-node and onnxruntime-web's wasm build in node, where node and examples/node_modules are
installed: .ci/run installs them)."""

import json
import shutil
import subprocess
from pathlib import Path

import numpy as np
import onnx
import pytest
import torch

from lftorch import Frame, FrameTranslation
from lftorch.export import (FLOAT16_TOLERANCE, RUNTIMES, available_runtimes, check_against_torch, compile_openvino,
                            export_onnx,
                            inspect_graph, runtime_session)
from lftorch.translation import MODES

ROOT = Path(__file__).resolve().parents[1]
SRC = Frame(hogels=(9, 7), directions=(5, 6), fov_deg=(50, 35), size=(3.0, 2.2), center=(0.1, 0.0), convergence=5.0)
DST = SRC.replace(z=0.7, hogels=(6, 8), directions=(7, 4), size=(2.5, 2.0))
_MODULES = {"onnxruntime": "onnxruntime", "reference": "onnx.reference", "openvino": "openvino", "tract": "tract"}
# A destination that needs fewer source rows than there are, so that a dz_range gives a row window
NARROW_SRC = Frame(hogels=(8, 12), directions=(4, 6), fov_deg=40, size=(3.0, 4.0))
NARROW_DST = NARROW_SRC.replace(z=0.3, hogels=(6, 5), directions=(3, 3), size=(2.0, 1.5), fov_deg=(30, 15))
# (src, dst, mode, export options) of the graphs checked here: each mode's default, bilinear's row window, float16
GRAPHS = {f"{mode}": (SRC, DST, mode, {}) for mode in MODES} | {
    "bilinear-window": (NARROW_SRC, NARROW_DST, "bilinear", {"dz_range": (0.1, 0.5)}),
    **{f"{mode}-float16": (SRC, DST, mode, {"precision": "float16"}) for mode in MODES}}


@pytest.fixture(scope="module")
def graphs(tmp_path_factory):
    root = tmp_path_factory.mktemp("graphs")
    for name, (src, dst, mode, options) in GRAPHS.items():
        export_onnx(src, dst, root / f"{name}.onnx", mode=mode, mask=True, **options)
    assert "lftorch.dz_range" in {p.key for p in onnx.load(root / "bilinear-window.onnx").metadata_props}
    return {name: root / f"{name}.onnx" for name in GRAPHS}


def _runners(path):
    """Every installed runtime's run(feed), OpenVINO with its default threads and with one (where, from a failed
    shape check, it returned the previous call's output)."""
    runners = {}
    for runtime in available_runtimes():
        if runtime == "reference" and "window" in path.name:
            continue  # per-pixel Python GridSample; the check is the same node in every graph
        runners[runtime] = runtime_session(path, runtime)
    if "openvino" in runners:
        runners["openvino 1 thread"] = runtime_session(path, "openvino", threads=1)
    return runners


@pytest.mark.filterwarnings("ignore::RuntimeWarning")
@pytest.mark.parametrize("name", ["nearest", "bilinear-window", "bicubic-float16"])
def test_a_dz_count_other_than_the_batch_is_an_error_in_every_runtime(graphs, name):
    half = "float16" in name
    lf = torch.rand(3, 3, *GRAPHS[name][0].image_shape).numpy().astype(np.float16 if half else np.float32)
    runners = _runners(graphs[name])
    assert "onnxruntime" in runners
    for runtime, run in runners.items():
        good = run({"lf": lf, "dz": np.full(3, 0.3, np.float32)})[0]  # first a good call: no stale output after
        assert good.shape == (3, 3, *GRAPHS[name][1].image_shape)
        for count in (1, 2, 4):
            with pytest.raises(Exception) as error:
                run({"lf": lf, "dz": np.full(count, 0.3, np.float32)})
            assert error.type is not AssertionError, (runtime, count)
            if runtime.startswith("openvino"):  # compile_openvino's own check, before OpenVINO runs
                assert f"dz has {count} values for a batch of 3" in str(error.value)
            elif runtime in ("onnxruntime", "reference"):  # the graph's check, its first node on dz
                assert "dz_per_sample" in str(error.value) or "concatenation axis" in str(error.value)
            else:  # tract ties both to its symbol "batch"
                assert "batch" in str(error.value)


def test_compile_openvino_checks_each_input_and_keeps_the_compiled_model(graphs):
    pytest.importorskip("openvino")
    compiled = compile_openvino(graphs["nearest"], INFERENCE_NUM_THREADS=1)
    lf = np.random.rand(2, 3, *SRC.image_shape).astype(np.float32)
    with pytest.raises(ValueError, match=r"missing input\(s\) \['dz'\]"):
        compiled({"lf": lf})
    with pytest.raises(ValueError, match=r"'lf' has shape \(2, 1, 42, 45\), the model takes \('batch', 3, 42, 45\)"):
        compiled({"lf": lf[:, :1], "dz": np.zeros(2, np.float32)})
    assert [o.get_any_name() for o in compiled.outputs] == ["out", "mask"]  # the compiled model's own attributes
    assert compiled({"lf": lf, "dz": np.zeros(2, np.float32)})["out"].shape == (2, 3, *DST.image_shape)


@pytest.mark.parametrize("mode", MODES)
def test_a_float16_graph_is_valid_and_agrees_to_2e_3_in_every_runtime(graphs, mode):
    path = graphs[f"{mode}-float16"]
    inspect_graph(path, mode)  # the full checker; positions never cast to an index from float16 or float32
    model = onnx.load(path)
    types = {v.name: v.type.tensor_type.elem_type for v in [*model.graph.input, *model.graph.output]}
    assert types == {"lf": onnx.TensorProto.FLOAT16, "dz": onnx.TensorProto.FLOAT,
                     "out": onnx.TensorProto.FLOAT16, "mask": onnx.TensorProto.FLOAT16}
    # positions stay float64 (an integer plus a small part) up to the taps: no float16 arithmetic before them
    float16_from = {n.input[0] for n in model.graph.node if n.op_type == "Cast"
                    and n.attribute[0].i == onnx.TensorProto.FLOAT16}
    assert not any(name.startswith(("/positions_", "/row_taps/", "/column_taps/")) for name in float16_from)
    for runtime in RUNTIMES:
        pytest.importorskip(_MODULES[runtime])
        diff = check_against_torch(path, SRC, DST, batch=3, runtime=runtime)  # float16's default tolerance
        assert diff <= FLOAT16_TOLERANCE
        assert diff > 0 or mode == "nearest"  # it is float16: rounded, unlike the float32 graphs' 1e-6


def test_float16_refuses_the_grid_sample_formulation(tmp_path):
    with pytest.raises(ValueError, match="precision='float16' needs formulation='gather'"):
        export_onnx(SRC, DST, tmp_path / "m.onnx", precision="float16", formulation="grid_sample")
    with pytest.raises(ValueError, match="precision must be one of"):
        export_onnx(SRC, DST, tmp_path / "m.onnx", precision="bfloat16")
    from lftorch.demo import seed_frames

    with pytest.raises(ValueError, match="bicubic's row pass would hold 3.2 GiB per sample"):  # Table 5.1
        export_onnx(*seed_frames(1.0), tmp_path / "m.onnx", mode="bicubic", precision="float16")
    assert not (tmp_path / "m.onnx").exists()


# JavaScript: examples/onnx_inference.mjs with the packages examples/package.json names
_NODE = shutil.which("node")
_JS_MISSING = ("node is not installed (.ci/run installs nodejs)" if _NODE is None else
               "examples/node_modules lacks onnxruntime-node (npm install --prefix examples --ignore-scripts)"
               if not (ROOT / "examples" / "node_modules" / "onnxruntime-node").is_dir() else None)
needs_js = pytest.mark.skipif(_JS_MISSING is not None, reason=_JS_MISSING or "")


def _node_example(*args):
    return subprocess.run([_NODE, str(ROOT / "examples" / "onnx_inference.mjs"), *map(str, args)],
                          capture_output=True, text=True, timeout=120)


@needs_js
@pytest.mark.parametrize("name,backend", [(name, "node") for name in ("nearest", "bilinear", "bicubic",
                                                                       "bilinear-window")]
                         + [("bicubic", "web")])  # web: seconds to compile its wasm, so one graph
def test_the_javascript_example_agrees_with_torch(tmp_path, graphs, name, backend):
    src, dst, mode, _ = GRAPHS[name]
    lf = torch.rand(3, 3, *src.image_shape, generator=torch.Generator().manual_seed(7))
    lf.numpy().astype("<f4").tofile(tmp_path / "in.f32")
    dz = "0.1,0.3,0.5" if "window" in name else "0.4,0.7,1.0"
    proc = _node_example(graphs[name], tmp_path / "in.f32", tmp_path / "out.f32", "--dz", dz,
                         "--backend", backend)
    assert proc.returncode == 0, proc.stderr
    summary = json.loads(proc.stdout.strip().splitlines()[-1])
    assert summary["output"] == [3, 3, *dst.image_shape] and summary["backend"] == backend
    got = np.fromfile(tmp_path / "out.f32", "<f4").reshape(3, 3, *dst.image_shape)
    want = FrameTranslation(src, dst, mode=mode)(lf, dz=torch.tensor([float(v) for v in dz.split(",")]).double())
    np.testing.assert_allclose(got, want.numpy(), atol=1e-5)


@needs_js
def test_the_javascript_example_refuses_what_the_graph_cannot_answer(tmp_path, graphs):
    lf = np.random.rand(3, 3, *SRC.image_shape).astype("<f4")
    lf.tofile(tmp_path / "in.f32")
    out = tmp_path / "out.f32"
    out.write_bytes(b"old")
    cases = [(graphs["bilinear"], ["--dz", "0.5,0.7"], "--dz has 2 values for a batch of 3"),
             (graphs["bilinear"], ["--dz", "nan"], "--dz must be finite"),
             (graphs["bilinear-window"], ["--dz", "0.6"], "outside the model's dz_range"),
             (graphs["bilinear-float16"], [], "a float16 model"),
             (graphs["bilinear"], ["--backend", "gpu"], "--backend must be node or web")]
    np.random.rand(1, 3, *NARROW_SRC.image_shape).astype("<f4").tofile(tmp_path / "narrow.f32")
    for model, args, message in cases:
        proc = _node_example(model, tmp_path / ("narrow.f32" if "window" in model.name else "in.f32"), out, *args)
        assert proc.returncode == 1 and message in proc.stderr, (args, proc.stderr)
    (tmp_path / "text.onnx").write_text("not a model")
    proc = _node_example(tmp_path / "text.onnx", tmp_path / "in.f32", out)
    assert proc.returncode == 1 and "text.onnx: " in proc.stderr and "not an ONNX model" in proc.stderr
    (tmp_path / "short.f32").write_bytes(lf.tobytes()[:-4])
    proc = _node_example(graphs["bilinear"], tmp_path / "short.f32", out)
    assert proc.returncode == 1 and "is not a whole number of float32 (3, 42, 45)" in proc.stderr
    assert out.read_bytes() == b"old"  # nothing written over the old file by a refused run


@needs_js
@pytest.mark.parametrize("package", ["onnxruntime-node", "onnxruntime-web"])
def test_the_graph_itself_refuses_a_dz_count_in_javascript(graphs, package):
    """Without the example's check: onnxruntime-node and -web run the graph's own (its first node on dz)."""
    script = f"""
    import * as ort from "{package}";
    if (ort.env.wasm) ort.env.wasm.numThreads = 1;
    const s = await ort.InferenceSession.create(process.argv[1]);
    const lf = new ort.Tensor("float32", new Float32Array(3 * 3 * 42 * 45), [3, 3, 42, 45]);
    const dz = new ort.Tensor("float32", new Float32Array(2), [2]);
    try {{ await s.run({{ lf, dz }}); console.log("no error"); }} catch (e) {{ console.log("error: " + e.message); }}
    """
    proc = subprocess.run([_NODE, "--input-type=module", "-e", script, str(graphs["nearest"])], capture_output=True,
                          text=True, cwd=ROOT / "examples", timeout=120)
    assert proc.stdout.startswith("error: ") and "dz_per_sample" in proc.stdout, proc.stdout + proc.stderr


def test_the_python_examples_refuse_a_dz_outside_the_models_range(tmp_path, graphs):
    import sys

    from lftorch import io

    io.write_image(tmp_path / "in.exr", torch.rand(3, *NARROW_SRC.image_shape))
    for example in ("onnx_inference.py", "openvino_inference.py"):
        if example.startswith("openvino"):
            pytest.importorskip("openvino")
        run = lambda dz: subprocess.run([sys.executable, str(ROOT / "examples" / example),  # noqa: E731
                                         str(graphs["bilinear-window"]), str(tmp_path / "in.exr"),
                                         str(tmp_path / f"{dz}.exr"), "--dz", dz], capture_output=True, text=True)
        proc = run("0.6")
        assert proc.returncode == 1 and "outside the model's dz_range [0.1, 0.5]" in proc.stderr, proc.stderr
        assert not (tmp_path / "0.6.exr").exists()
        assert run("0.5").returncode == 0 and (tmp_path / "0.5.exr").exists()


_TWO_COMPILES_THEN_SIGNALS = r"""
import ctypes, signal, subprocess, sys
import numpy as np, onnx
from onnx import TensorProto, helper
from lftorch.export import compile_openvino

signal.signal(signal.SIGCHLD, lambda *_: None)  # what torch's DataLoader sets (SA_ONSTACK, as every Python handler)
graph = helper.make_graph([helper.make_node("Relu", ["x"], ["y"])], "g",
                          [helper.make_tensor_value_info("x", TensorProto.FLOAT, [2])],
                          [helper.make_tensor_value_info("y", TensorProto.FLOAT, [2])])
onnx.save(helper.make_model(graph, opset_imports=[helper.make_opsetid("", 17)]), sys.argv[1])


class Stack(ctypes.Structure):
    _fields_ = [("sp", ctypes.c_void_p), ("flags", ctypes.c_int), ("size", ctypes.c_size_t)]


for _ in range(3):
    first, second = compile_openvino(sys.argv[1]), compile_openvino(sys.argv[1])
    first({"x": np.ones(2, np.float32)})
    del first  # in the order they were made: not the reverse
    del second
    stack = Stack()
    assert ctypes.CDLL(None).sigaltstack(None, ctypes.byref(stack)) == 0
    if stack.sp and not stack.flags & 2:  # SS_DISABLE
        spans = [[int(a, 16) for a in line.split()[0].split("-")] for line in open("/proc/self/maps")]
        assert any(lo <= stack.sp and stack.sp + stack.size <= hi for lo, hi in spans), "signal stack unmapped"
    for _ in range(20):  # each child's end is a SIGCHLD, its handler's frame written on the signal stack
        subprocess.run([sys.executable, "-c", "pass"], check=True)
print("ok")
"""


@pytest.mark.skipif(not Path("/proc/self/maps").exists(), reason="reads /proc/self/maps (Linux)")
def test_two_openvino_compiles_leave_the_signal_stack_valid(tmp_path):
    """Regression: compile_openvino made one ov.Core per call; two CPU plugins destroyed in the order they were
    made left the main thread's sigaltstack on a freed buffer, and the next Python signal handler (SIGCHLD, after
    torch's DataLoader) wrote its frame there: heap corruption, or SIGSEGV (the run of test_data_formats.py then
    this file died in test_the_python_examples_refuse_a_dz_outside_the_models_range). See export._openvino_core."""
    import sys

    pytest.importorskip("openvino")
    proc = subprocess.run([sys.executable, "-c", _TWO_COMPILES_THEN_SIGNALS, str(tmp_path / "relu.onnx")],
                          capture_output=True, text=True, timeout=300)
    assert proc.returncode == 0 and proc.stdout.strip() == "ok", (proc.returncode, proc.stdout + proc.stderr)
