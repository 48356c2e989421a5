"""``gcs report`` and ``gcs formation --plot``: what the figures show, and every bad input
answered with one line and exit status 2.

The figures are drawn from real fast-time runs of ``missions/short.yaml`` (two mission goals, a
cylinder; about a second each): one plain ``gcs simulate --log``, one with a live goal set in
flight. Assertions are on the drawn artists (legend labels, lines, markers) and, for the
formation plots, on the pixels of the PNG.
"""

from __future__ import annotations

import json
import math
import os
from pathlib import Path

import numpy as np
import pytest
from matplotlib.backends.backend_agg import FigureCanvasAgg
from matplotlib.figure import Figure
from matplotlib.image import imread

from gcs.app.fastsim.run import SimOptions, simulate
from gcs.cli.figures import formation_figure, plot_formation, report_figures
from gcs.cli.figures.timeseries import wall_distance_series
from gcs.cli.figures.topview import goal_legs
from gcs.cli.main import main
from gcs.flight.steplog import read_log
from gcs.formation.shapes import formation
from gcs.mission import load_mission

ROOT = Path(__file__).resolve().parents[2]
SHORT = ROOT / "missions" / "short.yaml"
LIVE_GOAL = (2.0, 4.0, 1.0)  # set at t = 14 s, while the second mission goal is flown
FIGS = ("fig9_formation_error.png", "fig10_min_separation.png",
        "fig11_min_obstacle_distance.png", "fig7_trajectories.png")


