"""Field data in, a clean SI time history out: rename, convert units, check, resample, warn.

Every step reports what it did (``DataReport.notes``) or what looks wrong
(``DataReport.warnings``); nothing is dropped or repaired silently.
"""

from __future__ import annotations

import os
import tomllib
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from fractions import Fraction
from pathlib import Path

import numpy as np

import drivefiles
from drivefiles import TimeHistory
from rigdrive.errors import InputError, UnitError

STANDARD_GRAVITY = 9.80665  # m/s^2, by definition (CGPM 1901)

# unit as written (after normalise_unit) -> (SI unit, factor to SI)
_SI_FACTORS: dict[str, tuple[str, float]] = {
    "g": ("m/s^2", STANDARD_GRAVITY),
    "G": ("m/s^2", STANDARD_GRAVITY),
    "m/s^2": ("m/s^2", 1.0),
    "mm/s^2": ("m/s^2", 1e-3),
    "cm/s^2": ("m/s^2", 1e-2),
    "ft/s^2": ("m/s^2", 0.3048),
    "m": ("m", 1.0),
    "mm": ("m", 1e-3),
    "cm": ("m", 1e-2),
    "um": ("m", 1e-6),
    "in": ("m", 0.0254),
    "N": ("N", 1.0),
    "kN": ("N", 1e3),
    "lbf": ("N", 4.4482216152605),
}

#: Resampling ratios must be representable as p/q with q <= this, to 1e-6 relative.
MAX_DENOMINATOR = 1000
RATIO_TOLERANCE = 1e-6


@dataclass(frozen=True)
class DataReport:
    """What preparing field data found and did.

    Attributes
    ----------
    notes
        Steps taken, in order (renames, unit conversions, resampling).
    warnings
        Findings the user should look at (clipping, unused map entries, unitless channels).
    """

    notes: tuple[str, ...] = ()
    warnings: tuple[str, ...] = ()

    def as_dict(self) -> dict[str, list[str]]:
        """Return ``{"notes": [...], "warnings": [...]}`` for JSON manifests."""
        return {"notes": list(self.notes), "warnings": list(self.warnings)}


def normalise_unit(unit: str) -> str:
    """Return ``unit`` in the spelling of the conversion table (``m/s²`` -> ``m/s^2``)."""
    text = unit.strip().replace("²", "^2").replace("µ", "u").replace("μ", "u")
    if text.endswith("/s2"):
        text = text[:-2] + "s^2"
    return text


def parse_channel_map(text_or_path: str | os.PathLike[str] | Mapping[str, str]) -> dict[str, str]:
    """Parse a channel map: file channel name -> rigdrive name.

    Parameters
    ----------
    text_or_path
        ``"LF=acc_z_FL,RF=acc_z_FR"`` as given on the command line, a path to a TOML file
        with a ``[channels]`` table, or a mapping (validated and copied).

    Returns
    -------
    dict
        The map.

    Raises
    ------
    InputError
        If an entry is malformed, a name is empty, a source is repeated, two sources map to
        one target, or the TOML file has no ``[channels]`` table of strings.
    FileNotFoundError
        If a path is given that does not exist.
    """
    if isinstance(text_or_path, Mapping):
        pairs = [(str(k), v) for k, v in text_or_path.items()]
        where = "channel map"
    elif isinstance(text_or_path, os.PathLike) or "=" not in str(text_or_path):
        path = Path(text_or_path)
        if not path.is_file():
            raise FileNotFoundError(
                f"{path}: no such channel map file (an inline map reads NAME=NAME,NAME=NAME)"
            )
        try:
            document = tomllib.loads(path.read_text(encoding="utf-8"))
        except (tomllib.TOMLDecodeError, UnicodeDecodeError) as exc:
            raise InputError(f"{path}: not a readable TOML channel map ({exc})") from exc
        table = document.get("channels")
        if not isinstance(table, dict):
            raise InputError(f"{path}: needs a [channels] table of file name = rigdrive name")
        pairs = list(table.items())
        where = str(path)
    else:
        pairs = []
        where = "channel map"
        for entry in str(text_or_path).split(","):
            if not entry.strip():
                continue
            source, sep, target = entry.partition("=")
            if not sep:
                raise InputError(f"{where}: entry {entry.strip()!r} is not of the form NAME=NAME")
            pairs.append((source, target))
    mapping: dict[str, str] = {}
    for source, target in pairs:
        if not isinstance(target, str):
            raise InputError(f"{where}: the target of {source!r} must be a string, got {target!r}")
        source, target = source.strip(), target.strip()
        if not source or not target:
            raise InputError(f"{where}: empty channel name in {source!r} = {target!r}")
        if source in mapping:
            raise InputError(f"{where}: channel {source!r} is mapped twice")
        mapping[source] = target
    targets = list(mapping.values())
    repeated = sorted({t for t in targets if targets.count(t) > 1})
    if repeated:
        raise InputError(f"{where}: several channels map to {', '.join(repeated)}")
    return mapping


