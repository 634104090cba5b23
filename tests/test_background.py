"""Scenes on a background: white and black, RGBA photos and masks, through cull, compress, decompress and train.

The object capture of :func:`splatpress.app.example.make_object_example` (a sphere and its ring with empty space
around it) is the generated case: its RGBA photos read on white and on black are twins of one another, so culling
either on its own background must cost the same, while culling the white twin on the wrong background (white
photos, black renders) must cost clearly more. The header flag, ``cfg_args`` and the CLI are checked on real
files.
"""

from __future__ import annotations

import json
import re
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
from PIL import Image

from splatpress.app.example import flatten_photos, make_object_example
from splatpress.app.model_ops import compress_full, cull_model, decompress_model
from splatpress.app.references import choose_background
from splatpress.background import background_rgb, is_white
from splatpress.codec import encode_scene, read_header
from splatpress.codec.files import describe, load_compressed
from splatpress.encoder import EncoderSettings, evaluation_psnr
from splatpress.io.dataset import load_dataset
from splatpress.io.model_folder import load_model, write_model
from splatpress.train import Schedule, train

WHITE, BLACK = background_rgb(True), background_rgb(False)
DMSE_MAX = 3e-8  # twice compress's default: culling removes a tenth of the object's splats or more


def _splatpress(*args: str) -> subprocess.CompletedProcess[str]:
    return subprocess.run([sys.executable, "-m", "splatpress", *args], capture_output=True, text=True, check=False)


@pytest.fixture(scope="module")
def rgba(tmp_path_factory: pytest.TempPathFactory) -> Path:
    return make_object_example(tmp_path_factory.mktemp("rgba"), "rgba", show_progress=False)


def _test_loss(model_ply: Path, culled_ply: Path, source: Path, background: np.ndarray) -> float:
    """PSNR lost by the culled scene on the source's test views, both rendered on ``background``."""
    test = load_dataset(source, resolution=1, background=background).test
    views = [(v.camera, v.image) for v in test]
    before = evaluation_psnr(load_model(model_ply).scene, views, background)
    return before - evaluation_psnr(load_model(culled_ply).scene, views, background)


def test_rgba_photos_composite_on_the_background_the_model_records(rgba: Path) -> None:
    """cfg_args white_background=True turns the same RGBA photos white where the object does not cover them."""
    model = load_model(rgba / "model")
    assert model.white_background is True
    background, why = choose_background(model, None)
    assert is_white(background) and "cfg_args" in why
    assert not is_white(choose_background(model, False)[0])
    on_white = load_dataset(rgba / "data", resolution=1, background=WHITE).train[0].image
    on_black = load_dataset(rgba / "data", resolution=1, background=BLACK).train[0].image
    first = sorted((rgba / "data" / "images").glob("*.png"))
    alpha = np.asarray(Image.open(first[1]).convert("RGBA"))[..., 3] / 255.0  # index 0 is a test view
    # on_white − on_black is the background's share, 1 − α, up to the 8-bit rounding of each
    np.testing.assert_allclose((on_white - on_black).mean(axis=2), 1.0 - alpha, atol=1.5 / 255)
    assert (alpha == 0).mean() > 0.3  # empty space around the object: the background matters


def test_culling_on_its_own_background_costs_what_its_black_twin_costs(rgba: Path, tmp_path: Path) -> None:
    source, model = rgba / "data", rgba / "model"
    white = cull_model(model, tmp_path / "white.ply", source=source, resolution=1, iterations=6, dmse_max=DMSE_MAX,
                       progress=False)
    assert white.background.startswith("white")
    black = cull_model(model, tmp_path / "black.ply", source=source, resolution=1, iterations=6, dmse_max=DMSE_MAX,
                       progress=False, white=False)
    ply = load_model(model).ply_path
    loss_white = _test_loss(ply, white.ply, source, WHITE)
    loss_black = _test_loss(ply, black.ply, source, BLACK)
    removed = [1 - r.report.final_splats / r.report.initial_splats for r in (white, black)]
    assert min(removed) > 0.1, removed
    assert loss_white <= loss_black + 0.3, (loss_white, loss_black)
    # the mishandled case: white photos (no alpha left to say so) scored against black renders
    flat = flatten_photos(source, tmp_path / "flat", WHITE)
    wrong = cull_model(ply, tmp_path / "wrong.ply", source=flat, resolution=1, iterations=6, dmse_max=DMSE_MAX,
                       progress=False)
    assert wrong.background.startswith("black")
    loss_wrong = _test_loss(ply, wrong.ply, source, WHITE)
    assert loss_wrong > loss_white + 1.0, (loss_wrong, loss_white)


def test_the_file_records_the_background_and_decompress_writes_it(rgba: Path, tmp_path: Path) -> None:
    scene = load_model(rgba / "model").scene
    black = encode_scene(scene)
    white = encode_scene(scene, white_background=True)
    assert read_header(white.data).white_background and not read_header(black.data).white_background
    diff = [i for i, (a, b) in enumerate(zip(black.data, white.data, strict=True)) if a != b]
    assert len(black.data) == len(white.data) and diff and set(diff) <= {12, 13, 14, 15, 32}  # CRC and flags
    path = tmp_path / "object.splatpress"
    path.write_bytes(white.data)
    assert re.search(r"background\s+white", describe(path))
    assert load_compressed(path).white_background
    _, ply = decompress_model(path, tmp_path / "folder")
    assert load_model(tmp_path / "folder").white_background is True
    assert "white_background=True" in (tmp_path / "folder" / "cfg_args").read_text()
    write_model(scene, tmp_path / "plain")
    assert load_model(tmp_path / "plain").white_background is False


