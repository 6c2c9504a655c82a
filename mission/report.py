"""Run reports: PNG figures laid out like the paper's "Fail-safe flight #1/#2"
figures (labels gp:flight, gp:flight2) and a Markdown page a person reads.

Figure layout (red = reference, blue = tracking, as in the paper):
row 1 TP roll, pitch, yaw; row 2 position x, y, z; row 3 the four motor
commands (fraction of F_max); row 4 the relative roll and pitch α_r, α_p.
A dashed vertical line marks each failure event, a dotted one each of the
companion's mode switches. Angles are plotted in degrees, positions in m.
Two figures per run: the whole flight and a zoom on the transition.

matplotlib runs with the Agg backend: no display is needed.
"""
from __future__ import annotations

import math
from pathlib import Path
from typing import Any, Mapping, Sequence

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402

from mission.metrics import ModeSwitch, wrap_angle  # noqa: E402
from t3link.trajectory import Trajectory  # noqa: E402

__all__ = ["plot_flight", "flight_figure", "as_flown", "write_report", "format_summary", "format_table", "REF_COLOR",
           "TRACK_COLOR"]

REF_COLOR = "#d62728"  # red: reference
TRACK_COLOR = "#1f4fbf"  # blue: tracking
FAIL_COLOR = "black"
SWITCH_COLOR = "#2ca02c"


def _unwrap_like(yaw: np.ndarray, ref: np.ndarray) -> np.ndarray:
    """Yaw shown near its reference (no jumps of 2π at ±180°)."""
    return ref + wrap_angle(yaw - ref)


def plot_flight(truth: Mapping[str, np.ndarray], traj: Trajectory, path: str | Path,
                failures: Sequence[tuple[float, int]] = (), switches: Sequence[ModeSwitch] = (),
                title: str = "", window: tuple[float, float] | None = None,
                attitude_ref: Mapping[str, np.ndarray] | None = None) -> Path:
    """Write one figure (PNG, 150 dpi) of ``truth`` against ``traj``
    (:func:`flight_figure` draws it)."""
    fig = flight_figure(truth, traj, failures, switches, title, window, attitude_ref)
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path)
    plt.close(fig)
    return path