def to_si(history: TimeHistory) -> tuple[TimeHistory, list[str]]:
    """Convert every channel to SI (m/s^2, m, N).

    Channels without a unit are kept as they are, with a note.

    Returns
    -------
    TimeHistory, list of str
        The converted history and one note per converted or unitless channel.

    Raises
    ------
    UnitError
        If a unit is not in the table; the message names the channel, the unit and the
        units that are known.
    """
    values = np.array(history.values)
    units: list[str] = []
    notes: list[str] = []
    for row, (name, unit) in enumerate(zip(history.names, history.units, strict=True)):
        spelled = normalise_unit(unit)
        if not spelled:
            units.append("")
            notes.append(f"{name} has no unit; kept as is (assumed SI)")
            continue
        if spelled not in _SI_FACTORS:
            raise UnitError(
                f"channel {name!r}: unknown unit {unit!r}; known: {', '.join(_SI_FACTORS)} "
                f"(or empty)"
            )
        si_unit, factor = _SI_FACTORS[spelled]
        if factor != 1.0:
            values[row] *= factor
            notes.append(f"converted {name} from {unit} to {si_unit} (x {factor:g})")
        units.append(si_unit)
    return (
        TimeHistory(values, history.fs, history.names, tuple(units), history.meta),
        notes,
    )


def resample(history: TimeHistory, fs: float) -> tuple[TimeHistory, str]:
    """Resample every channel to ``fs`` with a polyphase filter (``scipy.signal.resample_poly``).

    Parameters
    ----------
    history
        The data.
    fs
        The new sample rate in Hz.

    Returns
    -------
    TimeHistory, str
        The resampled history (its ``fs`` is exactly ``fs``) and a note saying what was done.

    Raises
    ------
    InputError
        If ``fs`` is not positive, or ``fs / history.fs`` is not a ratio p/q with
        q <= 1000 to within 1e-6 relative.
    """
    from scipy import signal

    if not np.isfinite(fs) or fs <= 0:
        raise InputError(f"the sample rate to resample to must be positive, got {fs!r}")
    if fs == history.fs:
        return history, f"kept {history.fs:g} Hz (no resampling needed)"
    ratio = fs / history.fs
    factor = Fraction(ratio).limit_denominator(MAX_DENOMINATOR)
    if abs(float(factor) - ratio) > RATIO_TOLERANCE * ratio:
        raise InputError(
            f"cannot resample from {history.fs:g} Hz to {fs:g} Hz: the ratio {ratio:.12g} is no "
            f"fraction p/q with q <= {MAX_DENOMINATOR} (best {factor}, off by "
            f"{abs(float(factor) - ratio) / ratio:.2g} relative, tolerance {RATIO_TOLERANCE:g})"
        )
    up, down = factor.numerator, factor.denominator
    values = signal.resample_poly(history.values, up, down, axis=-1)
    meta = dict(history.meta)
    meta["resampled_from_fs"] = history.fs
    resampled = TimeHistory(values, fs, history.names, history.units, meta)
    note = (
        f"resampled {_channel_list(history.names)} from {history.fs:g} Hz to {fs:g} Hz "
        f"(polyphase, up {up} / down {down})"
    )
    return resampled, note


def find_clipping(history: TimeHistory, min_run: int = 5) -> list[str]:
    """Find flat tops and bottoms that suggest a clipped sensor or amplifier.

    A run of at least ``min_run`` identical consecutive samples at the channel's maximum or
    minimum, or at a full scale given in ``history.meta["full_scale"]`` (one number for all
    channels, or a mapping of channel name to number; ``+-`` that value), is reported.

    Returns
    -------
    list of str
        One warning per channel and level, naming the value, the length and time of the
        longest run and how many runs there are.
    """
    if min_run < 2:
        raise InputError(f"min_run must be at least 2, got {min_run}")
    full_scale = history.meta.get("full_scale")
    warnings: list[str] = []
    for name, unit, samples in zip(history.names, history.units, history.values, strict=True):
        top, bottom = float(samples.max()), float(samples.min())
        suffix = f" {unit}" if unit else ""
        if top == bottom:
            warnings.append(
                f"{name} is constant at {top:.4g}{suffix} for the whole record (dead sensor?)"
            )
            continue
        levels = {top: "its maximum", bottom: "its minimum"}
        limit = full_scale.get(name) if isinstance(full_scale, Mapping) else full_scale
        if isinstance(limit, int | float) and limit > 0:
            levels.setdefault(float(limit), "full scale")
            levels.setdefault(-float(limit), "negative full scale")
        for level, label in levels.items():
            starts, lengths = _runs_at(samples, level)
            hits = lengths >= min_run
            if not hits.any():
                continue
            longest = int(np.argmax(np.where(hits, lengths, 0)))
            count = int(hits.sum())
            warnings.append(
                f"{name} is flat at {label} {level:.4g}{suffix} for {int(lengths[longest])} "
                f"samples at {starts[longest] / history.fs:.4g} s (clipped?)"
                + (f"; {count} such runs" if count > 1 else "")
            )
    return warnings


