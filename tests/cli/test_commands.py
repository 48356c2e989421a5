"""The ``gcs`` command line run in-process: output, files written and exit codes."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import pytest

from gcs.cli.main import main

ROOT = Path(__file__).resolve().parents[2]
SHORT = ROOT / "missions" / "short.yaml"

# `gcs formation -n 7`: the default arrow, heading 90 deg, closest pair 0.6 m, under its header.
ARROW_7 = """\
# slot      x_m      y_m      z_m   (world ENU axes, origin at the formation's centre)
     0    0.000    0.514    0.000
     1   -0.520    0.214    0.000
     2    0.520    0.214    0.000
     3   -1.039   -0.086    0.000
     4    1.039   -0.086    0.000
     5    0.000   -0.086    0.000
     6    0.000   -0.686    0.000
"""


def test_formation_prints_the_slots(capsys: pytest.CaptureFixture[str]) -> None:
    assert main(["formation", "-n", "7"]) == 0
    out = capsys.readouterr()
    assert out.out == ARROW_7
    assert out.err == ""


def test_formation_unknown_shape_is_one_line(capsys: pytest.CaptureFixture[str]) -> None:
    assert main(["formation", "--shape", "nope"]) == 2
    err = capsys.readouterr().err
    assert err.startswith("gcs: unknown formation shape 'nope'") and err.count("\n") == 1


@pytest.fixture(scope="module")
def short_run(tmp_path_factory: pytest.TempPathFactory) -> tuple[int, Path, Path]:
    """``gcs simulate`` on missions/short.yaml, once for the tests below: (exit, summary, log)."""
    d = tmp_path_factory.mktemp("short")
    summary, log = d / "out" / "summary.json", d / "log.jsonl"
    rc = main(["simulate", "--mission", str(SHORT), "--summary", str(summary),
               "--log", str(log), "-q"])
    return rc, summary, log


def test_simulate_writes_the_summary(short_run: tuple[int, Path, Path]) -> None:
    rc, summary_path, log_path = short_run
    assert rc == 0
    s = json.loads(summary_path.read_text(encoding="utf-8"))
    assert s["completed"] is True
    assert s["goals_reached"] == s["goals_total"] == 2
    assert s["vehicles"] == 4
    assert log_path.stat().st_size > 0


def test_report_on_the_simulated_log(short_run: tuple[int, Path, Path], tmp_path: Path,
                                     capsys: pytest.CaptureFixture[str]) -> None:
    _, _, log_path = short_run
    out = tmp_path / "figures"
    assert main(["report", str(log_path), "--out", str(out)]) == 0
    names = ["fig9_formation_error.png", "fig10_min_separation.png",
             "fig11_min_obstacle_distance.png", "fig7_trajectories.png"]
    assert capsys.readouterr().out.splitlines() == [f"wrote {out / n}" for n in names]
    assert all((out / n).stat().st_size > 0 for n in names)


@pytest.mark.parametrize("command", [["simulate", "-q"], ["start", "-q"], ["sim"],
                                     ["link"], ["status"]])
def test_a_broken_mission_is_one_line(command: list[str], tmp_path: Path,
                                      capsys: pytest.CaptureFixture[str]) -> None:
    broken = tmp_path / "broken.yaml"
    broken.write_text("vehicles: [{id: a}]\n", encoding="utf-8")  # no goals
    assert main([command[0], "--mission", str(broken), *command[1:]]) == 2
    err = capsys.readouterr().err
    assert err.startswith(f"gcs: {broken}: ") and "goals" in err
    assert err.count("\n") == 1 and "Traceback" not in err


def test_a_missing_mission_is_one_line(capsys: pytest.CaptureFixture[str]) -> None:
    assert main(["simulate", "--mission", "/no/such/mission.yaml", "-q"]) == 2
    assert capsys.readouterr().err == "gcs: /no/such/mission.yaml: no such mission file\n"


def test_link_without_a_mission_is_one_line(capsys: pytest.CaptureFixture[str]) -> None:
    assert main(["link"]) == 2
    assert capsys.readouterr().err == ("gcs: gcs link needs --mission, or --uri with one "
                                       "--vehicle ID[:SYSID] per vehicle\n")


def test_sim_options_come_with_the_subcommand(capsys: pytest.CaptureFixture[str]) -> None:
    with pytest.raises(SystemExit) as exc:
        main(["sim", "--help"])
    assert exc.value.code == 0
    out = capsys.readouterr().out
    assert out.startswith("usage: gcs sim ")
    assert "--mission" in out and "--vehicles" in out and "--gcs-port" in out
    with pytest.raises(SystemExit) as exc:
        main(["sim", "-n", "0"])
    assert exc.value.code == 2
    assert "argument --vehicles/-n: expected 1..250, got 0" in capsys.readouterr().err


HEAVY = ("zenoh", "pymavlink", "cflib", "matplotlib", "mavsdk", "scipy", "rich", "sim")


@pytest.mark.parametrize("argv", [["--help"], ["formation", "-n", "7"], ["simulate", "--help"],
                                  ["start", "--help"]])
def test_light_commands_load_no_heavy_module(argv: list[str]) -> None:
    """A fresh interpreter: the modules the test process already holds would hide an import."""
    code = ("import contextlib, io, sys\n"
            "from gcs.cli.main import main\n"
            "with contextlib.redirect_stdout(io.StringIO()), contextlib.suppress(SystemExit):\n"
            f"    main({argv!r})\n"
            f"print(sorted(m for m in {HEAVY!r} if m in sys.modules))\n")
    proc = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True,
                          cwd=ROOT, timeout=60)
    assert proc.returncode == 0, proc.stderr
    assert proc.stdout.strip() == "[]"


def test_module_entry_point_prints_user_errors_as_one_line() -> None:
    """``python -m gcs.cli.main``: the error class is the same one the runner modules raise."""
    proc = subprocess.run([sys.executable, "-m", "gcs.cli.main", "link"], capture_output=True,
                          text=True, cwd=ROOT, timeout=60)
    assert proc.returncode == 2
    assert proc.stderr.startswith("gcs: gcs link needs --mission")
    assert "Traceback" not in proc.stderr