def flight_figure(truth: Mapping[str, np.ndarray], traj: Trajectory,
                  failures: Sequence[tuple[float, int]] = (), switches: Sequence[ModeSwitch] = (),
                  title: str = "", window: tuple[float, float] | None = None,
                  attitude_ref: Mapping[str, np.ndarray] | None = None):
    """The figure (matplotlib ``Figure``) of ``truth`` against ``traj``.

    ``failures``: (t s, motor) per event; ``switches``: the companion's mode
    switches; ``window``: (t0, t1) s to zoom; ``attitude_ref``: optional
    columns t, roll, pitch (rad) of the controller's attitude target, drawn red.
    A failure is a dashed black line; a mode switch a dotted green line with a
    green triangle at the top and bottom of each panel, so that a switch 10 ms
    after the failure (one line width on the page) still shows.
    """
    t = np.asarray(truth["t"])
    sel = np.ones_like(t, dtype=bool) if window is None else (t >= window[0]) & (t <= window[1])
    if not np.any(sel):
        raise ValueError(f"no truth rows in the window {window}")
    ts = t[sel]
    ref = traj.sample(ts)
    fig = plt.figure(figsize=(15, 11), dpi=150)
    gs = fig.add_gridspec(4, 12, hspace=0.62, wspace=1.6)
    axes = []

    def panel(r, c0, c1, ylabel, name):
        ax = fig.add_subplot(gs[r, c0:c1])
        ax.set_title(name, fontsize=10)
        ax.set_ylabel(ylabel, fontsize=9)
        ax.grid(True, alpha=0.3)
        ax.tick_params(labelsize=8)
        axes.append(ax)
        return ax

    deg = 180.0 / math.pi
    # row 1: TP attitude
    for i, (col, name) in enumerate((("roll", "TP roll q₁,T"), ("pitch", "TP pitch q₂,T"),
                                     ("yaw", "TP yaw q₃,T"))):
        ax = panel(0, 4 * i, 4 * i + 4, "deg", name)
        y = np.asarray(truth[col])[sel]
        if col == "yaw":
            ax.plot(ts, ref[:, 3] * deg, color=REF_COLOR, lw=1.2, label="reference")
            y = _unwrap_like(y, ref[:, 3])
        elif attitude_ref is not None and col in attitude_ref:
            ta = np.asarray(attitude_ref["t"])
            s2 = (ta >= ts[0]) & (ta <= ts[-1])
            ax.plot(ta[s2], np.asarray(attitude_ref[col])[s2] * deg, color=REF_COLOR, lw=1.0,
                    label="reference")
        ax.plot(ts, y * deg, color=TRACK_COLOR, lw=1.0, label="tracking")
    # row 2: position
    for i, col in enumerate("xyz"):
        ax = panel(1, 4 * i, 4 * i + 4, "m", f"position {col} (NED)")
        ax.plot(ts, ref[:, i], color=REF_COLOR, lw=1.2, label="reference")
        ax.plot(ts, np.asarray(truth[col])[sel], color=TRACK_COLOR, lw=1.0, label="tracking")
        if col == "z":
            ax.invert_yaxis()  # up is up on the page
    # row 3: motor commands
    for i in range(4):
        ax = panel(2, 3 * i, 3 * i + 3, "fraction of F_max", f"control input motor {i + 1}")
        ax.plot(ts, np.asarray(truth[f"cmd{i + 1}"])[sel], color=TRACK_COLOR, lw=0.8,
                label="command")
        if f"F{i + 1}" in truth:
            # what the rotor really produced (a dead one reads 0)
            ax.plot(ts, np.asarray(truth[f"F{i + 1}"])[sel] / max(1e-9, _fmax(truth)),
                    color="0.55", lw=0.8, ls="--", label="produced")
        ax.set_ylim(-0.05, 1.05)
    # row 4: relative attitude
    for i, (col, name) in enumerate((("alpha_r", "relative roll α_r"), ("alpha_p", "relative pitch α_p"))):
        ax = panel(3, 6 * i, 6 * i + 6, "deg", name)
        ax.plot(ts, np.asarray(truth[col])[sel] * deg, color=TRACK_COLOR, lw=1.0, label="measured")
    t0, t1 = ts[0], ts[-1]
    for ax in axes:
        ax.set_xlim(t0, t1)
        for tf, m in failures:
            if t0 <= tf <= t1:
                ax.axvline(tf, color=FAIL_COLOR, ls="--", lw=0.9)
        for s in switches:
            if t0 <= s.t <= t1:
                ax.axvline(s.t, color=SWITCH_COLOR, ls=":", lw=1.2)
                # markers in axes coordinates (y 0 and 1): visible even on top of the failure line
                ax.plot([s.t], [1.0], marker="v", ms=6, color=SWITCH_COLOR, clip_on=False,
                        transform=ax.get_xaxis_transform(), ls="none")
                ax.plot([s.t], [0.0], marker="^", ms=6, color=SWITCH_COLOR, clip_on=False,
                        transform=ax.get_xaxis_transform(), ls="none")
    for ax in axes:  # every row, not only the bottom ones: each panel is read on its own
        ax.set_xlabel("t [s]", fontsize=9)
    # one legend for the figure; the switch entry says how long after the failure it came
    switch_label = "companion mode switch (▼▲)"
    if failures and switches:
        tf = min(f[0] for f in failures)
        later = [s.t for s in switches if s.t >= tf - 1e-9]
        if later:
            switch_label += f", {(min(later) - tf) * 1000:.0f} ms after the failure"
    handles = [plt.Line2D([], [], color=REF_COLOR, label="reference"),
               plt.Line2D([], [], color=TRACK_COLOR, label="tracking"),
               plt.Line2D([], [], color="0.55", ls="--", label="thrust produced / F_max"),
               plt.Line2D([], [], color=FAIL_COLOR, ls="--", label="failure injected"),
               plt.Line2D([], [], color=SWITCH_COLOR, ls=":", marker="v", label=switch_label)]
    fig.legend(handles=handles, loc="upper center", ncol=5, fontsize=9, frameon=False,
               bbox_to_anchor=(0.5, 0.955))
    if failures:
        sub = ", ".join(f"motor {m} at {tf:.2f} s" for tf, m in failures)
        title = f"{title}  —  failure: {sub}" if title else f"failure: {sub}"
    fig.suptitle(title, fontsize=12, y=0.985)
    return fig


