"""What a session shows: convergence series (for the viewer and the report) and the
self-contained HTML report of ``rigdrive report``.

The report holds the verdict, the model and settings used, tables of the metrics per
iteration and channel, and the plots as PNG images embedded in the page (matplotlib's Agg
backend, base64 ``data:`` URIs), so the one file can be mailed or archived on its own.
This module imports no Qt; matplotlib is imported only while a report is rendered.
"""

from __future__ import annotations

import base64
import html
import io
import os
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np
import numpy.typing as npt

from drivefiles import TimeHistory, atomic_path
from rig_models import CONTROL_CHANNELS, DRIVE_CHANNELS, WHEELS
from rigdrive.errors import InputError
from rigdrive.metrics import psd

if TYPE_CHECKING:
    from matplotlib.figure import Figure

    from rigdrive.session import IterationEntry, Session

__all__ = [
    "Convergence", "convergence", "drive_channel", "editing_figure", "peak_decimate",
    "render_report", "write_report",
]

FloatArray = npt.NDArray[np.float64]

#: Points per curve in the report's time plots (min/max pairs; more is invisible at 1000 px).
_REPORT_POINTS = 4000


@dataclass(frozen=True)
class Convergence:
    """RMS error and damage ratio of every channel against iteration.

    Attributes
    ----------
    iterations
        ``(n_iterations,)`` numbers of the measured iterations, in order.
    channels
        Channel names, the rows of the arrays.
    rms_error, damage_ratio
        ``(n_channels, n_iterations)`` relative RMS error and pseudo-damage ratio.
    """

    iterations: npt.NDArray[np.int64]
    channels: tuple[str, ...]
    rms_error: FloatArray
    damage_ratio: FloatArray


def convergence(entries: Sequence[IterationEntry]) -> Convergence:
    """Collect the metrics of the measured iterations (those with a response).

    Parameters
    ----------
    entries
        A session's iterations (:attr:`rigdrive.session.Session.entries`).

    Returns
    -------
    Convergence
        Empty arrays (0 iterations) when nothing is measured yet; channels in the order of
        the first measured iteration's metrics.
    """
    measured = [e for e in entries if e.metrics]
    channels = tuple(measured[0].metrics or {}) if measured else ()
    rms = np.array([[(e.metrics or {})[c]["rms_error"] for e in measured] for c in channels])
    damage = np.array([[(e.metrics or {})[c]["damage_ratio"] for e in measured]
                       for c in channels])
    shape = (len(channels), len(measured))
    return Convergence(np.array([e.iteration for e in measured], dtype=np.int64), channels,
                       rms.reshape(shape).astype(np.float64),
                       damage.reshape(shape).astype(np.float64))


def drive_channel(channel: str) -> str:
    """The drive channel of the wheel a response channel belongs to (``acc_z_FL`` → ``drive_FL``).

    Parameters
    ----------
    channel
        A response channel (``acc_z_FL``, ``pan_RR``).

    Raises
    ------
    InputError
        If the channel's name does not end in a wheel (``_FL``, ``_FR``, ``_RL``, ``_RR``).
    """
    wheel = channel.rsplit("_", 1)[-1]
    if wheel not in WHEELS:
        raise InputError(f"channel {channel!r} names no wheel (expected a suffix "
                         f"{'/'.join('_' + w for w in WHEELS)})")
    return DRIVE_CHANNELS[WHEELS.index(wheel)]


# -- the HTML report ---------------------------------------------------------------------------

