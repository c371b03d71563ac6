"""ONNX export: graph contents, parity with torch in onnxruntime, and torch-free inference."""

import json
import subprocess
import sys
from pathlib import Path

import numpy as np
import onnx
import pytest
import torch

from lftorch import Frame, FrameTranslation, io
from lftorch.export import check_against_torch, export_onnx, inspect_graph

ROOT = Path(__file__).resolve().parents[1]
SRC = Frame(hogels=(9, 7), directions=(5, 6), fov_deg=(50, 35), size=(3.0, 2.2), center=(0.1, 0.0), convergence=5.0)
DST = SRC.replace(z=0.7, hogels=(6, 8), directions=(7, 4), size=(2.5, 2.0))
SPELLING = {("bilinear", 17): "bilinear", ("bicubic", 17): "bicubic", ("bilinear", 20): "linear",
            ("bicubic", 20): "cubic", ("nearest", 17): "nearest", ("nearest", 20): "nearest"}


@pytest.mark.parametrize("opset", [17, 20])
@pytest.mark.parametrize("mode", ["nearest", "bilinear", "bicubic"])
def test_export_runs_in_onnxruntime_like_torch(tmp_path, mode, opset):
    path = tmp_path / "m.onnx"
    report = export_onnx(SRC, DST, path, mode=mode, opset=opset)
    assert report.opset == opset and report.grid_sample_modes == [SPELLING[mode, opset]] * 2
    assert report.largest_constant_bytes < 4096
    model = onnx.load(path)
    assert [i.name for i in model.graph.input] == ["lf", "dz"] and [o.name for o in model.graph.output] == ["out"]
    assert model.graph.input[0].type.tensor_type.shape.dim[0].dim_param == "batch"
    for batch in (1, 3, 5):  # exported with batch 2
        assert check_against_torch(path, SRC, DST, mode=mode, batch=batch, seed=batch) <= 1e-5


def test_dz_is_a_runtime_input(tmp_path):
    import onnxruntime as ort

    path = tmp_path / "m.onnx"
    export_onnx(SRC, DST, path)
    session = ort.InferenceSession(str(path), providers=["CPUExecutionProvider"])
    lf = torch.rand(2, 3, *SRC.image_shape)
    outs = [session.run(None, {"lf": lf.numpy(), "dz": np.array([d, d], np.float32)})[0] for d in (0.7, -0.4)]
    assert np.abs(outs[0] - outs[1]).max() > 0.1
    expected = FrameTranslation(SRC, DST)(lf, dz=torch.tensor([-0.4, -0.4]))
    np.testing.assert_allclose(outs[1], expected.numpy(), atol=1e-5)


def test_mask_output(tmp_path):
    path = tmp_path / "m.onnx"
    export_onnx(SRC, DST.replace(z=1.5), path, mask=True)
    assert [o.name for o in onnx.load(path).graph.output] == ["out", "mask"]
    assert check_against_torch(path, SRC, DST.replace(z=1.5), batch=3) <= 1e-5


def test_parity_tolerance_is_1e_5_for_small_frames_and_grows_with_width():
    from lftorch.export import parity_tolerance

    assert parity_tolerance(SRC) == 1e-5
    wide = SRC.replace(hogels=200, directions=60)
    assert parity_tolerance(wide) == pytest.approx(4 * 2**-23 * 200)


def test_graph_checks_refuse_what_they_should(tmp_path):
    with pytest.raises(ValueError, match="opset 15 has no GridSample"):
        export_onnx(SRC, DST, tmp_path / "m.onnx", opset=15)
    assert not (tmp_path / "m.onnx").exists()
    export_onnx(SRC, DST, tmp_path / "m.onnx", mode="bilinear", opset=20)
    with pytest.raises(ValueError, match="the model's mode is 'bilinear', expected 'bicubic'"):
        inspect_graph(tmp_path / "m.onnx", "bicubic")
    # GridSample spelled for another opset than the model's
    model = onnx.load(tmp_path / "m.onnx")
    grid_sample = next(n for n in model.graph.node if n.op_type == "GridSample")
    next(a for a in grid_sample.attribute if a.name == "mode").s = b"bilinear"
    onnx.save(model, tmp_path / "spelled.onnx")
    with pytest.raises(ValueError, match="GridSample modes"):
        inspect_graph(tmp_path / "spelled.onnx")
    # a model whose graph bakes in a big constant is refused
    model = onnx.load(tmp_path / "m.onnx")
    big = onnx.numpy_helper.from_array(np.zeros(300_000, np.float32), name="big")
    model.graph.initializer.append(big)
    onnx.save(model, tmp_path / "big.onnx")
    with pytest.raises(ValueError, match="constant of 1200000 bytes"):
        inspect_graph(tmp_path / "big.onnx", "bilinear")


def test_export_script(tmp_path):
    SRC.save(tmp_path / "src.json")
    DST.save(tmp_path / "dst.json")
    proc = subprocess.run([sys.executable, str(ROOT / "export" / "export_onnx.py"), "--src", str(tmp_path / "src.json"),
                           "--dst", str(tmp_path / "dst.json"), "-o", str(tmp_path / "m.onnx"), "--mode", "bicubic",
                           "--opset", "18"], capture_output=True, text=True)
    assert proc.returncode == 0, proc.stderr
    assert "opset 18, GridSample mode 'bicubic'" in proc.stdout and "max |difference|" in proc.stdout
    meta = {p.key: p.value for p in onnx.load(tmp_path / "m.onnx").metadata_props}
    assert Frame.from_dict(json.loads(meta["lftorch.dst"])) == DST


def test_inference_example_needs_no_torch(tmp_path):
    export_onnx(SRC, DST, tmp_path / "m.onnx")
    lf = torch.rand(3, *SRC.image_shape)
    io.write_image(tmp_path / "in.exr", lf)
    blocker = ("import sys, runpy; sys.modules['torch'] = None; sys.argv = sys.argv[1:]; "
               "runpy.run_path(sys.argv[0], run_name='__main__')")
    proc = subprocess.run([sys.executable, "-c", blocker, str(ROOT / "examples" / "onnx_inference.py"),
                           str(tmp_path / "m.onnx"), str(tmp_path / "in.exr"), str(tmp_path / "out.exr"),
                           "--dz", "0.3"], capture_output=True, text=True)
    assert proc.returncode == 0, proc.stderr
    expected = FrameTranslation(SRC, DST)(lf, dz=torch.tensor([0.3]))
    np.testing.assert_allclose(io.read_image(tmp_path / "out.exr").numpy(), expected.numpy(), atol=1e-5)