def _fmax(truth: Mapping[str, np.ndarray]) -> float:
    """F_max (N) recovered from produced thrust over command where a rotor is steady."""
    ratios = []
    for i in range(1, 5):
        c, f = np.asarray(truth[f"cmd{i}"]), np.asarray(truth[f"F{i}"])
        ok = c > 0.05
        if np.any(ok):
            ratios.append(np.median(f[ok] / c[ok]))
    return float(max(ratios)) if ratios else 1.0


def _fmt(v: Any, unit: str = "", scale: float = 1.0, digits: int = 3) -> str:
    if v is None:
        return "—"
    if isinstance(v, bool):
        return "yes" if v else "no"
    if isinstance(v, (int, np.integer)) and not unit:
        return str(int(v))
    return f"{float(v) * scale:.{digits}g} {unit}".strip()


def _rows(m: Mapping[str, Any]) -> list[tuple[str, str]]:
    return [
        ("survived", _fmt(m.get("survived"))),
        ("failure at", _fmt(m.get("failure_time"), "s")),
        ("detection latency", _fmt(m.get("detection_latency"), "ms", 1000.0)),
        ("peak deviation", _fmt(m.get("peak_deviation"), "m")),
        ("altitude loss", _fmt(m.get("altitude_loss"), "m")),
        ("recovery time (< 0.1 m)", _fmt(m.get("recovery_time"), "s")),
        ("yaw hold", _fmt(m.get("yaw_hold_deg"), "deg")),
        ("false alarms", _fmt(m.get("false_alarms"))),
        ("identified motors", ", ".join(map(str, m.get("identified_motors") or [])) or "—"),
        ("nominal hold RMS", _fmt((m.get("nominal") or {}).get("pos_rms"), "m")),
    ]


def format_summary(m: Mapping[str, Any], title: str = "") -> str:
    """A fixed-width table of the SPEC §7 metrics for the terminal."""
    rows = _rows(m)
    w = max(len(k) for k, _ in rows)
    lines = [title] if title else []
    lines += [f"  {k:<{w}}  {v}" for k, v in rows]
    return "\n".join(lines)


def format_table(results: Sequence[Mapping[str, Any]], markdown: bool = False) -> str:
    """One row per run (campaigns): label, motor, t_f, survived and the metrics."""
    head = ["run", "motor", "t_f s", "survived", "detect ms", "peak m", "alt loss m",
            "recovery s", "yaw deg", "false alarms"]
    body = []
    for r in results:
        m = r["metrics"]
        body.append([str(r.get("label", "")), ",".join(map(str, m.get("failed_motors") or [])) or "—",
                     "—" if m.get("failure_time") is None else f"{m['failure_time']:.3f}",
                     _fmt(m.get("survived")),
                     _fmt(m.get("detection_latency"), "", 1000.0), _fmt(m.get("peak_deviation")),
                     _fmt(m.get("altitude_loss")), _fmt(m.get("recovery_time")),
                     _fmt(m.get("yaw_hold_deg")), _fmt(m.get("false_alarms"))])
    if markdown:
        out = ["| " + " | ".join(head) + " |", "|" + "---|" * len(head)]
        out += ["| " + " | ".join(r) + " |" for r in body]
        return "\n".join(out)
    widths = [max(len(h), *(len(r[i]) for r in body)) if body else len(h) for i, h in enumerate(head)]
    fmt = "  ".join(f"{{:<{w}}}" for w in widths)
    return "\n".join([fmt.format(*head), fmt.format(*("-" * w for w in widths))]
                     + [fmt.format(*r) for r in body])


def as_flown(scenario) -> list[str]:
    """Sentences on what was flown that differ from the scenario file (``--fail-at``,
    ``--duration``, ``--seed`` overrides), so the file's description is not read as
    what happened. Empty when the run flew the file as written."""
    raw = getattr(scenario, "raw", None) or {}
    out = []
    file_f = sorted((float(f.get("time", 0.0)), int(f.get("motor", 0)), str(f.get("type", "OFF")).upper())
                    for f in raw.get("failures", []) if isinstance(f, Mapping))
    flown = sorted((f.time, f.motor, f.type) for f in scenario.failures)
    if file_f and [round(x[0], 9) for x in file_f] != [round(x[0], 9) for x in flown]:
        was = ", ".join(f"motor {m} {t} at {tf:g} s" for tf, m, t in file_f)
        now = ", ".join(f"motor {m} {t} at {tf:g} s" for tf, m, t in flown)
        out.append(f"As flown: {now} (scenario file: {was}; moved by --fail-at).")
    d = raw.get("duration")
    if isinstance(d, (int, float)) and abs(float(d) - scenario.duration) > 1e-9:
        out.append(f"As flown: {scenario.duration:g} s (scenario file: {float(d):g} s; "
                   "changed by --duration).")
    sd = raw.get("seed")
    if isinstance(sd, int) and sd != scenario.seed:
        out.append(f"As flown: seed {scenario.seed} (scenario file: {sd}; changed by --seed).")
    return out