def render_report(session: Session) -> str:
    """The HTML report of a session, as one self-contained page.

    Parameters
    ----------
    session
        An opened session (:meth:`rigdrive.session.Session.open`).

    Returns
    -------
    str
        The HTML document; images are embedded as base64 PNG.
    """
    manifest = session.manifest
    entries = session.entries
    series = convergence(entries)
    settings = session.settings
    best = session.best_iteration
    target = session.target()
    rig = session.model.rig
    if entries:
        shown = best if best is not None else entries[-1].iteration
        response = session.response(shown)
        drive = session.drive(shown)
        drive_caption = f"iteration {shown}"
    else:  # only the identification run's drive so far
        shown, response = -1, None
        drive = session.identification_drive()
        drive_caption = "the identification run"

    editing = manifest["target"].get("editing")
    sections = [
        _heading(session, manifest),
        *(_editing_sections(editing) if editing else []),
        "<h2>Metrics per iteration and channel</h2>",
        _metrics_tables(entries, series, settings.rms_tolerance, settings.damage_band),
        "<h2>Convergence</h2>",
        _image(_convergence_figure(series, settings.rms_tolerance, settings.damage_band),
               "RMS error and damage ratio against iteration"),
    ]
    if response is not None:
        caption = f"iteration {shown}" + (" (best)" if shown == best else "")
        channels = [c for c in series.channels if c in response.names]
        sections += [
            f"<h2>Damage ratios, {caption}</h2>",
            _image(_damage_figure(entries[shown].metrics or {}, settings.damage_band),
                   f"damage ratio per channel, {caption}"),
            f"<h2>Target and response, {caption}</h2>",
            _image(_time_figure(target, response, channels), f"time histories, {caption}"),
            f"<h2>PSD of target and response, {caption}</h2>",
            _image(_psd_figure(target, response, channels, settings.band),
                   f"power spectral densities, {caption}"),
        ]
    sections += [
        f"<h2>Drive, {drive_caption}, and the rig's stroke</h2>",
        _image(_drive_figure(drive, rig.stroke), f"drive of {drive_caption}"),
        "<h2>Model</h2>", _model_table(session),
        "<h2>Settings</h2>", _key_value_table(settings.as_dict()),
    ]
    body = "\n".join(sections)
    title = html.escape(f"rigdrive session {session.path.name}")
    return (f"<!DOCTYPE html>\n<html lang=\"en\">\n<head>\n<meta charset=\"utf-8\">\n"
            f"<title>{title}</title>\n<style>{_CSS}</style>\n</head>\n<body>\n{body}\n"
            "</body>\n</html>\n")


def write_report(session: Session, path: str | os.PathLike[str]) -> Path:
    """Write :func:`render_report` of ``session`` to ``path`` atomically.

    Parameters
    ----------
    session
        An opened session.
    path
        The HTML file to write; an existing file is replaced only once the new one is complete.

    Returns
    -------
    Path
        The written file.
    """
    document = render_report(session)
    target = Path(path)
    with atomic_path(target) as temporary:
        temporary.write_text(document, encoding="utf-8")
    return target


_CSS = """
body { font-family: sans-serif; margin: 2em; color: #222; }
table { border-collapse: collapse; margin: 0.5em 0 1.5em; }
th, td { border: 1px solid #bbb; padding: 0.2em 0.6em; text-align: right; }
th { background: #eee; }
td.text, th.text { text-align: left; }
td.fail { background: #f6d0d0; }
td.pass { background: #d6efd6; }
.verdict { font-size: 1.2em; padding: 0.5em; border-left: 6px solid #888; background: #f4f4f4; }
.verdict.converged { border-color: #2a2; }
.verdict.stopped { border-color: #c33; }
img { max-width: 100%; }
"""


def _heading(session: Session, manifest: dict[str, Any]) -> str:
    state = session.state
    if session.verdict:
        verdict = session.verdict
    elif session.state == "awaiting_identification":
        verdict = "still iterating: the identification run awaits its response"
    else:
        verdict = f"still iterating: iteration {session.current.iteration} awaits its response"
    rows = {
        "session": str(session.path), "created": manifest.get("created", ""),
        "updated": manifest.get("updated", ""), "state": state.replace("_", " "),
        "best iteration": session.best_iteration,
        "target": manifest["target"].get("source") or manifest["target"]["file"],
        "target channels": ", ".join(manifest["target"]["channels"]),
        "target length": f"{manifest['target']['samples'] / manifest['target']['fs']:g} s at "
                         f"{manifest['target']['fs']:g} Hz",
    }
    return (f"<h1>{html.escape(f'rigdrive session {session.path.name}')}</h1>\n"
            f"<p class=\"verdict {html.escape(state)}\">Verdict: {html.escape(verdict)}</p>\n"
            + _key_value_table(rows))


