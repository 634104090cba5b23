"""INRIA ply reading and writing: layout, bit-exact round trips, and one-line errors for bad files."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
from numpy.lib.recfunctions import repack_fields
from plyfile import PlyData, PlyElement

from splatpress.errors import InputError
from splatpress.io.ply import ply_property_names, read_ply, write_ply
from splatpress.scene import GaussianScene
from tests.conftest import require_shared

SHARED = Path(__file__).resolve().parents[1].parent / "shared" / "data"
TRAINED = SHARED / "trained_ply_unpaired" / "point_cloud.ply"


def random_scene(n: int, degree: int, seed: int = 0) -> GaussianScene:
    rng = np.random.default_rng(seed)
    m = (degree + 1) ** 2
    return GaussianScene(rng.normal(size=(n, 3)), rng.normal(size=(n, 3)), rng.normal(size=(n, 4)),
                         rng.normal(size=n), rng.normal(size=(n, m, 3)))


@pytest.mark.parametrize("degree", [0, 1, 2, 3])
def test_round_trip_is_bit_exact(tmp_path: Path, degree: int) -> None:
    scene = random_scene(257, degree, seed=degree)
    path = tmp_path / "point_cloud.ply"
    write_ply(scene, path)
    back = read_ply(path)
    assert back.sh_degree == degree
    for name in ("means", "log_scales", "quats", "opacity_logits", "sh"):
        a, b = getattr(scene, name), getattr(back, name)
        assert a.dtype == b.dtype == np.float32
        assert np.array_equal(a.view(np.uint32), b.view(np.uint32)), name
    # writing the read scene again gives the same bytes
    write_ply(back, tmp_path / "again.ply")
    assert path.read_bytes() == (tmp_path / "again.ply").read_bytes()


def test_layout_matches_the_reference_writer(tmp_path: Path) -> None:
    """Property order x y z nx ny nz f_dc f_rest opacity scale rot, float32, f_rest channel-major."""
    scene = random_scene(5, 3)
    path = tmp_path / "p.ply"
    write_ply(scene, path)
    ply = PlyData.read(str(path))
    assert ply.elements[0].name == "vertex"
    props = [(p.name, p.val_dtype) for p in ply.elements[0].properties]
    assert [p[0] for p in props] == ply_property_names(3)
    assert len(props) == 62
    assert all(np.dtype(d) == np.dtype("<f4") for _, d in props)
    assert ply.header.splitlines()[1] == "format binary_little_endian 1.0"
    v = ply["vertex"].data
    # f_rest_k for k < 15 is the R channel's AC coefficient k+1, f_rest_15 starts G
    assert v["f_rest_0"][2] == scene.sh[2, 1, 0]
    assert v["f_rest_14"][2] == scene.sh[2, 15, 0]
    assert v["f_rest_15"][2] == scene.sh[2, 1, 1]
    assert v["f_rest_44"][2] == scene.sh[2, 15, 2]
    assert np.all(v["nx"] == 0)


def test_real_trained_scene_loads() -> None:
    require_shared("trained_ply_unpaired/point_cloud.ply")
    scene = read_ply(TRAINED)
    assert scene.num_splats == 9080
    assert scene.sh_degree == 3
    raw = PlyData.read(str(TRAINED))["vertex"].data
    assert np.array_equal(scene.sh[:, 3, 1], raw["f_rest_17"])  # G channel, 3rd AC coefficient
    assert np.array_equal(scene.quats[:, 0], raw["rot_0"])


def _write_raw(path: Path, arr: np.ndarray) -> None:
    PlyData([PlyElement.describe(arr, "vertex")], text=False).write(str(path))


def _base_array(n: int = 4) -> np.ndarray:
    names = ply_property_names(0)
    arr = np.zeros(n, dtype=[(k, "<f4") for k in names])
    arr["rot_0"] = 1.0
    return arr


def test_missing_property(tmp_path: Path) -> None:
    arr = _base_array()
    keep = [n for n in arr.dtype.names if n != "opacity"]
    path = tmp_path / "m.ply"
    _write_raw(path, repack_fields(arr[keep]))
    with pytest.raises(InputError, match=r"m\.ply: missing vertex properties opacity"):
        read_ply(path)


def test_wrong_type(tmp_path: Path) -> None:
    names = ply_property_names(0)
    arr = np.zeros(3, dtype=[(k, "<i4" if k == "scale_1" else "<f4") for k in names])
    path = tmp_path / "t.ply"
    _write_raw(path, arr)
    with pytest.raises(InputError, match="scale_1' has type int32"):
        read_ply(path)


def test_bad_sh_count(tmp_path: Path) -> None:
    names = ply_property_names(0)
    names = names[:9] + [f"f_rest_{i}" for i in range(6)] + names[9:]
    arr = np.zeros(3, dtype=[(k, "<f4") for k in names])
    arr["rot_0"] = 1
    path = tmp_path / "sh.ply"
    _write_raw(path, arr)
    with pytest.raises(InputError, match="6 f_rest properties"):
        read_ply(path)


@pytest.mark.parametrize("value", [np.nan, np.inf, -np.inf])
def test_non_finite(tmp_path: Path, value: float) -> None:
    arr = _base_array()
    arr["scale_2"][3] = value
    path = tmp_path / "nan.ply"
    _write_raw(path, arr)
    with pytest.raises(InputError, match="non-finite scale value .* at splat 3"):
        read_ply(path)


def test_zero_splats(tmp_path: Path) -> None:
    path = tmp_path / "empty.ply"
    _write_raw(path, _base_array(0))
    with pytest.raises(InputError, match="zero splats"):
        read_ply(path)


def test_truncated(tmp_path: Path) -> None:
    path = tmp_path / "full.ply"
    write_ply(random_scene(100, 3), path)
    data = path.read_bytes()
    for cut in (len(data) - 1, len(data) - 248 * 50, 120, 10):
        short = tmp_path / f"cut{cut}.ply"
        short.write_bytes(data[:cut])
        with pytest.raises(InputError, match=f"cut{cut}.ply"):
            read_ply(short)


def test_not_a_ply(tmp_path: Path) -> None:
    path = tmp_path / "x.ply"
    path.write_bytes(b"hello world\n" * 10)
    with pytest.raises(InputError, match="not a readable PLY"):
        read_ply(path)
    with pytest.raises(InputError, match="no such file"):
        read_ply(tmp_path / "absent.ply")


def test_failed_write_leaves_no_file(tmp_path: Path) -> None:
    scene = random_scene(10, 1)
    scene.sh = np.zeros((10, 5, 3), np.float32)  # corrupt after construction: writing must fail cleanly
    target = tmp_path / "out.ply"
    with pytest.raises(Exception):  # noqa: B017 - any failure, as long as nothing is left behind
        write_ply(scene, target)
    assert list(tmp_path.iterdir()) == []
