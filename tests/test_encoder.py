"""The encoder of thesis 8.4 end to end on the generated example: the steps, the report, the bytes, determinism."""

from __future__ import annotations

import json
import math
from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest

from splatpress.app.example import example_scene, make_example
from splatpress.cli import main
from splatpress.codec import decode, decode_classes, encode_scene
from splatpress.codec.params import CodecParams
from splatpress.codec.quantize import quantize, round_trip
from splatpress.codec.scene_codec import splat_classes
from splatpress.encoder import EncoderSettings, compress_scene
from splatpress.evaluate.views import evaluate_scene
from splatpress.io.dataset import load_dataset
from splatpress.io.model_folder import load_model
from splatpress.io.ply import read_ply
from splatpress.render import render
from splatpress.scene import GaussianScene
from splatpress.stages.observations import importance, observe
from splatpress.stages.sh_fit import compact


@pytest.fixture(scope="module")
def example(tmp_path_factory: pytest.TempPathFactory) -> Path:
    out = tmp_path_factory.mktemp("encoder")
    return make_example(out, num_splats=3000, num_views=12, width=96, height=72, show_progress=False)


def _logit(a: float) -> float:
    return math.log(a / (1.0 - a))


def test_round_trip_is_eq_8_2_worked_by_hand() -> None:
    """q(x) = ⌊½ + x·PF⌋ and x̂ = (q + b)/PF (Eq. 8.2) at PFs chosen to work by hand (the defaults but for opacity
    128, DC 64 and AC 48), each value worked out by hand; the lighting coefficients chosen so that their YCoCg
    (Y = ¼r + ½g + ¼b, Co = ½r − ½b, Cg = −¼r + ½g − ¼b) is plain."""
    params = CodecParams(opacity_pf=128.0, dc_pf=64.0, ac_pf=48.0)
    assert (params.scale_pf, params.opacity_pf, params.opacity_boost, params.rotation_pf, params.dc_pf,
            params.ac_pf, params.colour_space) == (16, 128, 0, 64, 64, 48, "ycocg")
    log_scales = [[0.1, -0.1, 0.03125], [-0.03125, 2.0, -1.97], [0.09375, -0.09375, 0.7], [-5.0, 0.0, 1.0]]
    # 16x + ½ = 2.1 → 2; −1.1 → −2; 1 (a tie rounds up) → 1; 0 → 0; 32.5 → 32; −31.02 → −32; 2 → 2; −1 → −1;
    # 11.7 → 11; −79.5 → −80; ½ → 0; 16.5 → 16
    want_scales = np.array([[2, -2, 1], [0, 32, -32], [2, -1, 11], [-80, 0, 16]]) / 16
    logits = [0.0, _logit(0.3), -20.0, 20.0]
    # 128α + ½ = 64.5 → 64; 38.9 → 38; ½ + 2.6·10⁻⁷ → 0 (α̂ = 0 kept at 2⁻²⁴); 128.5 − 2.6·10⁻⁷ → 128 (α̂ = 1, kept at
    # 1 − 2⁻²⁴)
    want_alpha = [0.5, 38 / 128, 2.0**-24, 1 - 2.0**-24]
    quats = [[-2.0, 2.0, -2.0, 2.0], [1.0, 0.0, 0.0, 0.0], [0.6, 0.8, 0.0, 0.0], [0.0, 0.0, 0.0, -1.0]]
    # (w, x, y, z) made unit and w ≥ 0: (½, −½, ½, −½) → 64x + ½ = −31.5 → −32, 32.5 → 32, −31.5 → −32, w = √(1 − ¾);
    # x = 0.8: 51.7 → 51, w = √(1 − (51/64)²); w = 0 is kept, z = −1: −63.5 → −64
    want_quats = [[0.5, -0.5, 0.5, -0.5], [1.0, 0.0, 0.0, 0.0], [math.sqrt(1 - (51 / 64) ** 2), 51 / 64, 0.0, 0.0],
                  [0.0, 0.0, 0.0, -1.0]]
    sh = np.zeros((4, 4, 3))
    sh[:, 0] = [[0.5, 0.5, 0.5], [1.0, 0.0, -1.0], [0.1, 0.3, 0.2], [0.0, 0.0, 0.0]]
    # YCoCg (½, 0, 0): 64·½ + ½ → 32; (0, 1, 0): 64.5 → 64; (0.225, −0.05, 0.075): 14.9 → 14, −2.7 → −3, 5.3 → 5
    ycocg = np.array([[32, 0, 0], [0, 64, 0], [14, -3, 5], [0, 0, 0]]) / 64
    want_dc = np.stack([ycocg[:, 0] - ycocg[:, 2] + ycocg[:, 1], ycocg[:, 0] + ycocg[:, 2],
                        ycocg[:, 0] - ycocg[:, 2] - ycocg[:, 1]], axis=1)
    sh[0, 1:] = np.array([0.01, 0.0105, -0.0105])[:, None]  # grey: Y = the value, 48Y + ½ = 0.98, 1.004, −0.004
    sh[1, 1:] = np.array([0.25, 0.0, -0.25])[:, None]  # 12.5 → 12, ½ → 0, −11.5 → −12
    sh[2, 1] = [0.1, 0.0, -0.1]  # Y = 0, Co = 0.1: 5.3 → 5, Cg = 0
    f = np.float32
    want_ac = np.zeros((4, 3, 3), np.float32)
    want_ac[0, :, :] = np.array([0.0, f(1) / f(48), -f(1) / f(48)], np.float32)[:, None]
    want_ac[1, :, :] = np.array([0.25, 0.0, -0.25], np.float32)[:, None]
    want_ac[2, 0] = [f(5) / f(48), 0.0, -(f(5) / f(48))]
    means = np.arange(12, dtype=np.float64).reshape(4, 3) * 0.37
    scene = GaussianScene(means, log_scales, quats, logits, sh)
    out = round_trip(scene, params, ("scale", "opacity", "rotation", "dc", "ac"))
    np.testing.assert_array_equal(out.means, scene.means)
    np.testing.assert_array_equal(out.log_scales, want_scales.astype(np.float32))
    np.testing.assert_allclose(out.opacity_logits, [_logit(a) for a in want_alpha], rtol=1e-6, atol=1e-7)
    np.testing.assert_allclose(out.quats, want_quats, rtol=0, atol=1e-7)
    np.testing.assert_array_equal(out.sh[:, 0], want_dc.astype(np.float32))
    np.testing.assert_array_equal(out.sh[:, 1:], want_ac)