def _key_value_table(rows: dict[str, Any]) -> str:
    cells = "".join(f"<tr><th class=\"text\">{html.escape(str(k))}</th>"
                    f"<td class=\"text\">{html.escape(_format(v))}</td></tr>\n"
                    for k, v in rows.items())
    return f"<table>\n{cells}</table>"


def _format(value: Any) -> str:
    if value is None:
        return "-"
    if isinstance(value, float):
        return f"{value:.6g}"
    if isinstance(value, (list, tuple)):
        return ", ".join(_format(v) for v in value)
    return str(value)


def _model_table(session: Session) -> str:
    model = session.model
    rig = model.rig
    stored = session.manifest["model"]
    rows: dict[str, Any] = {
        "name": model.name, "file": stored.get("source"), "file sha256": stored.get("sha256"),
        "chassis mass (kg)": model.chassis.mass,
        "chassis inertia Ixx, Iyy, Izz (kg m^2)": list(model.chassis.inertia),
        "front axle mass (kg)": model.front_axle.mass,
    }
    for wheel, spec in model.wheels.items():
        rows[f"tyre {wheel} stiffness (N/m), damping (N s/m)"] = [spec.stiffness, spec.damping]
    rows.update({
        "rig sample rate (Hz)": rig.sample_rate, "stroke (± m)": rig.stroke,
        "max velocity (m/s)": rig.max_velocity, "max acceleration (m/s^2)": rig.max_acceleration,
    })
    if rig.actuator is not None:
        rows["actuator natural frequency (Hz), damping ratio, delay (s)"] = [
            rig.actuator.natural_frequency, rig.actuator.damping_ratio, rig.actuator.delay]
    return _key_value_table(rows)


def _metrics_tables(entries: Sequence[IterationEntry], series: Convergence,
                    tolerance: float, band: tuple[float, float]) -> str:
    if not series.channels:
        return "<p>No iteration has a response yet.</p>"
    by_iteration = {e.iteration: e for e in entries}
    header = "".join(f"<th>{html.escape(c)}{' (control)' if c in CONTROL_CHANNELS else ''}</th>"
                     for c in series.channels)
    tables = []
    low, high = band
    for title, shown, accepted in (
            ("Relative RMS error (%)", [f"{100 * v:.2f}" for v in series.rms_error.ravel()],
             series.rms_error <= tolerance),
            ("Pseudo-damage ratio", [f"{v:.3f}" for v in series.damage_ratio.ravel()],
             (series.damage_ratio >= low) & (series.damage_ratio <= high))):
        texts = np.array(shown, dtype=object).reshape(accepted.shape)
        rows = []
        for column, iteration in enumerate(series.iterations):
            cells = "".join(
                f"<td class=\"{_verdict_class(channel, bool(ok))}\">{text}</td>"
                for channel, text, ok in zip(series.channels, texts[:, column],
                                             accepted[:, column], strict=True))
            verdict = html.escape(by_iteration[int(iteration)].verdict or "")
            rows.append(f"<tr><th>{iteration}</th>{cells}<td class=\"text\">{verdict}</td></tr>")
        tables.append(f"<h3>{title}</h3>\n<table class=\"metrics\">\n<tr><th>iteration</th>"
                      f"{header}<th class=\"text\">decision</th></tr>\n" + "\n".join(rows)
                      + "\n</table>")
    return "\n".join(tables)


