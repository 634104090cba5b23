"""What the camera-file readers share: one-line errors, checked JSON numbers and matrices, exact rotations.

Every reader of this package (:mod:`~splatpress.io.cameras_json`, :mod:`~splatpress.io.colmap`,
:mod:`~splatpress.io.transforms_json`) reports a malformed input as :class:`~splatpress.errors.InputError` with
the one line ``"<path>: <problem>"`` that :func:`fail` builds, and validates numbers and matrices with the
helpers here, so no parser exception (``struct.error``, ``KeyError``, ``json.JSONDecodeError``, …) escapes.
"""

from __future__ import annotations

import json
import math
import os
from collections.abc import Sequence
from decimal import Decimal
from fractions import Fraction
from pathlib import Path
from typing import Any

import numpy as np

from splatpress.errors import InputError

PathLike = str | os.PathLike[str]

# A camera rotation read from a file must be orthonormal to this tolerance (max |RᵀR − I|).
ROTATION_TOLERANCE = 1e-4


def fail(path: PathLike, problem: str) -> InputError:
    """The one-line error for ``path``."""
    return InputError(f"{path}: {' '.join(str(problem).split())}")



def translation_of(R: np.ndarray, center: Sequence[float | Fraction | int]) -> np.ndarray:
    """``t = −R·C`` computed exactly and rounded once to float64 (correctly rounded, reproducible anywhere).

    ``center`` may hold floats, ints or exact :class:`~fractions.Fraction` values (a cameras.json position is
    read exactly, digit for digit).
    """
    exact = [Fraction(value) for value in center]
    return np.array([float(-sum(Fraction(float(R[i, j])) * exact[j] for j in range(3))) for i in range(3)])



def check_rotation(path: PathLike, what: str, R: np.ndarray) -> None:
    """Reject a matrix that is not a proper rotation (non-finite, scaled, sheared or mirrored)."""
    if not np.all(np.isfinite(R)):
        raise fail(path, f"{what}: rotation has non-finite entries")
    error = float(np.max(np.abs(R.T @ R - np.eye(3))))
    if error > ROTATION_TOLERANCE:
        raise fail(path, f"{what}: rotation is not orthonormal (max |RᵀR − I| = {error:.2g})")
    if np.linalg.det(R) < 0:
        raise fail(path, f"{what}: rotation is a reflection (determinant < 0)")


def nearest_rotation(M: np.ndarray) -> np.ndarray:
    """The rotation closest to ``M`` in the Frobenius norm (polar decomposition, ``U·Vᵀ`` of its SVD)."""
    u, _, vt = np.linalg.svd(M)
    return u @ vt


def quat_to_rotation(q: Sequence[float]) -> np.ndarray:
    """Rotation matrix of the unit quaternion (w, x, y, z) (COLMAP's ``qvec2rotmat``)."""
    w, x, y, z = q
    return np.array([
        [1 - 2 * y * y - 2 * z * z, 2 * x * y - 2 * w * z, 2 * z * x + 2 * w * y],
        [2 * x * y + 2 * w * z, 1 - 2 * x * x - 2 * z * z, 2 * y * z - 2 * w * x],
        [2 * z * x - 2 * w * y, 2 * y * z + 2 * w * x, 1 - 2 * x * x - 2 * y * y],
    ])


def name_without_extension(name: str) -> str:
    """An image's name as the reference writes it in cameras.json: the file name without its extension."""
    return Path(name).stem



def parse_number(path: PathLike, where: str, value: Any) -> float:
    if isinstance(value, bool) or not isinstance(value, int | float | Decimal):
        raise fail(path, f"{where} must be a number, got {type(value).__name__}")
    value = float(value)
    if not math.isfinite(value):
        raise fail(path, f"{where} must be finite, got {value}")
    return value


def parse_positive_int(path: PathLike, where: str, value: Any) -> int:
    number = parse_number(path, where, value)
    if number <= 0 or number != int(number):
        raise fail(path, f"{where} must be a positive integer, got {value}")
    return int(number)


def is_list_of_lists(value: Any) -> bool:
    return isinstance(value, list) and all(isinstance(row, list) for row in value)


def parse_matrix(path: PathLike, where: str, value: Any, rows: int, cols: int | None = None) -> np.ndarray:
    """A list (cols None) or list of lists of numbers of the given shape, as float64."""
    shape = (rows,) if cols is None else (rows, cols)
    text = "×".join(map(str, shape))
    leaves = value if cols is None else [x for row in value for x in row] if is_list_of_lists(value) else None
    if not isinstance(leaves, list) or not all(
            isinstance(x, int | float | Decimal) and not isinstance(x, bool) for x in leaves):
        raise fail(path, f"{where} must be a {text} array of numbers")
    try:
        array = np.array(value, dtype=np.float64)
    except (TypeError, ValueError, OverflowError):
        raise fail(path, f"{where} must be a {text} array of numbers") from None
    if array.shape != shape:
        raise fail(path, f"{where} must have shape {text}, got {'×'.join(map(str, array.shape))}")
    if not np.all(np.isfinite(array)):
        raise fail(path, f"{where} has non-finite entries")
    return array


def exact_fraction(value: int | Decimal, approx: float) -> Fraction:
    """The exact value of a JSON number (``approx`` where it has an absurd exponent or length)."""
    if isinstance(value, Decimal):
        sign, digits, exponent = value.as_tuple()
        if not isinstance(exponent, int) or abs(exponent) > 1000 or len(digits) > 1000:
            return Fraction(approx)
    return Fraction(value)


def parse_json(path: PathLike, data: bytes, exact: bool = False) -> Any:
    """``data`` parsed as JSON (errors name ``path``); with ``exact`` non-integer numbers are Decimal."""
    try:
        return json.loads(data.decode("utf-8"), parse_float=Decimal if exact else float)
    except UnicodeDecodeError:
        raise fail(path, "not valid JSON (not UTF-8 text)") from None
    except (json.JSONDecodeError, RecursionError) as error:
        raise fail(path, f"not valid JSON ({error})") from None
    except ArithmeticError:  # decimal.InvalidOperation: an exponent beyond Decimal's range, such as 1e99999999999
        raise fail(path, "not valid JSON (a number out of range)") from None


def read_input(path: PathLike, expected: str) -> bytes:
    """The bytes of the input file ``path``, or an :class:`InputError` naming it: missing, a directory where
    ``expected`` (such as "a JSON file") was wanted, or unreadable."""
    try:
        with open(path, "rb") as handle:
            return handle.read()
    except FileNotFoundError:
        raise fail(path, "file not found") from None
    except IsADirectoryError:
        raise fail(path, f"is a directory, expected {expected}") from None
    except OSError as error:
        raise fail(path, f"cannot read: {error.strerror or error}") from None


def load_json(path: PathLike, exact: bool = False) -> Any:
    """The parsed JSON file; with ``exact`` its non-integer numbers are :class:`~decimal.Decimal`."""
    return parse_json(path, read_input(path, "a JSON file"), exact)