def test_lighting_pf_follows_the_compaction() -> None:
    """The AC coefficients quantize at ``ac_pf`` where the encoder compacts them and at ``dense_ac_pf`` where it
    does not (the codec alone, ``--no-compact``); a caller's own values are kept."""
    from splatpress.defaults import AC_PF, DENSE_AC_PF
    from splatpress.encoder import Encoder

    params = CodecParams()
    assert params.ac_pf == AC_PF and params.dense_ac_pf == DENSE_AC_PF and DENSE_AC_PF > AC_PF
    assert params.for_lighting(True) == params and params.for_lighting(False).ac_pf == DENSE_AC_PF
    custom = CodecParams(ac_pf=30.0, dense_ac_pf=50.0)
    assert custom.for_lighting(True).ac_pf == 30.0 and custom.for_lighting(False).ac_pf == 50.0
    for compacts, want in ((True, AC_PF), (False, DENSE_AC_PF)):
        assert Encoder([], [], None, EncoderSettings(compact=compacts), progress=False).target.ac_pf == want


def test_round_trip_is_stable() -> None:
    scene = example_scene(800, seed=4)
    params = CodecParams()
    once = round_trip(scene, params, ("scale", "opacity", "rotation", "dc", "ac"))
    np.testing.assert_array_equal(once.means, scene.means)  # positions are the octree's, at serialization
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
    settings = EncoderSettings(iterations=4, final_iterations=1, dmse_max=2e-8, step_sizes=True)
    enc, report = compress_scene(model.scene, refs, test, model.cameras, settings, progress=False)
    names = [s.name for s in report.steps]
    assert names[0].startswith("input") and names[1].startswith("cull (3") and "SH compaction" in names[5]
    assert names[2].startswith("scale compensation") and names[3].startswith("colour compensation")
    assert names[-3].startswith("cull (1") and names[-2].startswith("final colour compensation")
    assert names[-1].startswith("serialize")
    # the example's model has its DC moved by N(0, 0.03) from the scene that drew the photos (make_example), so
    # both colour fits have an error to remove and are kept: refitted after the last culling, the compaction and
    # the quantization, DC quantized (the refusal is tested below, by construction)
    final = report.final_colour_compensation
    assert final["accepted"] and final["error_after"] < final["error_before"]
    # the compensation's offset is the one the fit chose on the references, applied to the culled scene
    fit = report.compensation
    assert fit["error_after"] <= fit["error_before"] and f"{fit['offset']:+.4f}" in names[2]
    assert report.steps[2].splats == report.steps[1].splats == report.steps[3].splats
    colour = report.colour_compensation
    assert colour["accepted"] and colour["error_after"] < colour["error_before"]
    # the report's numbers are the real ones: the file, the decoded scene, its quality on the test views
    last = report.steps[-1]
    assert last.bytes == len(enc.data) and last.splats == enc.decoded.num_splats < model.scene.num_splats
    decoded = decode(enc.data)
    assert decoded.num_splats == last.splats
    psnr = evaluate_scene(decoded, ds.test, use_lpips=False, progress=False).mean("psnr")
    assert psnr == pytest.approx(last.psnr, abs=1e-9)
    # the input's bytes: the codec with each splat's precision class from its contribution to the references
    weights = importance(model.scene, [cam for cam, _ in refs], progress=False)
    assert report.steps[0].bytes == len(encode_scene(model.scene, model.cameras, importance=weights).data)
    assert enc.header.precision_classes == CodecParams().precision_classes and decode_classes(enc.data).max() > 0
    assert last.bytes < report.steps[0].bytes  # culling and compaction made the codec's file smaller
    assert report.ac_zero["all"] > 0.5
    assert sum(report.class_bytes.values()) < len(enc.data)
    # which coder won each stream, as the file says
    assert report.stream_coders == {name: "context" if enc.header.context_coded(i) else "zstd"
                                    for i, (name, _, _) in enumerate(enc.header.streams)}
    assert "context" in report.stream_coders.values()
    # identical input, identical file; without the steps' sizes (the default) the same file and PSNRs, and only
    # the file's bytes are measured
    again, unsized = compress_scene(model.scene, refs, test, model.cameras, replace(settings, step_sizes=False),
                                    progress=False)
    assert again.data == enc.data
    assert [(s.name, s.splats, s.psnr) for s in unsized.steps] == [(s.name, s.splats, s.psnr) for s in report.steps]
    assert [s.bytes for s in unsized.steps] == [None] * (len(report.steps) - 1) + [len(enc.data)]