def _verdict_class(channel: str, accepted: bool) -> str:
    """Only the control channels are judged against the acceptance band."""
    if channel not in CONTROL_CHANNELS:
        return "info"
    return "pass" if accepted else "fail"


# -- the editing summary (a target from ``rigdrive edit``) --------------------------------------

def _editing_sections(summary: dict[str, Any]) -> list[str]:
    """The report's account of how the target was shortened (rigdrive.editing's summary)."""
    time = summary["time"]
    source = summary.get("source") or {}
    limits = summary["limits"]
    settings = summary["settings"]
    if limits["checked"]:
        usage = limits["edited_usage"]
        limit_text = (f"within the limits of {limits['model']}; peak use stroke "
                      f"{usage['stroke']:.0%}, velocity {usage['velocity']:.0%}, "
                      f"acceleration {usage['acceleration']:.0%}")
    else:
        limit_text = limits["note"]
    joins = summary["joins"]
    rows: dict[str, Any] = {
        "edited from": source.get("path", "-"), "source sha256": source.get("sha256"),
        "what was done": summary["note"],
        "time kept": f"{time['kept_s']:.6g} s of {time['original_s']:.6g} s "
                     f"({time['kept_fraction']:.1%})",
        "stretches kept, joins": f"{len(summary['intervals'])}, {len(joins)}",
        "damage asked to keep": settings["keep_damage"],
        "window, blend, shortest cut (s)": [settings["window"], settings["blend"],
                                            settings["min_cut"]],
        "Basquin slope, band (Hz)": f"{settings['slope']:g}, {settings['band'][0]:g}-"
                                    f"{settings['band'][1]:g}",
        "rig limits": limit_text,
        "kept intervals": summary.get("intervals_csv", "-"),
    }
    if joins:
        rows["largest change in a join, of the target's own largest"] = (
            f"{max(j['step_ratio'] for j in joins):.2f} (first difference), "
            f"{max(j['second_difference_ratio'] for j in joins):.2f} (second)")
    sections = ["<h2>Target editing</h2>", _key_value_table(rows), _editing_channel_table(summary)]
    if summary["envelope"]:
        sections.append(_image(editing_figure(summary),
                               "original target with the kept stretches marked"))
    if summary["psd_curves"]["frequencies"]:
        sections.append(_image(_editing_psd_figure(summary),
                               "PSD change of the edited target, inside the band"))
    return sections


def _editing_channel_table(summary: dict[str, Any]) -> str:
    header = ("<tr><th class=\"text\">channel</th><th>damage kept</th><th>RMS ratio</th>"
              "<th>PSD change min (dB)</th><th>median</th><th>max</th></tr>")
    rows = []
    for name in summary["channels"]:
        change = summary["psd_change_db"].get(name) or {}
        cells = "".join(f"<td>{change[key]:+.2f}</td>" if key in change else "<td>-</td>"
                        for key in ("min", "median", "max"))
        rows.append(f"<tr><th class=\"text\">{html.escape(name)}</th>"
                    f"<td>{summary['damage_kept'][name]:.4f}</td>"
                    f"<td>{summary['rms_ratio'][name]:.4f}</td>{cells}</tr>")
    return "<table>\n" + header + "\n" + "\n".join(rows) + "\n</table>"


