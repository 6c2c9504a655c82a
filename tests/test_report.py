"""Reports: the figures are written, are not blank, and the Markdown names the metrics and
links the figures. Data: a real truth log from sim_vehicle (open-loop hover, motor 2 fails)."""
from __future__ import annotations

import numpy as np
import pytest

from mission.metrics import ModeSwitch, compute_metrics, load_events, load_truth
from mission.report import format_summary, format_table, write_report
from mission.scenario import scenario_from_dict
from sim_vehicle.truth_log import events_path
from conftest import open_loop_truth


def png_is_not_blank(path) -> bool:
    """Decoded pixels vary: more than a few distinct colours and real spread."""
    import matplotlib.image as mpimg
    img = mpimg.imread(path)
    rgb = img[..., :3].reshape(-1, 3)
    return rgb.std() > 0.02 and len(np.unique((rgb[::97] * 255).astype(int), axis=0)) > 20


@pytest.fixture(scope="module")
def flown(tmp_path_factory):
    d = tmp_path_factory.mktemp("run")
    open_loop_truth(d / "truth.csv", 2.5, 1.5, seed=5, cut_command=True)
    sc = scenario_from_dict({"name": "synthetic", "airframe": "inverted", "duration": 2.5,
                             "description": "open-loop hover, motor 2 fails",
                             "initial": {"position": [0, 0, -1.5], "airborne": True},
                             "failures": [{"motor": 2, "time": 1.5}]})
    return d, sc, load_truth(d / "truth.csv"), load_events(events_path(d / "truth.csv"))


def test_report_files(flown):
    d, sc, truth, events = flown
    sw = [ModeSwitch(1.52, 1, (2,))]
    m = compute_metrics(truth, sc.trajectory, events, sw)
    md = write_report(d, sc, truth, m, events, sw, files=["truth.csv"])
    text = md.read_text()
    for needle in ("survived", "detection latency", "peak deviation", "altitude loss",
                   "recovery time", "yaw hold", "false alarms", "flight.png", "transition.png",
                   "motor 2"):
        assert needle in text, needle
    assert "LOST" in text  # the open-loop vehicle crashes
    for name in ("flight.png", "transition.png"):
        p = d / name
        assert p.stat().st_size > 20_000
        assert png_is_not_blank(p)


def test_blank_detector_is_honest(tmp_path):
    import matplotlib.image as mpimg
    blank = np.ones((50, 50, 3), dtype=np.float32)
    mpimg.imsave(tmp_path / "b.png", blank)
    assert not png_is_not_blank(tmp_path / "b.png")


def test_summary_and_table(flown):
    _, sc, truth, events = flown
    m = compute_metrics(truth, sc.trajectory, events, [ModeSwitch(1.53, 1, (2,))])
    s = format_summary(m, "synthetic")
    assert "30 ms" in s and "no" in s.splitlines()[1]  # latency 1.53 − 1.50 s; not survived
    tab = format_table([{"label": "a", "metrics": m}, {"label": "b", "metrics": m}])
    assert len(tab.splitlines()) == 4
    md = format_table([{"label": "a", "metrics": m}], markdown=True)
    assert md.startswith("| run |") and md.count("\n") == 2


def test_report_describes_what_was_flown_and_lists_the_figures(flown, tmp_path):
    """--fail-at moves the failure: the report says so next to the file's description, and its
    Files list names the figures written after the caller listed the folder."""
    _, sc, truth, events = flown
    moved = sc.with_overrides(fail_at=1.2)
    m = compute_metrics(truth, moved.trajectory, events, [ModeSwitch(1.51, 1, (2,))])
    text = write_report(tmp_path, moved, truth, m, events, [ModeSwitch(1.51, 1, (2,))],
                        files=["truth.csv", "metrics.json"]).read_text()
    assert "As flown: motor 2 OFF at 1.2 s (scenario file: motor 2 OFF at 1.5 s; moved by --fail-at)" in text
    files = text.split("## Files")[1]
    for name in ("flight.png", "transition.png", "report.md", "truth.csv"):
        assert f"`{name}`" in files, name


def test_figure_labels_every_row_and_shows_the_switch(flown):
    """Every panel has a `t [s]` x label; the mode switch 10 ms after the failure has its own
    markers and a legend entry giving the latency."""
    import matplotlib.pyplot as plt

    from mission.report import flight_figure
    _, sc, truth, _ = flown
    fig = flight_figure(truth, sc.trajectory, [(1.5, 2)], [ModeSwitch(1.51, 1, (2,))])
    try:
        axes = [ax for ax in fig.axes if ax.get_title()]
        assert len(axes) == 12
        assert all(ax.get_xlabel() == "t [s]" for ax in axes), [ax.get_title() for ax in axes
                                                                 if ax.get_xlabel() != "t [s]"]
        legend = " ".join(t.get_text() for lg in fig.legends for t in lg.get_texts())
        assert "10 ms after the failure" in legend
        markers = [ln for ln in axes[0].get_lines() if ln.get_marker() in ("v", "^")]
        assert len(markers) == 2
    finally:
        plt.close(fig)
