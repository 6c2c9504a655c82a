"""Scenarios and the reference trajectory: shipped files load, bad files name the field,
the trajectory evaluates holds/steps/ramps and survives the file round trip."""
from __future__ import annotations

import json
import math

import numpy as np
import pytest

from mission.reference import reference_arrays, write_trajectory_file
from mission.scenario import ScenarioError, list_scenarios, load_scenario, scenario_from_dict
from t3link.trajectory import Trajectory, TrajectoryError, load_trajectory

REQUIRED = {"paper-flight-1", "paper-flight-2", "motor1", "motor2", "motor3", "motor4",
            "dual-adjacent", "upright-motor2"}


def _base(**over):
    d = {"name": "t", "airframe": "inverted", "duration": 10.0,
         "initial": {"position": [0.0, 0.0, 0.0]},
         "reference": [{"kind": "ramp", "axis": "z", "t": 1.0, "to": -1.5, "duration": 3.0}],
         "failures": [{"motor": 2, "time": 5.0, "type": "OFF"}]}
    d.update(over)
    return d


def test_shipped_scenarios_load():
    names = set(list_scenarios())
    assert REQUIRED <= names
    for n in names:
        sc = load_scenario(n)
        assert sc.name == n
        assert sc.failures, n
        assert all(f.time < sc.duration for f in sc.failures)
    pf1 = load_scenario("paper-flight-1")
    assert [(f.motor, f.time, f.type) for f in pf1.failures] == [(2, 26.0, "OFF")]
    np.testing.assert_allclose(pf1.trajectory.at(20.0).position, [0, 0, -1.5])
    assert load_scenario("upright-motor2").airframe == "upright"
    dual = load_scenario("dual-adjacent")
    assert [f.motor for f in dual.failures] == [2, 3]


def test_paper_flight_2_changes_yaw_x_z_after_failure():
    sc = load_scenario("paper-flight-2")
    tf = sc.first_failure_time
    changed = {s.axis for s in sc.trajectory.segments if s.t > tf}
    assert {"x", "z", "yaw"} <= changed


@pytest.mark.parametrize("field,value,needle", [
    ("duration", -1.0, "duration"),
    ("duration", "long", "duration"),
    ("mode", "fast", "mode"),
    ("airframe", "no-such-frame", "airframe"),
    ("seed", -3, "seed"),
    ("failures", [{"motor": 7, "time": 5.0}], "failures[0].motor"),
    ("failures", [{"motor": 2, "time": 50.0}], "failures[0].time"),
    ("failures", [{"motor": 2, "time": 5.0, "type": "SMOKE"}], "failures[0].type"),
    ("failures", [{"motor": 2}], "failures[0].time"),
    ("reference", [{"kind": "wiggle", "t": 1.0}], "reference[0].kind"),
    ("reference", [{"kind": "ramp", "axis": "z", "t": 1.0, "to": -1}], "reference[0].duration"),
    ("reference", [{"kind": "step", "axis": "q", "t": 1.0, "to": 1}], "reference[0].axis"),
    ("initial", {"position": [0, 0, -1.0]}, "initial.position[2]"),
    ("initial", {"position": [0, 0]}, "initial.position"),
    ("colour", "red", "colour"),
])
def test_bad_field_is_named(field, value, needle):
    with pytest.raises(ScenarioError) as ei:
        scenario_from_dict(_base(**{field: value}), source="bad.toml")
    assert needle in str(ei.value)
    assert "bad.toml" in str(ei.value)


def test_missing_field_and_file(tmp_path):
    d = _base()
    del d["duration"]
    with pytest.raises(ScenarioError, match="duration: missing"):
        scenario_from_dict(d)
    with pytest.raises(ScenarioError, match="scenario not found"):
        load_scenario(tmp_path / "nope.toml")
    bad = tmp_path / "broken.toml"
    bad.write_text("name = \n")
    with pytest.raises(ScenarioError, match="not valid TOML"):
        load_scenario(bad)


def test_overrides_shift_all_failures():
    sc = load_scenario("dual-adjacent").with_overrides(duration=12.0, fail_at=6.0)
    assert [f.time for f in sc.failures] == [6.0, 9.0]
    assert sc.duration == 12.0
    with pytest.raises(ScenarioError, match="before the end"):
        load_scenario("paper-flight-1").with_overrides(duration=20.0)