def editing_figure(summary: dict[str, Any]) -> Figure:
    """The original target of an edit, one axes per channel, with the kept stretches shaded.

    Parameters
    ----------
    summary
        An editing summary (:func:`rigdrive.editing.load_edit_summary`).

    Returns
    -------
    matplotlib.figure.Figure
        The figure (no pyplot state).
    """
    channels = list(summary["envelope"])
    figure = _figure(11, 1.5 * len(channels) + 0.7)
    axes_list = np.atleast_1d(figure.subplots(len(channels), 1, sharex=True, squeeze=False)
                              .ravel())
    edges = np.array([[i["start_s"], i["stop_s"]] for i in summary["intervals"]]).ravel()
    kept = np.zeros(edges.size)  # a step function: 1 from each start to its stop
    kept[0::2] = 1.0
    for axes, channel in zip(axes_list, channels, strict=True):
        curve = summary["envelope"][channel]
        axes.plot(curve["time"], curve["value"], color="0.35", linewidth=0.6)
        # One patch collection for all stretches (thousands of axvspan would be slow).
        axes.fill_between(edges, 0, kept, step="post", color="tab:green", alpha=0.25,
                          linewidth=0, transform=axes.get_xaxis_transform())
        axes.set_title(channel, loc="left", fontsize="small")
        axes.grid(True, alpha=0.3)
    time = summary["time"]
    axes_list[0].set_title(f"kept (green): {time['kept_s']:.6g} s of {time['original_s']:.6g} s",
                           loc="right", fontsize="small")
    axes_list[-1].set_xlabel("time in the original (s)")
    return figure


def _editing_psd_figure(summary: dict[str, Any]) -> Figure:
    figure = _figure(11, 3)
    axes = figure.subplots()
    curves = summary["psd_curves"]
    for name, change in curves["channels"].items():
        axes.semilogx(curves["frequencies"], change, linewidth=0.9, label=name)
    axes.axhline(0.0, color="k", linewidth=0.8)
    axes.set(xlabel="frequency (Hz)", ylabel="PSD edited / original (dB)")
    axes.grid(True, which="both", alpha=0.3)
    axes.legend(fontsize="small", ncol=4)
    return figure


# -- figures --------------------------------------------------------------------------------

def _figure(width: float, height: float) -> Figure:
    # Figure without pyplot: no global state and no GUI backend (safe in any thread).
    from matplotlib.figure import Figure

    return Figure(figsize=(width, height), dpi=100, layout="constrained")


def _image(figure: Figure, alt: str) -> str:
    buffer = io.BytesIO()
    figure.savefig(buffer, format="png")
    encoded = base64.b64encode(buffer.getvalue()).decode("ascii")
    return f"<p><img alt=\"{html.escape(alt)}\" src=\"data:image/png;base64,{encoded}\"></p>"


def _style(channel: str) -> str:
    return "-" if channel in CONTROL_CHANNELS else "--"


def _convergence_figure(series: Convergence, tolerance: float,
                        band: tuple[float, float]) -> Figure:
    figure = _figure(11, 4)
    rms_axes, damage_axes = figure.subplots(1, 2)
    for row, channel in enumerate(series.channels):
        rms_axes.plot(series.iterations, 100 * series.rms_error[row], _style(channel),
                      marker="o", label=channel)
        damage_axes.plot(series.iterations, series.damage_ratio[row], _style(channel),
                         marker="o", label=channel)
    rms_axes.axhline(100 * tolerance, color="k", linestyle=":", label="tolerance")
    rms_axes.set(xlabel="iteration", ylabel="relative RMS error (%)", yscale="log")
    damage_axes.axhspan(band[0], band[1], color="tab:green", alpha=0.15, label="acceptance band")
    damage_axes.set(xlabel="iteration", ylabel="damage ratio", yscale="log")
    for axes in (rms_axes, damage_axes):
        axes.grid(True, which="both", alpha=0.3)
        axes.xaxis.get_major_locator().set_params(integer=True)
    damage_axes.legend(fontsize="small", ncol=2)
    return figure


def _damage_figure(metrics: dict[str, dict[str, float]], band: tuple[float, float]) -> Figure:
    figure = _figure(11, 3)
    axes = figure.subplots()
    names = list(metrics)
    ratios = [metrics[n]["damage_ratio"] for n in names]
    colours = ["tab:green" if band[0] <= r <= band[1] else "tab:red" for r in ratios]
    axes.bar(names, ratios, color=colours)
    for edge in band:
        axes.axhline(edge, color="k", linestyle=":")
    axes.axhline(1.0, color="k", linewidth=0.8)
    axes.set(ylabel="damage ratio")
    axes.grid(True, axis="y", alpha=0.3)
    return figure


