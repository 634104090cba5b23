"""The command line on the generated example: real files end to end, and one-line errors."""

from __future__ import annotations

import argparse
import json
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from splatpress.app.example import example_scene, make_example
from splatpress.cli import main
from splatpress.evaluate.views import evaluate_scene
from splatpress.io.dataset import load_dataset
from splatpress.io.ply import read_ply


@pytest.fixture(scope="module")
def example(tmp_path_factory: pytest.TempPathFactory) -> Path:
    out = tmp_path_factory.mktemp("example")
    return make_example(out, num_splats=4000, num_views=16, width=160, height=120, show_progress=False)


def test_example_photos_match_the_truth_through_colmap(example: Path) -> None:
    """The photos were rendered from the truth, the cameras written as COLMAP text and read back: rendering the
    truth from the read cameras must reproduce the photos to 8-bit rounding, so every convention in the chain agrees."""
    ds = load_dataset(example / "data", resolution=1, eval_split=True)
    assert len(ds.train) == 14 and len(ds.test) == 2
    truth = example_scene(4000, seed=0)
    report = evaluate_scene(truth, ds.test + ds.train[:2], use_lpips=False, progress=False)
    assert min(v.psnr for v in report.views) > 50.0


def test_info(example: Path, capsys: pytest.CaptureFixture[str]) -> None:
    assert main(["info", str(example / "model")]) == 0
    out = capsys.readouterr().out
    assert "4,000" in out and "sh degree       3" in out


def test_render_from_cameras_json(example: Path, tmp_path: Path) -> None:
    assert main(["render", "-q", "-m", str(example / "model"), "-o", str(tmp_path / "r")]) == 0
    names = sorted(p.name for p in (tmp_path / "r").iterdir())
    assert names == [f"view_{i:03d}.png" for i in range(16)]


def test_render_source_split(example: Path, tmp_path: Path) -> None:
    args = ["render", "-q", "-m", str(example / "model"), "-s", str(example / "data"), "--split", "test",
            "-r", "2", "-o", str(tmp_path / "t")]
    assert main(args) == 0
    from PIL import Image

    files = sorted((tmp_path / "t").iterdir())
    assert [p.name for p in files] == ["view_000.png", "view_008.png"]
    assert Image.open(files[0]).size == (80, 60)


def test_evaluate_json(example: Path, tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    report = tmp_path / "report.json"
    args = ["evaluate", "-q", "--no-lpips", "-m", str(example / "model"), "-s", str(example / "data"),
            "--json", str(report)]
    assert main(args) == 0
    data = json.loads(report.read_text())
    assert data["mean"]["views"] == 2
    psnrs = [v["psnr"] for v in data["per_view"]]
    assert np.isclose(data["mean"]["psnr"], np.mean(psnrs))
    # the model is the truth with parameter noise: good but far from the 8-bit ceiling of the truth itself
    assert 20.0 < data["mean"]["psnr"] < 50.0
    assert 0.5 < data["mean"]["ssim"] <= 1.0
    assert "mean (2 views)" in capsys.readouterr().out


def _run(*args: str) -> subprocess.CompletedProcess[str]:
    return subprocess.run([sys.executable, "-m", "splatpress.cli", *args], capture_output=True, text=True,
                          timeout=300)


def test_bad_input_is_one_line_without_traceback(tmp_path: Path) -> None:
    bad = tmp_path / "broken.ply"
    bad.write_bytes(b"ply\nformat binary_little_endian 1.0\nelement vertex 10\nproperty float x\nend_header\n")
    for args in (["info", str(bad)],
                 ["render", "-m", str(bad), "-o", str(tmp_path / "out")],
                 ["info", str(tmp_path / "missing.ply")]):
        proc = _run(*args)
        assert proc.returncode == 2, proc.stderr
        lines = proc.stderr.strip().splitlines()
        assert len(lines) == 1 and lines[0].startswith("splatpress: error: "), proc.stderr
        assert "Traceback" not in proc.stderr
    assert not (tmp_path / "out").exists()


def test_render_without_cameras_names_the_problem(tmp_path: Path, example: Path) -> None:
    ply = next((example / "model" / "point_cloud").rglob("point_cloud.ply"))
    proc = _run("render", "-m", str(ply), "-o", str(tmp_path / "o"))
    assert proc.returncode == 2
    assert "no cameras.json" in proc.stderr


def test_cull_command(example: Path, tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    report = tmp_path / "cull.json"
    out = tmp_path / "culled"
    args = ["cull", "-q", "-m", str(example / "model"), "-s", str(example / "data"), "-r", "2", "-o", str(out),
            "--iterations", "3", "--dmse-max", "5e-10", "--json", str(report)]
    assert main(args) == 0
    data = json.loads(report.read_text())
    assert data["references"] == "source photos"
    assert len(data["iterations"]) == 3
    assert data["final_splats"] < data["initial_splats"] == 4000
    from splatpress.io.model_folder import load_model

    culled = load_model(out)
    assert culled.scene.num_splats == data["final_splats"]
    assert culled.cameras is not None and len(culled.cameras) == 16
    assert "removed" in capsys.readouterr().out
    # the written splats are the culled ones grown by the compensation's offset; without it they are not grown
    fit = data["compensation"]
    assert fit["error_after"] <= fit["error_before"]
    assert main([*args[:-2], "--no-compensate", "-o", str(tmp_path / "plain.ply")]) == 0
    plain = read_ply(tmp_path / "plain.ply")
    np.testing.assert_array_equal(culled.scene.means, plain.means)
    grown = (plain.log_scales.astype(np.float64) + fit["offset"]).astype(np.float32)
    np.testing.assert_array_equal(culled.scene.log_scales, grown)
    # then the colours: refitted, only the DC coefficients moving. The example's model has its DC moved by
    # N(0, 0.03) from the scene that drew the photos (make_example), so the fit lowers the error and is kept
    colour = data["colour_compensation"]
    np.testing.assert_array_equal(culled.scene.sh[:, 1:], plain.sh[:, 1:])
    assert colour["accepted"] and colour["error_after"] < colour["error_before"] and colour["gain_db"] > 0
    assert not np.array_equal(culled.scene.sh[:, 0], plain.sh[:, 0])


def test_cull_self_referenced_bare_ply(example: Path, tmp_path: Path) -> None:
    ply = next((example / "model" / "point_cloud").rglob("point_cloud.ply"))
    out = tmp_path / "self.ply"
    # compensation is tested with photos above; here only the self-referenced references matter
    proc = _run("cull", "-q", "-m", str(ply), "-o", str(out), "--iterations", "2", "--no-compensate")
    assert proc.returncode == 0, proc.stderr
    assert "cameras around the scene" in proc.stdout
    assert out.is_file()


def test_every_command_prints_its_help(capsys: pytest.CaptureFixture[str]) -> None:
    """``--help`` of every subcommand formats (argparse expands ``%`` in help texts, so a stray one breaks it) and
    names each of the command's options."""
    from splatpress.cli import build_parser, main

    parser = build_parser()
    sub = next(a for a in parser._actions if isinstance(a, argparse._SubParsersAction))
    assert len(sub.choices) >= 10
    for name, command in sub.choices.items():
        with pytest.raises(SystemExit) as exit_info:
            main([name, "--help"])
        assert exit_info.value.code == 0
        text = capsys.readouterr().out
        for action in command._actions:
            assert all(opt in text for opt in action.option_strings), (name, action.option_strings)