@pytest.fixture(scope="module")
def short_log(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """``gcs simulate --mission missions/short.yaml --log L``, in-process."""
    log = tmp_path_factory.mktemp("short") / "log.jsonl"
    assert main(["simulate", "--mission", str(SHORT), "--log", str(log), "-q"]) == 0
    return log


@pytest.fixture(scope="module")
def live_log(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """The same mission with a live goal at t = 14 s (fast time)."""
    log = tmp_path_factory.mktemp("live") / "log.jsonl"
    res = simulate(load_mission(SHORT), SimOptions(log_path=log, goal_changes={14.0: LIVE_GOAL}))
    assert res.summary.as_dict()["live_goals"][0]["accepted"]
    return log


def _legend_labels(fig: Figure) -> list[str]:
    return [t.get_text() for leg in fig.legends for t in leg.get_texts()]


def _fail(argv: list[str], capsys: pytest.CaptureFixture[str]) -> str:
    """Run ``gcs`` with ``argv``; it must exit 2 with one ``gcs: ...`` line on stderr."""
    assert main(argv) == 2
    err = capsys.readouterr().err
    assert err.startswith("gcs: ") and err.count("\n") == 1, err
    assert "Traceback" not in err
    return err


# ----- gcs formation --plot ------------------------------------------------------------------

_BLUE = np.array([31, 119, 180]) / 255.0  # tab:blue, the slots' colour


@pytest.mark.parametrize("shape", ["arrow", "wedge", "line", "column", "grid", "circle"])
def test_formation_plot_shows_every_slot(shape: str, tmp_path: Path) -> None:
    slots = formation(shape, 7, math.radians(90.0), 0.6)
    png = tmp_path / f"{shape}.png"
    plot_formation(slots, png, shape, heading_rad=math.radians(90.0))
    img = imread(png)[:, :, :3]
    # The dots really are in the picture: each covers ~14 pt (~21 px at 110 dpi) across.
    blue = np.abs(img - _BLUE).max(axis=2) < 0.05
    assert blue.sum() > 7 * 150, f"{shape}: {blue.sum()} slot pixels"

    fig = formation_figure(slots, shape, heading_rad=math.radians(90.0))
    canvas = FigureCanvasAgg(fig)
    canvas.draw()
    ax = fig.axes[0]
    (x0, x1), (y0, y1) = ax.get_xlim(), ax.get_ylim()
    assert x1 - x0 >= 1.2 and y1 - y0 >= 1.2  # both extents at least two spacings
    assert ((slots[:, 0] > x0) & (slots[:, 0] < x1) & (slots[:, 1] > y0)
            & (slots[:, 1] < y1)).all()
    box = ax.get_window_extent()
    assert box.height > 50 and box.width > 50  # the axes did not collapse
    # Equal scale: a metre is as many pixels across as up.
    sx = box.width / (x1 - x0)
    sy = box.height / (y1 - y0)
    assert sx == pytest.approx(sy, rel=0.02)
    buf = np.asarray(canvas.buffer_rgba())[:, :, :3] / 255.0
    height = buf.shape[0]
    for k, (x, y, _) in enumerate(slots):
        px, py = ax.transData.transform((x, y))
        r, c = round(height - py), round(px)
        patch = buf[r - 6:r + 7, c - 6:c + 7]
        assert (np.abs(patch - _BLUE).max(axis=2) < 0.05).sum() > 20, f"{shape}: slot {k}"
    assert ax.get_xlabel().endswith("(m)") and ax.get_ylabel().endswith("(m)")
    numbers = {t.get_text() for t in ax.texts}
    assert {str(k) for k in range(7)} <= numbers
    assert any("heading 90 deg" in s for s in _legend_labels(fig))


def test_formation_plot_of_one_slot_has_an_extent(tmp_path: Path) -> None:
    fig = formation_figure(formation("line", 1, 0.0, 0.6), "one")
    ax = fig.axes[0]
    assert ax.get_xlim()[1] - ax.get_xlim()[0] > 0.5
    assert ax.get_ylim()[1] - ax.get_ylim()[0] > 0.5


# ----- gcs report: the figures ----------------------------------------------------------------

def test_report_writes_the_four_figures(short_log: Path, tmp_path: Path,
                                        capsys: pytest.CaptureFixture[str]) -> None:
    out = tmp_path / "a" / "b"  # missing folders are created
    assert main(["report", str(short_log), "--out", str(out)]) == 0
    cap = capsys.readouterr()
    assert cap.out.splitlines() == [f"wrote {out / n}" for n in FIGS]
    assert cap.err == ""
    assert all(imread(out / n).shape[0] > 300 for n in FIGS)


def test_the_log_header_carries_the_safety_margins(short_log: Path) -> None:
    safety = read_log(short_log).header["safety"]
    assert safety == {"filter": True, "min_separation_m": 0.2, "obstacle_margin_m": 0.1,
                      "wall_margin_m": 0.1}


def test_fig10_explains_its_lines_and_keeps_the_legend_off_the_data(short_log: Path) -> None:
    fig = report_figures(read_log(short_log))["fig10_min_separation.png"]
    labels = _legend_labels(fig)
    assert "safety margin 0.20 m (safety.min_separation_m)" in labels
    assert any(s.startswith("min separation") and "lowest" in s for s in labels)
    assert "goal reached" in labels
    assert "take-off / landing (no formation control)" in labels
    FigureCanvasAgg(fig).draw()
    ax_box = fig.axes[0].get_window_extent()
    for leg in fig.legends:
        assert not leg.get_window_extent().overlaps(ax_box)


def test_fig11_plots_walls_and_obstacles_against_their_margins(short_log: Path) -> None:
    log = read_log(short_log)
    fig = report_figures(log)["fig11_min_obstacle_distance.png"]
    ax = fig.axes[0]
    labels = _legend_labels(fig)
    wall = [ln for ln in ax.lines if ln.get_label().startswith("min distance to a wall")]
    obst = [ln for ln in ax.lines if ln.get_label().startswith("min distance to an obstacle")]
    assert len(wall) == 1 and len(obst) == 1
    # Both margins are 0.1 m in short.yaml: one line, named after both keys.
    assert "safety margin 0.10 m (safety.obstacle_margin_m = safety.wall_margin_m)" in labels
    _, d = wall_distance_series(log)
    assert np.nanmin(d) == pytest.approx(np.nanmin(wall[0].get_ydata()))
    # The wall distance is the nearest wall or the ceiling (2 m; flight altitude 1 m).
    assert 0.1 < np.nanmin(d) <= 1.0
    FigureCanvasAgg(fig).draw()
    for leg in fig.legends:
        assert not leg.get_window_extent().overlaps(ax.get_window_extent())


def test_fig11_draws_each_margin_when_they_differ(short_log: Path) -> None:
    log = read_log(short_log)
    log.header["safety"] = {**log.header["safety"], "wall_margin_m": 0.15}
    labels = _legend_labels(report_figures(log)["fig11_min_obstacle_distance.png"])
    assert "safety margin 0.10 m (safety.obstacle_margin_m)" in labels
    assert "safety margin 0.15 m (safety.wall_margin_m)" in labels


def test_fig7_shows_starts_snapshots_walls_and_goals(short_log: Path) -> None:
    log = read_log(short_log)
    fig = report_figures(log)["fig7_trajectories.png"]
    ax = fig.axes[0]
    labels = _legend_labels(fig)
    for want in ("walls (arena)", "obstacle", "start (one per vehicle)",
                 "formation snapshot (time in s)", "mission goal (reached)",
                 "wall margin 0.10 m (safety.wall_margin_m)"):
        assert want in labels
    assert not any("live goal" in s for s in labels)
    # One start marker per vehicle, at its first logged position.
    starts = [ln for ln in ax.lines if ln.get_marker() == "s" and len(ln.get_xdata()) == 1]
    assert len(starts) == 4
    firsts = {tuple(np.round(p[:2], 3)) for p in log.steps[0]["positions"]}
    assert {(round(ln.get_xdata()[0], 3), round(ln.get_ydata()[0], 3)) for ln in starts} == firsts
    # Snapshots: after take-off, at the goal change, at the end; each with its time.
    times = [t.get_text() for t in ax.texts if t.get_text().startswith("t = ")]
    assert len(times) == 3
    assert [t.get_text() for t in ax.texts if t.get_text().startswith("goal ")] == [
        "goal 1", "goal 2"]


def test_fig7_draws_the_live_goal(live_log: Path) -> None:
    log = read_log(live_log)
    legs = goal_legs(log)
    assert [leg.live for leg in legs] == [False, False, True]
    assert legs[2].goal == LIVE_GOAL and legs[2].t_s == pytest.approx(14.0, abs=0.06)
    fig = report_figures(log)["fig7_trajectories.png"]
    ax = fig.axes[0]
    labels = _legend_labels(fig)
    assert "live goal (set by an operator in flight)" in labels
    # Goal 2 was replaced by the live goal before it was reached.
    assert "mission goal (not reached: skipped or replaced)" in labels
    live = [ln for ln in ax.lines if ln.get_label().startswith("live goal")]
    assert len(live) == 1
    assert (live[0].get_xdata()[0], live[0].get_ydata()[0]) == LIVE_GOAL[:2]
    assert any(t.get_text() == "live goal 1\nset at t = 14.0 s" for t in ax.texts)
    # One snapshot per goal change (3) and the end.
    assert len([t for t in ax.texts if t.get_text().startswith("t = ")]) == 4
    # The time plots mark when it was set.
    assert "live goal set (operator)" in _legend_labels(
        report_figures(log)["fig10_min_separation.png"])


def test_a_log_without_margins_says_so(short_log: Path) -> None:
    log = read_log(short_log)
    del log.header["safety"]  # as logs written before the header carried it
    figs = report_figures(log)
    for name in ("fig10_min_separation.png", "fig11_min_obstacle_distance.png"):
        labels = _legend_labels(figs[name])
        assert not any(s.startswith("safety margin") for s in labels)
        assert any(s.startswith("no safety margins in this log") for s in labels)


# ----- gcs report: bad input -----------------------------------------------------------------

def test_a_tlog_is_named_for_what_it_is(tmp_path: Path,
                                        capsys: pytest.CaptureFixture[str]) -> None:
    tlog = tmp_path / "flight.tlog"
    # What a .tlog holds: 8-byte timestamps, then MAVLink 2 frames (0xFD ...).
    tlog.write_bytes(bytes.fromhex("0005b6fd1c00000101") * 40)
    err = _fail(["report", str(tlog), "--out", str(tmp_path / "o")], capsys)
    assert "not a flight log" in err and "gcs start --log" in err
    assert "MAVLink telemetry" in err and "MAVProxy" in err
    assert "codec" not in err


def test_another_binary_file_is_not_a_log(tmp_path: Path,
                                          capsys: pytest.CaptureFixture[str]) -> None:
    f = tmp_path / "picture.jsonl"
    f.write_bytes(b"\x89PNG\r\n\x1a\n\xb6\xff\x00")
    err = _fail(["report", str(f), "--out", str(tmp_path / "o")], capsys)
    assert "not a flight log" in err and "pass the file given to --log" in err


def test_an_empty_file(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    f = tmp_path / "empty.jsonl"
    f.write_bytes(b"")
    assert "is empty" in _fail(["report", str(f), "--out", str(tmp_path / "o")], capsys)


def test_a_missing_file(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    err = _fail(["report", str(tmp_path / "nope.jsonl"), "--out", str(tmp_path / "o")], capsys)
    assert "no such log file" in err and "gcs simulate --log" in err


def test_a_folder_as_the_log(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    err = _fail(["report", str(tmp_path), "--out", str(tmp_path / "o")], capsys)
    assert "is a folder, not a step log" in err


def test_a_log_with_no_steps(short_log: Path, tmp_path: Path,
                             capsys: pytest.CaptureFixture[str]) -> None:
    f = tmp_path / "header.jsonl"
    f.write_text(short_log.read_text(encoding="utf-8").splitlines()[0] + "\n", encoding="utf-8")
    err = _fail(["report", str(f), "--out", str(tmp_path / "o")], capsys)
    assert "no control steps" in err
    assert not (tmp_path / "o").exists()


def test_a_truncated_last_line_keeps_the_rest(short_log: Path, tmp_path: Path,
                                              capsys: pytest.CaptureFixture[str]) -> None:
    lines = short_log.read_bytes().splitlines(keepends=True)
    f = tmp_path / "cut.jsonl"
    f.write_bytes(b"".join(lines[:-1]) + lines[-1][: len(lines[-1]) // 2])
    out = tmp_path / "o"
    assert main(["report", str(f), "--out", str(out)]) == 0
    err = capsys.readouterr().err
    steps = sum(json.loads(raw).get("type") == "step" for raw in lines[:-1])
    assert err == (f"gcs: {f}: skipped 1 unreadable line (line {len(lines)}: cut short?); "
                   f"drawing the {steps} steps read\n")
    assert all((out / n).is_file() for n in FIGS)


def test_out_is_a_file(short_log: Path, tmp_path: Path,
                       capsys: pytest.CaptureFixture[str]) -> None:
    f = tmp_path / "taken"
    f.write_text("x")
    err = _fail(["report", str(short_log), "--out", str(f)], capsys)
    assert f"--out {f} is a file, not a folder" in err


def test_out_cannot_be_created(short_log: Path, tmp_path: Path,
                               capsys: pytest.CaptureFixture[str]) -> None:
    f = tmp_path / "taken"
    f.write_text("x")
    err = _fail(["report", str(short_log), "--out", str(f / "sub")], capsys)
    assert f"cannot create the folder --out {f / 'sub'}" in err
    assert "pass a folder you can write to" in err


@pytest.mark.skipif(os.geteuid() == 0, reason="root writes into read-only folders")
def test_out_is_unwritable(short_log: Path, tmp_path: Path,
                           capsys: pytest.CaptureFixture[str]) -> None:
    ro = tmp_path / "ro"
    ro.mkdir()
    ro.chmod(0o500)
    try:
        err = _fail(["report", str(short_log), "--out", str(ro)], capsys)
    finally:
        ro.chmod(0o700)
    assert f"cannot write {ro / FIGS[0]}" in err and "Permission denied" in err


def test_a_damaged_record_is_one_line(short_log: Path, tmp_path: Path,
                                      capsys: pytest.CaptureFixture[str]) -> None:
    lines = short_log.read_text(encoding="utf-8").splitlines()
    step = json.loads(lines[5])
    del step["positions"]
    f = tmp_path / "damaged.jsonl"
    f.write_text("\n".join([*lines[:5], json.dumps(step), *lines[6:]]) + "\n", encoding="utf-8")
    err = _fail(["report", str(f), "--out", str(tmp_path / "o")], capsys)
    assert "a record lacks what" in err and "KeyError: 'positions'" in err
