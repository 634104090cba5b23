"""The encoder of thesis 8.4 end to end on the generated example: the steps, the report, the bytes, determinism."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

from splatpress.app.example import example_scene, make_example
from splatpress.cli import main
from splatpress.codec import decode, encode_scene
from splatpress.codec.params import CodecParams
from splatpress.codec.quantize import dequantize, quantize, round_trip
from splatpress.encoder import EncoderSettings, compress_scene
from splatpress.evaluate.views import evaluate_scene
from splatpress.io.dataset import load_dataset
from splatpress.io.model_folder import load_model
from splatpress.io.ply import read_ply


@pytest.fixture(scope="module")
def example(tmp_path_factory: pytest.TempPathFactory) -> Path:
    out = tmp_path_factory.mktemp("encoder")
    return make_example(out, num_splats=3000, num_views=12, width=96, height=72, show_progress=False)


def test_round_trip_is_what_the_codec_does_and_is_stable() -> None:
    scene = example_scene(800, seed=4)
    params = CodecParams()
    once = round_trip(scene, params, ("scale", "opacity", "rotation", "dc", "ac"))
    np.testing.assert_array_equal(once.means, scene.means)  # positions are the octree's, at serialization
    want = dequantize(scene.means, quantize(scene, params), params)
    np.testing.assert_array_equal(once.log_scales, want.log_scales.astype(np.float32))
    np.testing.assert_array_equal(once.sh, want.sh.astype(np.float32))
    q1, q2 = quantize(once, params), quantize(round_trip(once, params, ("scale", "opacity", "rotation", "dc", "ac")),
                                              params)
    for name in ("scale", "opacity", "rotation", "dc", "ac"):
        np.testing.assert_array_equal(getattr(q1, name), getattr(q2, name))
        np.testing.assert_array_equal(getattr(q1, name), getattr(quantize(scene, params), name))
    partial = round_trip(scene, params, ("scale",))
    np.testing.assert_array_equal(partial.sh, scene.sh)
    np.testing.assert_array_equal(partial.quats, scene.quats)
    with pytest.raises(ValueError, match="unknown"):
        round_trip(scene, params, ("colour",))


def test_encoder_steps_report_and_determinism(example: Path) -> None:
    model = load_model(example / "model")
    ds = load_dataset(example / "data", resolution=1, eval_split=True, load_images=True)
    refs = [(v.camera, v.image) for v in ds.train]
    test = [(v.camera, v.image) for v in ds.test]
    settings = EncoderSettings(iterations=4, final_iterations=1, dmse_max=2e-8)
    enc, report = compress_scene(model.scene, refs, test, model.cameras, settings, progress=False)
    names = [s.name for s in report.steps]
    assert names[0].startswith("input") and names[1].startswith("cull (3") and "SH compaction" in names[5]
    assert names[2].startswith("scale compensation") and names[3].startswith("colour compensation")
    assert names[-3].startswith("cull (1") and names[-2].startswith("final colour compensation")
    assert names[-1].startswith("serialize")
    final = report.final_colour_compensation
    if final["accepted"]:  # refitted after the last culling, the compaction and the quantization, DC quantized
        assert final["error_after"] < final["error_before"]
    else:
        assert report.steps[-2].psnr == report.steps[-3].psnr
    # the compensation's offset is the one the fit chose on the references, applied to the culled scene
    fit = report.compensation
    assert fit["error_after"] <= fit["error_before"] and f"{fit['offset']:+.4f}" in names[2]
    assert report.steps[2].splats == report.steps[1].splats == report.steps[3].splats
    colour = report.colour_compensation
    if colour["accepted"]:  # a kept colour fit lowered the references' error; the test views' PSNR is reported
        assert colour["error_after"] < colour["error_before"]
    else:
        assert report.steps[3].psnr == report.steps[2].psnr
    # the report's numbers are the real ones: the file, the decoded scene, its quality on the test views
    last = report.steps[-1]
    assert last.bytes == len(enc.data) and last.splats == enc.decoded.num_splats < model.scene.num_splats
    decoded = decode(enc.data)
    assert decoded.num_splats == last.splats
    psnr = evaluate_scene(decoded, ds.test, use_lpips=False, progress=False).mean("psnr")
    assert psnr == pytest.approx(last.psnr, abs=1e-9)
    assert report.steps[0].bytes == len(encode_scene(model.scene, model.cameras).data)
    assert last.bytes < report.steps[0].bytes  # culling and compaction made the codec's file smaller
    assert report.ac_zero["all"] > 0.5
    assert sum(report.class_bytes.values()) < len(enc.data)
    # identical input, identical file
    again, _ = compress_scene(model.scene, refs, test, model.cameras, settings, progress=False)
    assert again.data == enc.data


def test_compress_decompress_evaluate_commands(example: Path, tmp_path: Path,
                                               capsys: pytest.CaptureFixture[str]) -> None:
    out = tmp_path / "scene.splatpress"
    report = tmp_path / "report.json"
    assert main(["compress", "-q", "-m", str(example / "model"), "-s", str(example / "data"), "-o", str(out),
                 "--iterations", "2", "--final-iterations", "1", "--report", str(report)]) == 0
    text = capsys.readouterr().out
    assert "SH compaction" in text and "smaller than the input ply" in text
    data = json.loads(report.read_text())
    assert data["steps"][-1]["bytes"] == out.stat().st_size
    assert main(["decompress", str(out), "-o", str(tmp_path / "back.ply")]) == 0
    assert read_ply(tmp_path / "back.ply").num_splats == data["steps"][-1]["splats"]
    # the file carries the source's cameras (training and test): a folder output gets them as cameras.json
    assert main(["decompress", str(out), "-o", str(tmp_path / "back")]) == 0
    cams = json.loads((tmp_path / "back" / "cameras.json").read_text())
    names = sorted(p.stem for p in (example / "data" / "images").iterdir())
    assert sorted(c["img_name"] for c in cams) == names
    capsys.readouterr()
    assert main(["evaluate", "-q", "-m", str(example / "model"), "-s", str(example / "data"), "--no-lpips",
                 "--compressed", str(out), "--compress-report", str(report)]) == 0
    table = capsys.readouterr().out
    for column in ("PSNR", "SSIM", "LPIPS", "size", "compression factor", "splats", "render ms", "runtime"):
        assert column in table
    # self-referenced compaction only, no source
    assert main(["compress", "-q", "-m", str(example / "model"), "-o", str(tmp_path / "b.splatpress"),
                 "--no-cull"]) == 0
