"""Field data in, a clean SI time history out: select, rename, convert units, check, resample.

A channel map selects: only mapped channels (and channels already bearing rigdrive's names)
are read and checked, so a recording may hold other rasters, text and channels of any unit.
A control channel whose unit is missing or unknown is refused unless its unit is declared
(``[units]`` in the map file, or ``--units NAME=UNIT``); nothing is assumed SI. Drives are read
by :func:`load_drive` (lengths to m, anything else refused) and written by :func:`write_drive`.
Every step reports what it did (``DataReport.notes``) or what looks wrong
(``DataReport.warnings``); nothing is dropped or repaired silently.
"""

from __future__ import annotations

import math
import os
import tomllib
from collections.abc import Iterable, Mapping, Sequence
from dataclasses import dataclass
from fractions import Fraction
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np

import drivefiles
from drivefiles import TimeHistory
from rig_models import DRIVE_CHANNELS, GRAVITY, LENGTH_UNIT, channel_quantity, is_rigdrive_channel
from rigdrive.errors import InputError, UnitError

if TYPE_CHECKING:
    from rig_models import RigModel

__all__ = [
    "DRIVE_UNITS", "MAX_DENOMINATOR", "RATIO_TOLERANCE", "DataReport", "channel_key",
    "check_output_files", "declaration_tables", "declare_units", "describe_channels",
    "find_clipping", "load_drive", "load_field_data", "map_file_units", "names_by_key",
    "normalise_unit", "output_files", "parse_channel_map", "parse_units", "prepare_field_data",
    "read_mapped", "resample", "resolve_declared_units", "si_factor", "to_si", "write_drive",
]

# unit as written (after normalise_unit) -> (SI unit, factor to SI)
_SI_FACTORS: dict[str, tuple[str, float]] = {
    "g": ("m/s^2", GRAVITY),
    "G": ("m/s^2", GRAVITY),
    "gn": ("m/s^2", GRAVITY),
    "g0": ("m/s^2", GRAVITY),
    "mg": ("m/s^2", 1e-3 * GRAVITY),
    "m/s^2": ("m/s^2", 1.0),
    "mm/s^2": ("m/s^2", 1e-3),
    "cm/s^2": ("m/s^2", 1e-2),
    "ft/s^2": ("m/s^2", 0.3048),
    "in/s^2": ("m/s^2", 0.0254),
    "m": ("m", 1.0),
    "mm": ("m", 1e-3),
    "cm": ("m", 1e-2),
    "um": ("m", 1e-6),
    "in": ("m", 0.0254),
    "N": ("N", 1.0),
    "kN": ("N", 1e3),
    "lbf": ("N", 4.4482216152605),
}