def prepare_field_data(history: TimeHistory, *, fs: float,
                       channel_map: Mapping[str, str] | str | os.PathLike[str] | None = None,
                       required: Sequence[str] = ()) -> tuple[TimeHistory, DataReport]:
    """Rename, convert to SI, check, resample and screen field data.

    Parameters
    ----------
    history
        The data as read from a file.
    fs
        The sample rate the result must have, in Hz.
    channel_map
        File name -> rigdrive name (or anything :func:`parse_channel_map` reads); names not
        in it are kept, entries not in the data give a warning.
    required
        Channels that must be present after renaming.

    Returns
    -------
    TimeHistory, DataReport
        The prepared data (every channel kept) and the report.

    Raises
    ------
    InputError
        If a required channel is missing (the message lists the missing and the available),
        renaming would give two channels one name, or the rate cannot be resampled.
    UnitError
        If a unit is unknown.
    """
    notes: list[str] = []
    warnings: list[str] = []
    if channel_map:
        mapping = parse_channel_map(channel_map)
        unused = [source for source in mapping if source not in history.names]
        if unused:
            warnings.append(
                f"channel map entries not in the data: {', '.join(unused)} "
                f"(available: {', '.join(history.names)})"
            )
        renames = {s: t for s, t in mapping.items() if s in history.names and s != t}
        new_names = [renames.get(n, n) for n in history.names]
        clashes = sorted({n for n in new_names if new_names.count(n) > 1})
        if clashes:
            raise InputError(
                f"renaming by the channel map gives several channels named {', '.join(clashes)}"
            )
        if renames:
            history = history.renamed(renames)
            notes.append("renamed " + ", ".join(f"{s} -> {t}" for s, t in renames.items()))
    history, unit_notes = to_si(history)
    notes.extend(unit_notes)
    missing = [name for name in required if name not in history.names]
    if missing:
        raise InputError(
            f"missing channels {', '.join(missing)}; available: {', '.join(history.names)}"
            + ("" if channel_map else " (a channel map renames file channels)")
        )
    extra = [name for name in history.names if required and name not in required]
    if extra:
        notes.append(f"kept channels not required: {', '.join(extra)}")
    # Clipping is looked for before resampling: the filter rounds off flat tops.
    warnings.extend(find_clipping(history))
    if fs != history.fs:
        history, note = resample(history, fs)
        notes.append(note)
    return history, DataReport(tuple(notes), tuple(warnings))


def load_field_data(path: str | os.PathLike[str], *, fs: float,
                    channel_map: Mapping[str, str] | str | os.PathLike[str] | None = None,
                    required: Sequence[str] = ()) -> tuple[TimeHistory, DataReport]:
    """Read a field file (any format ``drivefiles.read`` knows) and prepare it.

    See :func:`prepare_field_data` for the parameters, results and errors; in addition
    ``drivefiles.DriveFileError`` (and subclasses) for a damaged file and
    ``FileNotFoundError``.
    """
    history = drivefiles.read(path)
    prepared, report = prepare_field_data(
        history, fs=fs, channel_map=channel_map, required=required
    )
    read_note = (
        f"read {path}: {history.n_channels} channels, {history.n_samples} samples at "
        f"{history.fs:g} Hz ({history.duration:g} s)"
    )
    return prepared, DataReport((read_note, *report.notes), report.warnings)


def _channel_list(names: Sequence[str]) -> str:
    if len(names) <= 4:
        return ", ".join(names)
    return f"{len(names)} channels ({', '.join(names[:3])}, ...)"


def _runs_at(samples: np.ndarray, level: float) -> tuple[np.ndarray, np.ndarray]:
    """Return start index and length of every run of consecutive samples equal to ``level``.

    Only the samples at the level are indexed (a few, on a signal that is not clipped), not
    every run of the signal: on an hour of eight channels that is one comparison per
    sample instead of a dozen passes over index arrays as long as the signal.
    """
    at = np.flatnonzero(samples == level)
    if at.size == 0:
        return at, at
    breaks = np.flatnonzero(np.diff(at) != 1) + 1
    starts = at[np.concatenate(([0], breaks))]
    ends = at[np.concatenate((breaks - 1, [at.size - 1]))] + 1
    return starts, ends - starts