def peak_decimate(time: FloatArray, values: FloatArray,
                  points: int = _REPORT_POINTS) -> tuple[FloatArray, FloatArray]:
    """Keep each bin's minimum and maximum, so that peaks survive a plot of few points.

    Hand-written because matplotlib does not decimate and pyqtgraph's peak mode lives in Qt.

    Parameters
    ----------
    time, values
        ``(n,)`` samples.
    points
        Points to return at most (pairs of min and max).

    Returns
    -------
    time, values
        The decimated curve (the input itself when it is short enough).
    """
    bins = points // 2
    if values.size <= points:
        return time, values
    width = values.size // bins
    used = bins * width
    blocks = values[:used].reshape(bins, width)
    stamps = time[:used].reshape(bins, width)
    pairs = np.stack([blocks.min(axis=1), blocks.max(axis=1)], axis=1).ravel()
    return np.repeat(stamps[:, 0], 2), pairs


def _time_figure(target: TimeHistory, response: TimeHistory, channels: Sequence[str]) -> Figure:
    figure = _figure(11, 1.8 * len(channels) + 0.5)
    axes_list = np.atleast_1d(figure.subplots(len(channels), 1, sharex=True))
    for axes, channel in zip(axes_list, channels, strict=True):
        axes.plot(*peak_decimate(target.time, target.channel(channel)), color="0.3",
                  linewidth=0.8, label="target")
        axes.plot(*peak_decimate(response.time, response.channel(channel)), color="tab:red",
                  linewidth=0.6, alpha=0.8, label="response")
        axes.set_ylabel(f"{channel}\n(m/s²)", fontsize="small")
        axes.grid(True, alpha=0.3)
    axes_list[0].legend(loc="upper right", fontsize="small")
    axes_list[-1].set_xlabel("time (s)")
    return figure


def _psd_figure(target: TimeHistory, response: TimeHistory, channels: Sequence[str],
                band: tuple[float, float]) -> Figure:
    columns = 4
    rows = -(-len(channels) // columns)
    figure = _figure(11, 2.6 * rows)
    axes_grid = np.atleast_1d(figure.subplots(rows, columns, squeeze=False).ravel())
    frequencies, target_psd = psd(target, channels)
    _, response_psd = psd(response, channels)
    inside = (frequencies >= band[0] / 2) & (frequencies <= 2 * band[1])
    for axes, channel, t_psd, r_psd in zip(axes_grid, channels, target_psd, response_psd,
                                           strict=False):
        axes.loglog(frequencies[inside], t_psd[inside], color="0.3", label="target")
        axes.loglog(frequencies[inside], r_psd[inside], color="tab:red", label="response")
        axes.axvspan(band[0], band[1], color="tab:blue", alpha=0.06)
        axes.set_title(channel, fontsize="small")
        axes.set_xlabel("frequency (Hz)", fontsize="small")
        axes.grid(True, which="both", alpha=0.3)
    for axes in axes_grid[len(channels):]:
        axes.set_visible(False)
    axes_grid[0].set_ylabel("PSD ((m/s²)²/Hz)", fontsize="small")
    axes_grid[0].legend(fontsize="small")
    return figure


def _drive_figure(drive: TimeHistory, stroke: float) -> Figure:
    figure = _figure(11, 3)
    axes = figure.subplots()
    for name in drive.names:
        axes.plot(*peak_decimate(drive.time, 1e3 * drive.channel(name)), linewidth=0.7,
                  label=name)
    for edge in (-stroke, stroke):
        axes.axhline(1e3 * edge, color="tab:red", linestyle="--")
    axes.set(xlabel="time (s)", ylabel="drive (mm)")
    axes.legend(loc="upper right", fontsize="small", ncol=4)
    axes.grid(True, alpha=0.3)
    return figure