def write_report(run_dir: str | Path, scenario, truth: Mapping[str, np.ndarray],
                 metrics: Mapping[str, Any], events: Sequence[Mapping[str, Any]] = (),
                 switches: Sequence[ModeSwitch] = (), files: Sequence[str] = (),
                 notes: Sequence[str] = (), attitude_ref=None) -> Path:
    """Write ``flight.png``, ``transition.png`` (when something fails) and
    ``report.md`` into ``run_dir``; returns the Markdown path."""
    run_dir = Path(run_dir)
    traj = scenario.trajectory
    failures = [(e["t"], e["instance"]) for e in events if e["kind"] == "failure"]
    figs = []
    p = plot_flight(truth, traj, run_dir / "flight.png", failures, switches,
                    title=f"{scenario.name}: reference (red) vs tracking (blue)",
                    attitude_ref=attitude_ref)
    figs.append(("Whole flight", p.name))
    if failures:
        tf = failures[0][0]
        t_end = float(np.asarray(truth["t"])[-1])
        w = (max(0.0, tf - 1.0), min(t_end, tf + 6.0))
        p2 = plot_flight(truth, traj, run_dir / "transition.png", failures, switches,
                         title=f"{scenario.name}: the transition", window=w,
                         attitude_ref=attitude_ref)
        figs.append((f"Transition ({w[0]:.1f}–{w[1]:.1f} s)", p2.name))
    flown = as_flown(scenario)
    descr = scenario.description or ""
    if flown:
        descr = (f"Scenario file: {descr}" if descr else "") + "\n\n**" + " ".join(flown) + "**"
    lines = [f"# Run report: {scenario.name}", "", descr, "",
             "| scenario | value |", "|---|---|",
             f"| airframe | {scenario.airframe} |", f"| duration | {scenario.duration:g} s |",
             f"| mode | {scenario.mode} |", f"| seed | {scenario.seed} |",
             f"| start | {tuple(scenario.position)} m, yaw {scenario.yaw:g} rad, "
             f"{'airborne' if scenario.airborne else 'on the ground'} |",
             f"| failures | {', '.join(f'motor {f.motor} {f.type} at {f.time:g} s' for f in scenario.failures) or 'none'} |",
             "", "## Metrics (SPEC §7, on ground truth)", "", "| metric | value |", "|---|---|"]
    lines += [f"| {k} | {v} |" for k, v in _rows(metrics)]
    lines += ["", "Verdict: **" + ("survived" if metrics.get("survived") else "LOST") + "**"
              + (f" (crash at {metrics['crash_time']:.2f} s)" if metrics.get("crash_time") else ""), ""]
    for name, fn in figs:
        lines += [f"## {name}", "", f"![{name}]({fn})", ""]
    lines += ["Red: reference; blue: tracking; dashed black: failure injected; dotted green with "
              "green triangles at the panel edges: companion mode switch. Motor panels: command (blue) and thrust produced / F_max (grey).", ""]
    if events:
        lines += ["## Events (vehicle)", "", "| t s | kind | instance | detail |", "|---|---|---|---|"]
        lines += [f"| {e['t']:.3f} | {e['kind']} | {e['instance']} | {e['detail']} |" for e in events]
        lines.append("")
    if switches:
        lines += ["## Companion mode switches", "", "| t s | mode | faulty motors |", "|---|---|---|"]
        lines += [f"| {s.t:.3f} | {s.mode} | {', '.join(map(str, s.faulty)) or '—'} |" for s in switches]
        lines.append("")
    if notes:
        lines += ["## Notes", ""] + [f"- {n}" for n in notes] + [""]
    if files:
        # the figures and the report are written here, after the caller listed the folder
        files = sorted(set(files) | {fn for _, fn in figs} | {"report.md"})
        lines += ["## Files", ""] + [f"- `{f}`" for f in files] + [""]
    out = run_dir / "report.md"
    out.write_text("\n".join(lines), encoding="utf-8")
    return out
