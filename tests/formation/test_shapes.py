"""Formation shapes, Eq. (2): centred, closest pair exactly d, rotation by alpha, arrow-ness."""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from scipy.spatial.distance import pdist

from gcs.formation.shapes import SHAPES, formation, rotation_z


@settings(max_examples=300, deadline=None)
@given(
    shape=st.sampled_from(sorted(SHAPES)),
    n=st.integers(1, 60),
    alpha=st.floats(-math.pi, math.pi),
    d=st.floats(0.05, 5.0),
)
def test_shape_invariants(shape: str, n: int, alpha: float, d: float) -> None:
    f = formation(shape, n, alpha, d)
    assert f.shape == (n, 3)
    assert np.all(np.isfinite(f))
    assert np.allclose(f[:, 2], 0.0)
    assert np.allclose(f.mean(axis=0), 0.0, atol=1e-9 * max(1.0, d * n))
    if n >= 2:
        assert pdist(f).min() == pytest.approx(d, rel=1e-9)
    # Rotating the heading rotates the shape.
    f0 = formation(shape, n, 0.0, d)
    assert np.allclose(f, f0 @ rotation_z(alpha).T, atol=1e-9 * max(1.0, d * n))


@pytest.mark.parametrize("n", range(3, 51))
def test_arrow_reads_as_arrow(n: int) -> None:
    """Pointing along alpha: a unique tip in front, arms swept back on both sides, symmetric
    about the axis, and a shaft of slots on the axis behind the tip from N = 4."""
    d = 0.6
    f = formation("arrow", n, 0.0, d)
    x, y = f[:, 0], f[:, 1]
    tip = int(np.argmax(x))
    assert np.sum(np.isclose(x, x[tip])) == 1
    assert abs(y[tip]) < 1e-9
    assert np.sum(y > 1e-9) >= 1 and np.sum(y < -1e-9) >= 1
    # Mirror symmetry about the axis.
    mirrored = np.column_stack([x, -y])
    for p in mirrored:
        assert np.min(np.linalg.norm(f[:, :2] - p, axis=1)) < 1e-9
    on_axis = np.isclose(y, 0.0)
    if n >= 4:
        assert on_axis.sum() >= 2  # tip + shaft
    # Arms and shaft grow together: neither dominates (it stays an arrow, not a line).
    left = int(np.sum(y > 1e-9))
    shaft = int(on_axis.sum()) - 1
    assert left >= 1 and shaft <= left + 3


def test_arrow_heading() -> None:
    f = formation("arrow", 7, math.pi / 4, 0.6)
    tip = f[np.argmax(f @ np.array([1.0, 1.0, 0.0]))]
    assert math.atan2(tip[1], tip[0]) == pytest.approx(math.pi / 4, abs=1e-9)


@pytest.mark.parametrize("bad", [("hexagon", 7, 0.6), ("arrow", -1, 0.6), ("arrow", 7, 0.0)])
def test_bad_arguments(bad: tuple[str, int, float]) -> None:
    shape, n, d = bad
    with pytest.raises(ValueError):
        formation(shape, n, 0.0, d)


def test_cli_plot(tmp_path) -> None:
    from gcs.cli.main import main

    out = tmp_path / "arrow7.png"
    assert main(["formation", "--shape", "arrow", "-n", "7", "--plot", str(out)]) == 0
    assert out.stat().st_size > 5000