def test_compress_follows_cfg_args_and_the_command_line(rgba: Path, tmp_path: Path) -> None:
    settings = EncoderSettings(iterations=2, final_iterations=1)
    out = tmp_path / "object.splatpress"
    encoded, report = compress_full(rgba / "model", out, source=rgba / "data", resolution=1, settings=settings,
                                    progress=False)
    assert report.settings["background"] == "white" and "cfg_args" in report.settings["background_from"]
    assert encoded.header.white_background and read_header(out.read_bytes()).white_background
    result = _splatpress("compress", "-m", str(rgba / "model"), "-s", str(rgba / "data"), "-r", "1", "-q",
                         "--iterations", "1", "--final-iterations", "0", "--no-compact", "--black-background",
                         "-o", str(tmp_path / "black.splatpress"))
    assert result.returncode == 0, result.stderr
    assert "background black (command line)" in result.stdout
    assert not read_header((tmp_path / "black.splatpress").read_bytes()).white_background
    info = _splatpress("info", str(out))
    assert info.returncode == 0 and re.search(r"background\s+white", info.stdout)


def test_cli_names_the_background_it_took_from_cfg_args(rgba: Path, tmp_path: Path) -> None:
    result = _splatpress("render", "-m", str(rgba / "model"), "-o", str(tmp_path / "renders"), "-q")
    assert result.returncode == 0, result.stderr
    assert "background white" in result.stderr and "cfg_args" in result.stderr
    first = sorted((tmp_path / "renders").glob("*.png"))[0]
    corner = np.asarray(Image.open(first))[0, 0]
    assert (corner == 255).all()  # empty space renders white
    both = _splatpress("render", "-m", str(rgba / "model"), "-o", str(tmp_path / "x"), "-w", "--black-background")
    assert both.returncode == 2 and "not allowed with" in both.stderr


def test_evaluate_scores_on_the_background_of_cfg_args(rgba: Path, tmp_path: Path) -> None:
    """``evaluate`` (and ``--compressed``) render on the background the model records, against photos on it."""
    test = [(v.camera, v.image) for v in load_dataset(rgba / "data", resolution=1, background=WHITE).test]
    scene = load_model(rgba / "model").scene
    out = tmp_path / "object.splatpress"
    out.write_bytes(encode_scene(scene, white_background=True).data)
    on_black = [(v.camera, v.image) for v in load_dataset(rgba / "data", resolution=1).test]
    for extra, expected in (([], evaluation_psnr(scene, test, WHITE)),
                            (["--black-background"], evaluation_psnr(scene, on_black))):
        report = tmp_path / "report.json"
        result = _splatpress("evaluate", "-m", str(rgba / "model"), "-s", str(rgba / "data"), "-r", "1", "-q",
                             "--no-lpips", "--json", str(report), *extra)
        assert result.returncode == 0, result.stderr
        assert json.loads(report.read_text())["mean"]["psnr"] == pytest.approx(expected, abs=1e-6)
    assert evaluation_psnr(scene, test, BLACK) < evaluation_psnr(scene, test, WHITE) - 10.0
    both = _splatpress("evaluate", "-m", str(rgba / "model"), "-s", str(rgba / "data"), "-r", "1", "-q",
                       "--no-lpips", "--compressed", str(out), "--json", str(tmp_path / "side.json"))
    assert both.returncode == 0, both.stderr
    table = json.loads((tmp_path / "side.json").read_text())["table"]
    assert table["PSNR (dB)"]["before"] == pytest.approx(evaluation_psnr(scene, test, WHITE), abs=1e-6)
    assert table["PSNR (dB)"]["after"] > 30.0


@pytest.fixture(scope="module")
def masked(tmp_path_factory: pytest.TempPathFactory) -> Path:
    return make_object_example(tmp_path_factory.mktemp("masked"), "masked", num_splats=2000, num_views=16,
                               show_progress=False)


def test_training_on_masked_photos_needs_the_masks_and_the_background(masked: Path, tmp_path: Path) -> None:
    """Trained on the masked photos on white, the object comes out; trained on the raw photos (clutter that
    changes from photo to photo), the test views of the object on white are far off."""
    import shutil

    schedule = Schedule.scaled(300)
    handled = train(masked / "data", tmp_path / "handled", resolution=1, eval_split=True, schedule=schedule,
                    progress=False, white_background=True)
    raw_source = tmp_path / "raw"
    shutil.copytree(masked / "data", raw_source, ignore=shutil.ignore_patterns("masks"))
    ignored = train(raw_source, tmp_path / "ignored", resolution=1, eval_split=True, schedule=schedule,
                    progress=False)
    test = [(v.camera, v.image) for v in load_dataset(masked / "data", resolution=1, background=WHITE).test]
    assert handled.test_psnr == pytest.approx(evaluation_psnr(handled.scene, test, WHITE), abs=1e-6)
    assert handled.test_psnr > evaluation_psnr(ignored.scene, test, WHITE) + 3.0
    cfg = (tmp_path / "handled" / "cfg_args").read_text()
    assert "white_background=True" in cfg
    # and compress picks the background up from the trained folder, and records it
    _, report = compress_full(tmp_path / "handled", tmp_path / "handled.splatpress", source=masked / "data",
                              resolution=1, settings=EncoderSettings(iterations=2, final_iterations=1),
                              progress=False)
    assert report.settings["background"] == "white"
    lost = report.steps[0].psnr - report.steps[-1].psnr
    assert report.steps[0].psnr == pytest.approx(handled.test_psnr, abs=1e-6) and lost < 1.0
    json.dumps(report.to_json())