def test_final_colour_fit_is_not_kept_when_the_references_are_its_start(example: Path) -> None:
    """Without culling, the steps before the final colour fit (quantization of scale, opacity and rotation, SH
    compaction weighted by the reference cameras, quantization of the SH) do not look at the reference images: built
    here, rendered, and given as the references, they leave the fit nothing to remove, so it is not kept and the
    step changes nothing."""
    model = load_model(example / "model")
    cameras = list(model.cameras)[:6]
    settings = EncoderSettings(cull=False, step_sizes=True)
    params = settings.codec
    # no culling moves a splat, so each splat keeps the precision class of its contribution to the input
    classes = splat_classes(importance(model.scene, cameras, progress=False), params)
    start = round_trip(model.scene, params, ("scale", "opacity", "rotation"), classes)
    start, _ = compact(start, observe(start, cameras, progress=False), lam=settings.lam, alpha=settings.alpha,
                       ac_pf=params.ac_pf)
    start = round_trip(start, params, ("dc", "ac"), classes)
    refs = [(cam, np.clip(render(start, cam).rgb, 0.0, 1.0)) for cam in cameras]
    enc, report = compress_scene(model.scene, refs, refs, model.cameras, settings, progress=False)
    names = [s.name for s in report.steps]
    assert names[-2].startswith("final colour compensation") and "not kept" in names[-2]
    final = report.final_colour_compensation
    assert not final["accepted"] and final["iterations"] == 0 and final["error_after"] == final["error_before"]
    assert report.steps[-2].psnr == report.steps[-3].psnr
    assert report.steps[-2].bytes == report.steps[-3].bytes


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
    assert all(step["bytes"] is None for step in data["steps"][:-1])  # the steps' sizes only when asked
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
    # self-referenced compaction only, no source; every step's size asked for
    sized = tmp_path / "sized.json"
    assert main(["compress", "-q", "-m", str(example / "model"), "-o", str(tmp_path / "b.splatpress"),
                 "--no-cull", "--step-sizes", "--report", str(sized)]) == 0
    steps = json.loads(sized.read_text())["steps"]
    assert all(isinstance(step["bytes"], int) and step["bytes"] > 0 for step in steps)
    assert steps[-1]["bytes"] == (tmp_path / "b.splatpress").stat().st_size