def test_trajectory_hold_step_ramp():
    tr = Trajectory.from_dict({"start": {"z": 0.0}, "segment": [
        {"kind": "ramp", "axis": "z", "t": 1.0, "to": -2.0, "duration": 2.0},
        {"kind": "step", "axis": "x", "t": 5.0, "to": 0.5},
        {"kind": "ramp", "axis": "yaw", "t": 6.0, "to": math.pi, "duration": 1.0},
        {"kind": "hold", "t": 10.0, "position": [1.0, 2.0, -3.0], "yaw": 0.0},
    ]})
    assert tr.at(0.5).position[2] == 0.0
    r = tr.at(2.0)
    assert r.position[2] == pytest.approx(-1.0)
    assert r.velocity[2] == pytest.approx(-1.0)  # ramp slope as feed-forward
    assert tr.at(4.0).velocity[2] == 0.0
    assert tr.at(4.99).position[0] == 0.0 and tr.at(5.0).position[0] == 0.5
    assert tr.at(6.5).yaw == pytest.approx(math.pi / 2)
    np.testing.assert_allclose(tr.at(10.0).position, [1, 2, -3])
    # the vectorised sampler agrees with the scalar one
    ts = np.linspace(0, 12, 241)
    s = tr.sample(ts)
    for i, ti in enumerate(ts):
        r = tr.at(ti)
        np.testing.assert_allclose(s[i], [*r.position, r.yaw], atol=1e-12)


def test_ramp_interrupted_starts_from_reached_value():
    tr = Trajectory.from_dict({"segment": [
        {"kind": "ramp", "axis": "x", "t": 0.0, "to": 10.0, "duration": 10.0},
        {"kind": "ramp", "axis": "x", "t": 5.0, "to": 0.0, "duration": 5.0}]})
    assert tr.at(5.0).position[0] == pytest.approx(5.0)
    assert tr.at(7.5).position[0] == pytest.approx(2.5)


def test_trajectory_file_round_trip(tmp_path):
    sc = load_scenario("paper-flight-2")
    path = write_trajectory_file(sc, tmp_path / "traj.json")
    assert json.loads(path.read_text())["format"] == "t3link-trajectory"
    back = load_trajectory(path)
    ts = np.linspace(0, sc.duration, 1001)
    np.testing.assert_allclose(back.sample(ts), sc.trajectory.sample(ts))
    cols = reference_arrays(back, ts)
    assert set(cols) == {"x_ref", "y_ref", "z_ref", "yaw_ref"}
    # TOML flavour of the same format
    toml = tmp_path / "traj.toml"
    toml.write_text('format = "t3link-trajectory"\nversion = 1\nstart = {z = -1.0}\n'
                    '[[segment]]\nkind = "step"\naxis = "y"\nt = 2.0\nto = 0.3\n')
    tt = load_trajectory(toml)
    assert tt.at(3.0).position[1] == 0.3 and tt.at(0.0).position[2] == -1.0


def test_trajectory_file_errors(tmp_path):
    with pytest.raises(TrajectoryError, match="not found"):
        load_trajectory(tmp_path / "none.json")
    bad = tmp_path / "bad.json"
    bad.write_text(json.dumps({"segment": [{"kind": "step", "axis": "x", "t": 1.0, "to": "far"}]}))
    with pytest.raises(TrajectoryError, match=r"segment\[0\]\.to"):
        load_trajectory(bad)
    bad.write_text("{not json")
    with pytest.raises(TrajectoryError, match="not valid json"):
        load_trajectory(bad)


def test_cli_bad_and_missing_scenario(tmp_path, capsys):
    from mission.cli import main
    bad = tmp_path / "bad.toml"
    bad.write_text('name = "bad"\nairframe = "inverted"\nduration = 10.0\n'
                   '[[failures]]\nmotor = 9\ntime = 5.0\n')
    assert main(["run", str(bad)]) == 2
    err = capsys.readouterr().err
    assert "failures[0].motor" in err and "bad.toml" in err
    assert main(["run", str(tmp_path / "none.toml")]) == 2
    assert "scenario not found" in capsys.readouterr().err
    assert main(["run", "paper-flight-1", "--rerun", "browser"]) == 2
    assert main(["list"]) == 0
    assert "paper-flight-2" in capsys.readouterr().out


@pytest.mark.parametrize("kw,needle", [
    ({"fail_at": float("nan")}, "fail_at: must be a finite number >= 0"),
    ({"fail_at": float("inf")}, "fail_at: must be a finite number >= 0"),
    ({"duration": float("nan")}, "duration: must be a finite number > 0"),
    ({"seed": -3}, "seed: must be an integer >= 0"),
])
def test_overrides_refuse_non_finite_and_negative(kw, needle):
    with pytest.raises(ScenarioError, match=needle):
        load_scenario("motor3").with_overrides(**kw)