# Spellings of acquisition systems (NI_UnitDescription, DAQmx, asammdf exports), lower case.
_UNIT_WORDS: dict[str, str] = {
    "meters": "m", "metres": "m", "meter": "m", "metre": "m", "millimeters": "mm",
    "millimetres": "mm", "millimeter": "mm", "millimetre": "mm", "inches": "in", "inch": "in",
    "newtons": "N", "newton": "N", "kilonewtons": "kN", "pounds": "lbf",
    "meterspersecondsquared": "m/s^2", "metrespersecondsquared": "m/s^2",
    "inchespersecondsquared": "in/s^2", "m/s/s": "m/s^2", "m*s^-2": "m/s^2", "m s^-2": "m/s^2",
    "ms^-2": "m/s^2", "m/sec^2": "m/s^2", "mm/s/s": "mm/s^2", "gs": "g",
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
    """Return ``unit`` in the spelling of the conversion table.

    Brackets and parentheses are dropped (``(g)``, ``[m/s^2]``), ``m/s²``, ``m/s2``,
    ``m·s⁻²``, ``m s^-2`` and words as acquisition systems write them (``Meters``,
    ``Millimeters``, ``Newtons``) are recognised.

    Parameters
    ----------
    unit
        A unit as a file writes it.
    """
    text = unit.strip()
    while len(text) >= 2 and (text[0], text[-1]) in (("(", ")"), ("[", "]")):
        text = text[1:-1].strip()
    text = (text.replace("²", "^2").replace("⁻²", "^-2").replace("·", "*")
            .replace("µ", "u").replace("μ", "u"))
    if text.endswith("/s2"):
        text = text[:-2] + "s^2"
    if text in _SI_FACTORS:
        return text
    key = text.lower()
    return _UNIT_WORDS.get(key) or _UNIT_WORDS.get(key.replace(" ", "")) or text


MapSource = str | os.PathLike[str] | Mapping[str, str]


def parse_channel_map(text_or_path: MapSource) -> dict[str, str]:
    """Parse a channel map: file channel name (or ``Group/Channel``) -> rigdrive name.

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
    where, pairs = _pairs(text_or_path, "channels", "channel map", "NAME=NAME")
    mapping = _checked(where, pairs)
    targets = list(mapping.values())
    repeated = sorted({t for t in targets if targets.count(t) > 1})
    if repeated:
        raise InputError(f"{where}: several channels map to {', '.join(repeated)}")
    return mapping


def parse_units(text_or_path: MapSource) -> dict[str, str]:
    """Parse unit declarations: channel (file name, ``Group/Channel`` or rigdrive name) -> unit.

    Parameters
    ----------
    text_or_path
        ``"LF=g,RF=g"`` as given to ``--units``, a TOML file with a ``[units]`` table (the
        channel map file may hold it), or a mapping.

    Returns
    -------
    dict
        The declarations; every unit is one :func:`to_si` knows.

    Raises
    ------
    InputError
        If an entry is malformed or repeated, or the TOML file has no ``[units]`` table.
    UnitError
        If a declared unit is unknown.
    FileNotFoundError
        If a path is given that does not exist.
    """
    where, pairs = _pairs(text_or_path, "units", "--units", "NAME=UNIT")
    declared = _checked(where, pairs)
    for name, unit in declared.items():
        if normalise_unit(unit) not in _SI_FACTORS:
            raise UnitError(f"{where}: unit {unit!r} declared for {name!r} is unknown; known: "
                            f"{', '.join(_SI_FACTORS)}")
    return declared


def declaration_tables(channel_map: MapSource | None,
                       units: MapSource | None) -> tuple[dict[str, str], dict[str, str]]:
    """The units declared for a file, in rising precedence: a map file's ``[units]`` table,
    then ``--units``.

    Parameters
    ----------
    channel_map
        A channel map as :func:`parse_channel_map` takes it; None: no map.
    units
        Declared units as :func:`parse_units` takes them; None: none.
    """
    return map_file_units(channel_map), (parse_units(units) if units else {})


_UNUSED_DECLARATIONS = "units declared for channels not in the file, not used"


def channel_key(inventory: drivefiles.FileInventory, name: str) -> str | None:
    """The ``Group/Channel`` key of the file's channel that ``name`` (a channel name or a
    key) names; None where no channel is so named.

    Parameters
    ----------
    inventory
        The file's channels.
    name
        What a map or a declaration calls the channel.

    Raises
    ------
    drivefiles.ChannelNotFoundError
        If the name alone is in several groups (the message lists the keys to use).
    """
    if inventory.contains(name):
        return inventory.find(name).key
    if any(c.name == name for c in inventory.channels):
        inventory.find(name)  # raises: the name is in several groups
    return None


def names_by_key(inventory: drivefiles.FileInventory, history: TimeHistory) -> dict[str, str]:
    """Channel key -> its name in ``history``, the whole file as ``drivefiles.read`` reads it
    (a bare name where it is unique, else ``Group/Channel``).

    Parameters
    ----------
    inventory
        The file's channels.
    history
        The file, read whole.
    """
    chosen = inventory.select(None)
    names = inventory.history_names(chosen, None)
    return {c.key: n for c, n in zip(chosen, names, strict=True) if n in history.names}


def resolve_declared_units(inventory: drivefiles.FileInventory,
                           tables: Sequence[Mapping[str, str]],
                           history_names: Mapping[str, str],
                           rigdrive_keys: Mapping[str, str] | None = None
                           ) -> tuple[dict[str, str], list[str]]:
    """Declared units under the names a history read from a file gives its channels.

    A declaration may name a channel by rigdrive's name, by the file's name or by its
    ``Group/Channel`` key, whichever way the map or the history spells it: each is found
    in the file once, so that one not applied is always one warned about. A later table
    overrides an earlier one channel by channel, however either spells the channel.

    Parameters
    ----------
    inventory
        The file's channels.
    tables
        Channel -> unit tables (:func:`declaration_tables`), in rising precedence.
    history_names
        Channel key -> the name the history read gives that channel (channels not read are
        absent).
    rigdrive_keys
        Rigdrive name -> the key of the file's channel that the map or the file gives it.

    Returns
    -------
    dict, list of str
        The units by the history's names, and one warning if some declarations name no
        channel of the file (the warning names the file's channels).

    Raises
    ------
    UnitError
        If one table declares one channel in two different units.
    drivefiles.ChannelNotFoundError
        If a declaration names, by a name that is in several groups, a channel that is read
        (the message lists the ``Group/Channel`` keys to use).
    """
    rigdrive_keys = rigdrive_keys or {}
    resolved: dict[str, str] = {}
    unused = []
    for table in tables:
        declared: dict[str, tuple[str, str]] = {}  # history name -> (as declared, unit)
        for name, unit in table.items():
            if name in rigdrive_keys:
                key = rigdrive_keys[name]
            elif inventory.contains(name):
                key = inventory.find(name).key
            else:
                matches = [c for c in inventory.channels if c.name == name]
                if not matches:
                    unused.append(name)
                elif any(c.key in history_names for c in matches):
                    inventory.find(name)  # raises: names the Group/Channel keys to use
                continue  # a name several channels have, none of them read here
            if key not in history_names:
                continue  # in the file, not read by this command
            target = history_names[key]
            if target in declared and not _same_unit(declared[target][1], unit):
                raise UnitError(f"channel {target!r} is declared in {declared[target][1]} (as "
                                f"{declared[target][0]}) and in {unit} (as {name})")
            declared[target] = (name, unit)
        resolved.update({target: unit for target, (_, unit) in declared.items()})
    warnings = [f"{_UNUSED_DECLARATIONS}: {', '.join(unused)} (it holds "
                f"{inventory.describe_names()})"] if unused else []
    return resolved, warnings


def _same_unit(a: str, b: str) -> bool:
    """Whether two known units are one (``g`` and ``G``, ``m/s^2`` and ``m/s²``)."""
    return _SI_FACTORS[normalise_unit(a)] == _SI_FACTORS[normalise_unit(b)]


def _with_unused_declarations(error: UnitError, report: DataReport) -> UnitError:
    """``error`` with the warning about declarations that named no channel, if there is
    one: a typo in a declaration is the likeliest cause of a unit missing."""
    unused = [w for w in report.warnings if w.startswith(_UNUSED_DECLARATIONS)]
    return UnitError(f"{error}; {unused[0]}") if unused else error


def map_file_units(channel_map: MapSource | None) -> dict[str, str]:
    """The ``[units]`` table of a channel map file (empty for inline maps or none).

    Parameters
    ----------
    channel_map
        A channel map as :func:`parse_channel_map` takes it; None: no map.
    """
    if channel_map is None or isinstance(channel_map, Mapping):
        return {}
    if not isinstance(channel_map, os.PathLike) and "=" in str(channel_map):
        return {}
    document = _toml(Path(channel_map), "channel map")
    return parse_units(Path(channel_map)) if "units" in document else {}


def _toml(path: Path, what: str) -> dict[str, Any]:
    if not path.is_file():
        form = "NAME=UNIT,NAME=UNIT" if what == "--units" else "NAME=NAME,NAME=NAME"
        raise FileNotFoundError(
            f"{path}: no such {what} file (an inline {what} reads {form})"
        )
    try:
        return tomllib.loads(path.read_text(encoding="utf-8"))
    except (tomllib.TOMLDecodeError, UnicodeDecodeError) as exc:
        raise InputError(f"{path}: not a readable TOML {what} ({exc})") from exc
    except OSError as exc:
        raise InputError(f"{path}: cannot read the {what}: {exc.strerror or exc}") from exc


def _pairs(text_or_path: MapSource, table_name: str, what: str,
           form: str) -> tuple[str, list[tuple[str, Any]]]:
    if isinstance(text_or_path, Mapping):
        return what, [(str(k), v) for k, v in text_or_path.items()]
    if isinstance(text_or_path, os.PathLike) or "=" not in str(text_or_path):
        path = Path(text_or_path)
        table = _toml(path, "channel map" if table_name == "channels" else what).get(table_name)
        if not isinstance(table, dict):
            raise InputError(f"{path}: needs a [{table_name}] table of {form.replace('=', ' = ')}")
        return str(path), list(table.items())
    pairs: list[tuple[str, Any]] = []
    for entry in str(text_or_path).split(","):
        if not entry.strip():
            continue
        source, sep, target = entry.partition("=")
        if not sep:
            raise InputError(f"{what}: entry {entry.strip()!r} is not of the form {form}")
        pairs.append((source, target))
    return what, pairs


def _checked(where: str, pairs: Sequence[tuple[str, Any]]) -> dict[str, str]:
    mapping: dict[str, str] = {}
    for source, target in pairs:
        if not isinstance(target, str):
            raise InputError(f"{where}: the value of {source!r} must be a string, got {target!r}")
        source, target = source.strip(), target.strip()
        if not source or not target:
            raise InputError(f"{where}: empty name in {source!r} = {target!r}")
        if source in mapping:
            raise InputError(f"{where}: channel {source!r} is given twice")
        mapping[source] = target
    return mapping


def to_si(history: TimeHistory, *,
          required: Sequence[str] = ()) -> tuple[TimeHistory, list[str]]:
    """Convert every channel to SI (m/s^2, m, N).

    Channels named as rigdrive's (``acc_*``, ``drive_*``, ``pan_*``) must hold their quantity:
    an acceleration in mm is refused. Other channels without a unit are kept as they are,
    with a note; ``required`` channels without a unit are refused.

    Parameters
    ----------
    history
        The channels, under their rigdrive names.
    required
        Channels that must have a unit (the control channels).

    Returns
    -------
    TimeHistory, list of str
        The converted history and one note per converted or unitless channel.

    Raises
    ------
    UnitError
        If a unit is unknown, a required channel has none, or a rigdrive channel's unit is
        not of its quantity; the message names the channel, the unit and how to declare one.
    """
    factors: list[float] = []
    units: list[str] = []
    notes: list[str] = []
    for name, unit in zip(history.names, history.units, strict=True):
        spelled = normalise_unit(unit)
        if not spelled:
            if name in required:
                raise UnitError(
                    f"channel {name!r} has no unit; declare it (--units {name}=UNIT, or a "
                    f"[units] table in the map file): it is never assumed SI"
                )
            units.append("")
            factors.append(1.0)
            notes.append(f"{name} has no unit; kept as is (assumed SI)")
            continue
        if spelled not in _SI_FACTORS:
            raise UnitError(
                f"channel {name!r}: unknown unit {unit!r}; known: {', '.join(_SI_FACTORS)} "
                f"(declare it with --units {name}=UNIT or a [units] table in the map file)"
            )
        si_unit, factor = _SI_FACTORS[spelled]
        expected = channel_quantity(name)
        if expected is not None and si_unit != expected[1]:
            raise UnitError(f"channel {name!r} is in {unit!r}, not an {expected[0]} "
                            f"(expected {expected[1]} or a unit of it)"
                            if expected[0] == "acceleration" else
                            f"channel {name!r} is in {unit!r}, not a {expected[0]} "
                            f"(expected {expected[1]} or a unit of it)")
        if factor != 1.0:
            notes.append(f"converted {name} from {unit} to {si_unit} (x {factor:g})")
        factors.append(factor)
        units.append(si_unit)
    if all(factor == 1.0 for factor in factors):  # SI already: the values as they are
        return history.with_values(history.values, units=units), notes
    values = history.values * np.array(factors)[:, np.newaxis]
    return (TimeHistory(values, history.fs, history.names, tuple(units), history.meta,
                        copy=False), notes)


def si_factor(unit: str) -> float | None:
    """The factor from ``unit`` to its SI unit (``mm`` -> 1e-3), None when unknown.

    Parameters
    ----------
    unit
        A unit in any spelling :func:`normalise_unit` knows.
    """
    known = _SI_FACTORS.get(normalise_unit(unit))
    return known[1] if known is not None else None


def declare_units(history: TimeHistory, declared: Mapping[str, str],
                  sources: Mapping[str, str] | None = None) -> tuple[TimeHistory, list[str]]:
    """Give channels whose file has no (or no known) unit the unit declared for them.

    Parameters
    ----------
    history
        The channels, under their rigdrive names.
    declared
        Channel -> unit, by rigdrive name or by the file's name (``Group/Channel``).
    sources
        rigdrive name -> the file's name it was mapped from.

    Returns
    -------
    TimeHistory, list of str
        The history with the declared units and one note per declaration used.

    Raises
    ------
    UnitError
        If a declaration contradicts a known unit the file gives (``g`` in the file,
        ``m/s^2`` declared), or two declarations of one channel differ.
    """
    sources = dict(sources or {})
    units = list(history.units)
    notes = []
    for row, name in enumerate(history.names):
        candidates = [declared[k] for k in dict.fromkeys((name, sources.get(name, name)))
                      if k in declared]
        if not candidates:
            continue
        unit = candidates[0]
        if not all(_same_unit(unit, other) for other in candidates[1:]):
            raise UnitError(f"channel {name!r} is declared in {' and '.join(candidates)}")
        given = units[row]
        if given and si_factor(given) is not None:
            if _SI_FACTORS[normalise_unit(given)] != _SI_FACTORS[normalise_unit(unit)]:
                raise UnitError(f"channel {name!r} is in {given!r} by its file, but declared "
                                f"{unit!r}; a declaration is for channels whose file has no "
                                f"known unit")
            continue
        units[row] = unit
        notes.append(f"{name} in {unit} as declared" + (f" (the file says {given!r})"
                                                        if given else ""))
    return history.with_values(history.values, history.names, units), notes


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
    if not 1 / MAX_DENOMINATOR <= ratio <= MAX_DENOMINATOR:  # a damaged DELTA_T, not a rate
        raise InputError(f"cannot resample from {history.fs:g} Hz to {fs:g} Hz: a factor of "
                         f"{ratio:.3g} is no resampling (is the file's sample rate right?)")
    factor = Fraction(ratio).limit_denominator(MAX_DENOMINATOR)
    if abs(float(factor) - ratio) > RATIO_TOLERANCE * ratio:
        raise InputError(
            f"cannot resample from {history.fs:g} Hz to {fs:g} Hz: the ratio {ratio:.12g} is no "
            f"fraction p/q with q <= {MAX_DENOMINATOR} (best {factor}, off by "
            f"{abs(float(factor) - ratio) / ratio:.2g} relative, tolerance {RATIO_TOLERANCE:g})"
        )
    up, down = factor.numerator, factor.denominator
    if up > MAX_DENOMINATOR:
        raise InputError(
            f"cannot resample from {history.fs:g} Hz to {fs:g} Hz: up by {up} is more than "
            f"{MAX_DENOMINATOR}, not a resampling of a measurement"
        )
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

    Parameters
    ----------
    history
        The channels to look at.
    min_run
        Shortest run of equal samples that counts as flat.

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
                       channel_map: MapSource | None = None, units: MapSource | None = None,
                       required: Sequence[str] = ()) -> tuple[TimeHistory, DataReport]:
    """Select, rename, declare units, convert to SI, check, resample and screen field data.

    Parameters
    ----------
    history
        The data as read from a file.
    fs
        The sample rate the result must have, in Hz.
    channel_map
        File name -> rigdrive name (or anything :func:`parse_channel_map` reads). Given, it
        selects: only mapped channels and channels already named as rigdrive's are kept;
        entries not in the data give a warning. None: every channel is kept.
    units
        Declared units (anything :func:`parse_units` reads); a map file's ``[units]`` table
        counts too.
    required
        Channels that must be present after renaming; each must have a known unit of its
        quantity (none is assumed).

    Returns
    -------
    TimeHistory, DataReport
        The prepared data and the report.

    Raises
    ------
    InputError
        If a required channel is missing (the message lists the missing and the available),
        or the rate cannot be resampled.
    UnitError
        If a unit is unknown, missing on a required channel, of the wrong quantity, or a
        declaration contradicts the file.
    """
    notes: list[str] = []
    warnings: list[str] = []
    map_table, given = declaration_tables(channel_map, units)
    declared = {**map_table, **given}
    mapping: dict[str, str] = {}
    if channel_map:
        mapping = parse_channel_map(channel_map)
        unused = [source for source in mapping if source not in history.names]
        if unused:
            warnings.append(
                f"channel map entries not in the data: {', '.join(unused)} "
                f"(available: {', '.join(history.names)})"
            )
        keep = [n for n in history.names if n in mapping
                or (is_rigdrive_channel(n) and n not in mapping.values())]
        dropped = [n for n in history.names if n not in keep]
        if dropped:
            notes.append(f"not mapped, not used: {_channel_list(dropped)}")
            history = history.select(keep)
        # A channel named as a map target is not kept: the names stay unique.
        renames = {s: t for s, t in mapping.items() if s in history.names and s != t}
        if renames:
            history = history.renamed(renames)
            notes.append("renamed " + ", ".join(f"{s} -> {t}" for s, t in renames.items()))
    missing = [name for name in required if name not in history.names]
    if missing:
        raise _missing_channels_error(missing, history.names, mapped=bool(channel_map))
    if declared:
        history, declared_notes = declare_units(history, declared,
                                                {t: s for s, t in mapping.items()})
        notes.extend(declared_notes)
    history, unit_notes = to_si(history, required=required)
    notes.extend(n for n in unit_notes if "assumed SI" not in n)
    warnings.extend(n for n in unit_notes if "assumed SI" in n)
    # Clipping is looked for before resampling: the filter rounds off flat tops.
    warnings.extend(find_clipping(history))
    if fs != history.fs:
        history, note = resample(history, fs)
        notes.append(note)
    return history, DataReport(tuple(notes), tuple(warnings))


def _missing_channels_error(missing: Sequence[str], available: Sequence[str], *,
                           mapped: bool) -> InputError:
    """The error for required channels a file lacks, naming those it has.

    Parameters
    ----------
    missing, available
        rigdrive names.
    mapped
        Whether a channel map was given (without one, the message says a map renames).
    """
    return InputError(f"missing channels {', '.join(missing)}; available: {', '.join(available)}"
                      + ("" if mapped else " (a channel map renames file channels)"))


def load_field_data(path: str | os.PathLike[str], *, fs: float,
                    channel_map: MapSource | None = None, units: MapSource | None = None,
                    required: Sequence[str] = (), only: Sequence[str] | None = None,
                    **read_options: str | None) -> tuple[TimeHistory, DataReport]:
    """Read the mapped channels of a field file (any format ``drivefiles.read`` knows) and
    prepare them (:func:`prepare_field_data`).

    Only the channels the map names, and channels already named as rigdrive's, are read
    and checked: other rasters, text channels and units in the file do no harm.

    Parameters
    ----------
    path
        The file.
    fs, channel_map, units, required
        As :func:`prepare_field_data`.
    only
        Read only these channels of the selection (:func:`read_mapped`); None: all of it.
    **read_options
        CSV only: ``delimiter``, ``decimal``, ``encoding`` (None: sniffed).

    Raises
    ------
    InputError, UnitError
        As :func:`prepare_field_data`; InputError also when no channel of the file is
        selected (the message lists the file's channels with group, rate and unit).
    drivefiles.DriveFileError
        For a damaged file, a channel named in several groups, or selected channels on
        different rasters.
    FileNotFoundError
        If the file (or the map file) does not exist.
    """
    history, mapping, report, declared = read_mapped(
        path, channel_map, read_options, only, required,
        declared=declaration_tables(channel_map, units))
    try:
        prepared, prepared_report = prepare_field_data(
            history, fs=fs, channel_map=mapping or None, units=declared or None,
            required=required)
    except UnitError as exc:
        raise _with_unused_declarations(exc, report) from exc
    return prepared, DataReport((*report.notes, *prepared_report.notes),
                                (*report.warnings, *prepared_report.warnings))


def load_drive(path: str | os.PathLike[str], *, fs: float | None = None,
               channel_map: MapSource | None = None, units: MapSource | None = None,
               **read_options: str | None) -> tuple[TimeHistory, DataReport]:
    """Read a drive file: ``drive_FL`` ... ``drive_RR`` in m, whatever length unit it is in.

    The one reader of drives (``rigdrive stream``, ``convert``, sessions, export): every
    length unit is converted to m, a drive in anything but a length (``m/s^2``) or without a
    unit (unless declared) is refused, and so is a drive at another rate than ``fs``.

    Parameters
    ----------
    path
        The file (any format ``drivefiles.read`` knows).
    fs
        The rate the rig plays, Hz; None: any rate.
    channel_map
        File name -> ``drive_*`` name, where the file names them otherwise.
    units
        Declared units (:func:`parse_units`), for files that do not say them.
    **read_options
        CSV only: ``delimiter``, ``decimal``, ``encoding``.

    Returns
    -------
    TimeHistory, DataReport
        The four drive channels in m at the file's rate; ``meta`` keeps the file's
        ``time_type`` and, where the file has one, ``full_scale`` per channel in m.

    Raises
    ------
    InputError
        If a drive channel is missing, or the rate is not ``fs``.
    UnitError
        If a drive channel's unit is not a length, unknown, or missing and not declared.
    drivefiles.DriveFileError
        For a damaged file.
    FileNotFoundError
        If the file does not exist.
    """
    history, mapping, report, declared = read_mapped(
        path, channel_map, read_options, declared=declaration_tables(channel_map, units))
    notes, warnings = list(report.notes), list(report.warnings)
    history = history.renamed(mapping)
    missing = [n for n in DRIVE_CHANNELS if n not in history.names]
    if missing:
        raise InputError(f"{path}: not a drive: missing channels {', '.join(missing)}; "
                         f"available: {', '.join(history.names)}")
    history = history.select(DRIVE_CHANNELS)
    if declared:
        history, declared_notes = declare_units(history, declared,
                                                {t: s for s, t in mapping.items()})
        notes.extend(declared_notes)
    file_units = history.units
    try:
        drive, unit_notes = to_si(history, required=DRIVE_CHANNELS)
    except UnitError as exc:
        raise _with_unused_declarations(UnitError(f"{path}: drive refused: {exc}"),
                                        report) from exc
    notes.extend(unit_notes)
    if fs is not None and not math.isclose(drive.fs, fs, rel_tol=1e-9):
        raise InputError(f"{path}: the drive is at {drive.fs:g} Hz, the rig plays {fs:g} Hz; "
                         f"a drive is never resampled silently (convert it first)")
    meta = dict(drive.meta)
    full_scale = meta.get("full_scale")
    if isinstance(full_scale, Mapping):
        sources = {t: s for s, t in mapping.items()}
        meta["full_scale"] = {
            name: float(full_scale[sources.get(name, name)]) * (si_factor(unit) or 1.0)
            for name, unit in zip(drive.names, file_units, strict=True)
            if sources.get(name, name) in full_scale
        }
    return (TimeHistory(drive.values, drive.fs, drive.names, drive.units, meta, copy=False),
            DataReport(tuple(notes), tuple(warnings)))


#: Units a drive can be written in, with their factor from m.
DRIVE_UNITS = {"m": 1.0, "mm": 1e3}


def output_files(path: str | os.PathLike[str], names: Sequence[str]) -> list[Path]:
    """The files a time history (a drive, a converted file) written at ``path`` makes: one
    DAC file per channel for a ``.dac`` name, a ``{channel}`` pattern or a folder
    (:func:`drivefiles.dac_paths`), else ``path`` itself.

    Parameters
    ----------
    path
        Where the history is to be written.
    names
        Its channels.
    """
    target = Path(path)
    if (target.suffix.lower() == ".dac" or not target.suffix
            or os.fspath(path).endswith(("/", os.sep)) or target.is_dir()):
        return drivefiles.dac_paths(path, names)
    return [target]


def check_output_files(path: str | os.PathLike[str], *, names: Sequence[str] | None = None,
                       inputs: Iterable[str | os.PathLike[str] | None] = (),
                       what: str = "the drive") -> list[Path]:
    """Check, before any work, that a drive (or any time history) can be written at
    ``path``: every file it makes (:func:`output_files`) can be written (format, folder),
    none is one of ``inputs``, none lies in a session folder.

    Parameters
    ----------
    path
        As :func:`write_drive`.
    names
        The channels (they name DAC files); default ``drive_FL`` ... ``drive_RR``.
    inputs
        Files the command reads: never written over.
    what
        The output's role, named in messages.

    Returns
    -------
    list of Path
        The files the drive will be written to.

    Raises
    ------
    InputError
        Naming the file and what is wrong with it.
    """
    from rigdrive.guards import check_output

    inputs = list(inputs)
    try:
        paths = output_files(path, DRIVE_CHANNELS if names is None else names)
    except drivefiles.DriveFileError as exc:
        raise InputError(str(exc)) from None
    for file in paths:
        check_output(file, inputs, what=what, extensions=drivefiles.WRITERS)
    return paths


def write_drive(drive: TimeHistory, path: str | os.PathLike[str], *,
                full_scale: float | Sequence[float] | None = None,
                model: RigModel | None = None, rate: float | None = None,
                allow_any_rate: bool = False, unit: str = "m",
                inputs: Iterable[str | os.PathLike[str] | None] = ()
                ) -> tuple[list[Path], TimeHistory]:
    """Write a drive as its controller plays it: the one writer of drives.

    RPC III (``.drv .rsp .tim .rpc``) as TIME_TYPE DRIVE, 16 bits of ``full_scale``; DAC as
    one file per channel (:func:`output_files`); CSV as it is. The drive is resampled
    first when ``rate`` is given. Every file is written under a temporary name and read back;
    with a ``model``, the limits are checked on the drive as read back (resampled, quantised,
    converted from ``unit``), and at its own rate too before it is resampled, and only a
    drive inside them takes the place of ``path``: nothing over a limit, nothing half-way,
    nothing over an input is written.

    Parameters
    ----------
    drive
        The drive channels in m.
    path
        The file (for DAC a folder, a ``{channel}`` pattern or ``x.dac``).
    full_scale
        RPC III full scale in m, one or one per channel; None: the model's stroke, without a
        model each channel's peak rounded up to a nice number.
    model
        The rig whose limits the written drive must keep; None: not checked.
    rate
        Resample to this rate first (polyphase), Hz.
    allow_any_rate
        Write RPC III at rates an MTS controller does not play.
    unit
        ``"m"`` or ``"mm"`` (for controllers that want millimetres).
    inputs
        Files the command read: refused as outputs.

    Returns
    -------
    list of Path, TimeHistory
        The written files and the drive as they read back (in m, at the written rate).

    Raises
    ------
    drivefiles.SampleRateError
        If an RPC III drive's rate is not an MTS rate (naming ``--rate`` and
        ``--allow-any-rate``).
    DriveLimitError
        If the drive as written leaves the rig's limits (nothing is written).
    InputError
        If ``unit`` is not m or mm, the rate cannot be resampled to, or ``path`` cannot be
        written (:func:`check_output_files`).
    """
    import contextlib

    from rigdrive.errors import DriveLimitError
    from rigdrive.inverse import check_limits

    if unit not in DRIVE_UNITS:
        raise InputError(f"drive unit must be one of {', '.join(DRIVE_UNITS)}, got {unit!r}")
    paths = check_output_files(path, names=drive.names, inputs=inputs)

    def refuse(violations: Sequence[object], what: str) -> None:
        if violations:
            raise DriveLimitError(f"{path}: {what}: " + "; ".join(map(str, violations)))

    if rate is not None:
        if model is not None and not math.isclose(rate, drive.fs, rel_tol=1e-9):
            # Checked at its own rate too: at a lower one the position loop and the differences
            # see less of the fast motion (at 256 Hz 0.6 of a 50 Hz acceleration).
            refuse(check_limits(drive, model), "the drive exceeds the rig's limits at "
                   f"{drive.fs:g} Hz, before it is resampled")
        drive, _ = resample(drive, rate)
    suffix = paths[0].suffix.lower()
    if suffix in drivefiles.RPC3_EXTENSIONS and not allow_any_rate and not any(
            math.isclose(drive.fs, r, rel_tol=1e-9) for r in drivefiles.MTS_SAMPLE_RATES):
        raise drivefiles.SampleRateError(
            f"{path}: {drive.fs:g} Hz is not a rate an MTS controller plays ("
            f"{', '.join(f'{r:g}' for r in drivefiles.MTS_SAMPLE_RATES)} Hz): resample the "
            f"drive (--rate HZ) or write it anyway (--allow-any-rate)"
        )
    if full_scale is None and model is not None:
        full_scale = model.rig.stroke
    factor = DRIVE_UNITS[unit]
    written = drive.with_values(drive.values if factor == 1.0 else drive.values * factor,
                                units=(unit,) * drive.n_channels)
    with contextlib.ExitStack() as renames:
        # Each file goes to a temporary name first and is renamed only when all are checked.
        temporaries = [renames.enter_context(drivefiles.atomic_path(p)) for p in paths]
        if suffix in drivefiles.RPC3_EXTENSIONS:
            scales = None if full_scale is None else np.multiply(full_scale, factor).tolist()
            try:
                drivefiles.write_rpc3(written, temporaries[0], full_scale=scales,
                                      time_type="DRIVE", allow_any_rate=True)
            except drivefiles.FullScaleError:
                # Beyond the stroke (the full scale): every limit it leaves, not the first value.
                if model is not None:
                    refuse(check_limits(drive, model), "the drive exceeds the rig's limits")
                raise  # naming the file asked for (atomic_path)
        elif suffix == ".dac":
            for name, temporary in zip(drive.names, temporaries, strict=True):
                drivefiles.write_dac(written.select([name]), temporary)
        else:
            drivefiles.WRITERS[suffix](written, temporaries[0])
        read = [drivefiles.READERS[suffix](t).values for t in temporaries]
        read_back = read[0] if len(read) == 1 else np.vstack(read)  # no copy of one file
        played = TimeHistory(read_back if factor == 1.0 else read_back / factor, drive.fs,
                             drive.names, (LENGTH_UNIT,) * drive.n_channels, dict(drive.meta),
                             copy=False)
        if model is not None:
            refuse(check_limits(played, model), "the drive as written exceeds the rig's "
                   f"limits (checked on the {suffix} file as it reads back)")
    return paths, played


def read_mapped(path: str | os.PathLike[str], channel_map: MapSource | None,
                 read_options: Mapping[str, str | None], only: Sequence[str] | None = None,
                 required: Sequence[str] = (), *, declared: Sequence[Mapping[str, str]] = ()
                 ) -> tuple[TimeHistory, dict[str, str], DataReport, dict[str, str]]:
    """Read the channels a map selects: its sources present in the file, and the channels
    already named as rigdrive's.

    Parameters
    ----------
    path
        The file.
    channel_map
        A channel map as :func:`parse_channel_map` takes it; None: only the channels already named
        as rigdrive's.
    read_options
        CSV options (``delimiter``, ``decimal``, ``encoding``), as :func:`drivefiles.read` takes
        them.
    only
        Of the selection, read only the channels of these rigdrive names (a command that
        uses no others: the rest are left out, and said to be); None: all of it.
    required
        With ``only``: channels the selection must hold, checked before anything is left out
        (so that the message lists every channel there is).
    declared
        Tables of declared units in rising precedence (:func:`declaration_tables`),
        resolved by :func:`resolve_declared_units`: those that name no channel of the file
        are warned about, as map entries are.

    Returns
    -------
    TimeHistory, dict, DataReport, dict
        The channels under the file's names, the map restricted to what was read, what was
        read and left out, and the declared units under the history's (or rigdrive's)
        names, as :func:`declare_units` takes them.

    Raises
    ------
    InputError
        If nothing is selected (the message lists the file's channels), or with ``only``
        a required channel is missing.
    drivefiles.DriveFileError
        As :func:`drivefiles.read`.
    """
    inventory = drivefiles.inventory(path, **read_options)
    mapping = parse_channel_map(channel_map) if channel_map else {}
    present: list[str] = []
    unused: list[str] = []
    for source in mapping:
        if channel_key(inventory, source) is not None:
            present.append(source)
        else:
            unused.append(source)
    names = [c.name for c in inventory.channels]
    rigdrive_keys = {**{c.name: c.key for c in inventory.channels
                        if is_rigdrive_channel(c.name) and names.count(c.name) == 1},
                     **{mapping[s]: inventory.find(s).key for s in present}}
    own = [c.name for c in inventory.channels if is_rigdrive_channel(c.name)
           and names.count(c.name) == 1 and c.name not in mapping.values()
           and c.name not in present]
    unused_here = []
    if only is not None:
        chosen = [mapping[s] for s in present] + own  # the selection under rigdrive's names
        missing = [n for n in required if n not in chosen]
        if missing:  # named against the whole selection, as if it had been read
            raise _missing_channels_error(missing, chosen, mapped=bool(channel_map))
        unused_here = [s for s in present if mapping[s] not in only] + [
            n for n in own if n not in only]
        present = [s for s in present if mapping[s] in only]
        own = [n for n in own if n in only]
    selection = present + own
    if not selection:
        raise InputError(
            f"{path}: no channel is selected: name the file's channels in a channel map "
            f"(--map FILE=acc_z_FL,...); the file holds {describe_channels(inventory)}"
        )
    history = drivefiles.read(path, selection, **read_options)
    units, unit_warnings = resolve_declared_units(
        inventory, declared, {inventory.find(s).key: s for s in selection}, rigdrive_keys)
    read = {inventory.find(key).key for key in (*selection, *unused_here)}
    ignored = [c.key for c in inventory.channels if c.key not in read]
    notes = [f"read {path}: {history.n_channels} channels, {history.n_samples} samples at "
             f"{history.fs:g} Hz ({history.duration:g} s)"]
    if unused_here:
        notes.append(f"not used by this command, not read: {_channel_list(unused_here)}")
    if ignored:
        notes.append(f"not mapped, not read: {_channel_list(ignored)}")
    warnings = []
    if unused:
        warnings.append(f"channel map entries not in the file: {', '.join(unused)} "
                        f"(it holds {inventory.describe_names()})")
    warnings.extend(unit_warnings)
    return (history, {s: mapping[s] for s in present}, DataReport(tuple(notes), tuple(warnings)),
            units)


def describe_channels(inventory: drivefiles.FileInventory, limit: int = 12) -> str:
    """``name (group, rate, unit)`` of a file's channels, for messages; at most ``limit``.

    Parameters
    ----------
    inventory
        The file's channels (:func:`drivefiles.inventory`).
    limit
        Channels named at most; more are counted.
    """
    parts = []
    problems = []
    for info in inventory.channels[:limit]:
        raster = info.raster
        if raster is not None and raster.fs is not None:
            rate = f"{raster.fs:g} Hz"
        else:
            rate = "no uniform time base"
            problems.append(raster.problem if raster is not None else "no time channel")
        what = [info.group] if info.group else []
        what += [rate, info.unit or "no unit"] + ([] if info.numeric else ["text"])
        parts.append(f"{info.key} ({', '.join(what)})")
    more = len(inventory.channels) - limit
    return (", ".join(parts) + (f" and {more} more" if more > 0 else "")
            + (f"; {problems[0]}" if problems else ""))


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
