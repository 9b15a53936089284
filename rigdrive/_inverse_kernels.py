"""Compiled kernels of :mod:`rigdrive.inverse`, its limit guard and the band limit of
:mod:`rigdrive.metrics` (numba; imported at the first use).

Blocks are time-major, ``(n, 4)``: the four lanes of one sample (the vertical coordinates
Z, phi, theta, alpha, or the four wheels) lie side by side, and each recursion runs over
time once with its state in registers, as 4-tuples. Hand-written because scipy's filters make
one pass through memory per section and channel (about seventy for the whole chain); here
the fill and the high-pass are one pass, the chain one, and the zero-phase band limit one
forward and one back.

Every kernel is compiled on its first call and cached on disk (``cache=True``), and releases
the GIL, so that blocks run on several cores. Kernels are compiled with LLVM's SLP vectoriser,
which packs the four lanes into vector instructions (the low-pass, advance and fade of an hour
of four channels took 0.30 s without it and 0.05 s with it).
"""

from __future__ import annotations

from collections.abc import Callable
from typing import TYPE_CHECKING, Any, TypeVar, cast

import numba
import numpy as np
import numpy.typing as npt
from numba.core import config as _numba_config
from numba.core.compiler_lock import global_compiler_lock

if TYPE_CHECKING:
    from rigdrive.inverse import _ChainCoefficients as ChainCoefficients
    from rigdrive.inverse import _IntegratorStage as IntegratorStage
    from rigdrive.inverse import _Lanes as Lanes
    from rigdrive.inverse import _Pair as Pair
    from rigdrive.inverse import _Section as Section

FloatArray = npt.NDArray[np.float64]
BoolArray = npt.NDArray[np.bool_]

_Function = TypeVar("_Function", bound=Callable[..., Any])

#: numba's switches, set at run time (mypy does not see them).
numba_config: Any = _numba_config

FLIGHTS_NONE, FLIGHTS_FIND, FLIGHTS_GIVEN = 0, 1, 2
"""What :func:`causal_chain` does about flights: nothing (the linear inverse), find them
from the tyre forces, or take them as given."""


def _kernel(function: _Function) -> _Function:
    # FMA contraction only; no reassociation, so that results do not depend on vector width.
    dispatcher: Any = numba.njit(cache=True, nogil=True, error_model="numpy",
                                 fastmath={"contract"})(function)
    compile_scalar = dispatcher.compile

    def compile_packed(signature: Any) -> Any:
        # numba leaves LLVM's SLP vectoriser off by default since it miscompiled some code
        # (numba PR 8852, 2023); it reads the switch whenever it optimises a module, so it is
        # on while a kernel compiles, under the compiler lock every compilation holds.
        with global_compiler_lock:
            default = numba_config.SLP_VECTORIZE
            numba_config.SLP_VECTORIZE = 1
            try:
                return compile_scalar(signature)
            finally:
                numba_config.SLP_VECTORIZE = default

    dispatcher.compile = compile_packed
    return cast(_Function, dispatcher)


def _inline(function: _Function) -> _Function:
    return cast(_Function, numba.njit(inline="always", error_model="numpy",
                                      fastmath={"contract"})(function))


@_kernel
def ready() -> bool:  # pragma: no cover - compiled
    """True. Its first call makes numba's one-time set-up, as any kernel's would
    (:func:`rigdrive.inverse.prepare_kernels`)."""
    return True


# -- four lanes as 4-tuples ---------------------------------------------------------------------

@_inline
def _add(a: Lanes, b: Lanes) -> Lanes:  # pragma: no cover - compiled
    return (a[0] + b[0], a[1] + b[1], a[2] + b[2], a[3] + b[3])


@_inline
def _sub(a: Lanes, b: Lanes) -> Lanes:  # pragma: no cover - compiled
    return (a[0] - b[0], a[1] - b[1], a[2] - b[2], a[3] - b[3])


@_inline
def _mul(a: Lanes, b: Lanes) -> Lanes:  # pragma: no cover - compiled
    return (a[0] * b[0], a[1] * b[1], a[2] * b[2], a[3] * b[3])


@_inline
def _fma(a: Lanes, b: Lanes, c: Lanes) -> Lanes:  # pragma: no cover - compiled
    """``a * b + c`` lane by lane."""
    return (a[0] * b[0] + c[0], a[1] * b[1] + c[1], a[2] * b[2] + c[2], a[3] * b[3] + c[3])


@_inline
def _scale(s: float, x: Lanes) -> Lanes:  # pragma: no cover - compiled
    return (s * x[0], s * x[1], s * x[2], s * x[3])


@_inline
def _axpy(s: float, x: Lanes, y: Lanes) -> Lanes:  # pragma: no cover - compiled
    """``s * x + y`` for a scalar ``s``."""
    return (s * x[0] + y[0], s * x[1] + y[1], s * x[2] + y[2], s * x[3] + y[3])


@_inline
def _combine(columns: tuple[Lanes, ...], x: Lanes, first: int,
             y: Lanes) -> Lanes:  # pragma: no cover - compiled
    """``y + sum_k x[k] * columns[first + k]`` over the four entries of ``x``."""
    y = _axpy(x[0], columns[first], y)
    y = _axpy(x[1], columns[first + 1], y)
    y = _axpy(x[2], columns[first + 2], y)
    return _axpy(x[3], columns[first + 3], y)


@_inline
def _product(columns: tuple[Lanes, ...], x: Lanes, first: int
             ) -> Lanes:  # pragma: no cover - compiled
    """``sum_k x[k] * columns[first + k]``."""
    y = _scale(x[0], columns[first])
    y = _axpy(x[1], columns[first + 1], y)
    y = _axpy(x[2], columns[first + 2], y)
    return _axpy(x[3], columns[first + 3], y)


@_inline
def _dot(row: tuple[float, ...], x: Lanes, first: int) -> float:  # pragma: no cover - compiled
    return row[first] * x[0] + row[first + 1] * x[1] + row[first + 2] * x[2] + row[first + 3] * x[3]


@_inline
def _load(x: FloatArray, j: int) -> Lanes:  # pragma: no cover - compiled
    return (x[j, 0], x[j, 1], x[j, 2], x[j, 3])


@_inline
def _store(x: FloatArray, j: int, value: Lanes) -> None:  # pragma: no cover - compiled
    x[j, 0] = value[0]
    x[j, 1] = value[1]
    x[j, 2] = value[2]
    x[j, 3] = value[3]


# -- second-order sections ----------------------------------------------------------------------

@_inline
def _section(section: Section, x: Lanes, z0: Lanes, z1: Lanes
             ) -> tuple[Lanes, Lanes, Lanes]:  # pragma: no cover - compiled
    """Transposed direct form II, as ``scipy.signal.sosfilt``: output and new state."""
    y = _axpy(section[0], x, z0)
    return (y, _axpy(-section[4], y, _axpy(section[1], x, z1)),
            _axpy(-section[5], y, _scale(section[2], x)))


@_inline
def _pair(sections: Pair, x: Lanes, z: tuple[Lanes, Lanes, Lanes, Lanes]
          ) -> tuple[Lanes, tuple[Lanes, Lanes, Lanes, Lanes]]:  # pragma: no cover - compiled
    """Two sections in series."""
    y, a0, a1 = _section(sections[0], x, z[0], z[1])
    y, b0, b1 = _section(sections[1], y, z[2], z[3])
    return y, (a0, a1, b0, b1)


@_inline
def _steady(steady: tuple[tuple[float, float], ...], first: int, x: Lanes
            ) -> tuple[Lanes, Lanes, Lanes, Lanes]:  # pragma: no cover - compiled
    """The state of sections ``first, first + 1`` of a cascade for a constant input ``x``
    (``scipy.signal.sosfilt_zi`` times ``x``)."""
    return (_scale(steady[first][0], x), _scale(steady[first][1], x),
            _scale(steady[first + 1][0], x), _scale(steady[first + 1][1], x))


@_inline
def _four_sections_pass(x: FloatArray, sections: tuple[Pair, Pair],
                  steady: tuple[tuple[float, float], ...], forward: bool
                  ) -> None:  # pragma: no cover - compiled
    """Four sections over ``(n, 4)`` in place, forward or backward in time, from the steady
    state of the first sample met (``sosfiltfilt``'s ``padtype=None``)."""
    n = x.shape[0]
    start = _load(x, 0 if forward else n - 1)
    z = _steady(steady, 0, start)
    w = _steady(steady, 2, start)
    for step in range(n):
        j = step if forward else n - 1 - step
        y, z = _pair(sections[0], _load(x, j), z)
        y, w = _pair(sections[1], y, w)
        _store(x, j, y)


@_kernel
def zero_phase_four_sections(x: FloatArray, sections: tuple[Pair, Pair],
                             steady: tuple[tuple[float, float], ...]
                             ) -> None:  # pragma: no cover - compiled
    """``scipy.signal.sosfiltfilt(sections, x, axis=0, padtype=None)`` in place, for four
    sections (the inversion's low-pass, the metrics' band-pass) on four lanes."""
    if x.shape[0] > 0:
        _four_sections_pass(x, sections, steady, True)
        _four_sections_pass(x, sections, steady, False)


# -- the block's input --------------------------------------------------------------------------

@_kernel
def linear_trend(values: FloatArray) -> tuple[FloatArray, FloatArray]:  # pragma: no cover
    """Mean and slope (per sample) of each row of ``(4, n)``'s least-squares line, in one pass.

    The coefficients of :func:`rigdrive.metrics.remove_linear_trend`, without its detrended
    copy: the blocks subtract the line as they are filled.
    """
    n = values.shape[1]
    centre = (n - 1) / 2.0
    total = (0.0, 0.0, 0.0, 0.0)
    moment = (0.0, 0.0, 0.0, 0.0)
    for k in range(n):
        x = (values[0, k], values[1, k], values[2, k], values[3, k])
        total = _add(total, x)
        moment = _axpy(k - centre, x, moment)
    spread = n * (n * n - 1.0) / 12.0  # sum of (k - centre)^2
    mean = np.empty(4)
    slope = np.empty(4)
    for r in range(4):
        mean[r] = total[r] / n
        slope[r] = moment[r] / spread if spread > 0.0 else 0.0
    return mean, slope


@_kernel
def mirrored_lanes(rows: FloatArray, pad: int, lanes: FloatArray) -> None:  # pragma: no cover
    """Four signals ``(4, n)`` into the lanes of ``(n + 2 pad, 4)``, each without its
    least-squares line (:func:`linear_trend`) and mirrored over ``pad`` samples at either end
    (scipy's even extension: ``x[pad], ..., x[1]`` before, ``x[n - 2], ..., x[n - 1 - pad]``
    after). What :func:`zero_phase_four_sections` band-limits."""
    n = rows.shape[1]
    mean, slope = linear_trend(rows)
    centre = (n - 1) / 2.0
    for lane in range(4):
        for k in range(n):
            lanes[pad + k, lane] = rows[lane, k] - mean[lane] - slope[lane] * (k - centre)
        for i in range(pad):
            lanes[i, lane] = lanes[2 * pad - i, lane]
            lanes[pad + n + i, lane] = lanes[pad + n - 2 - i, lane]


@_inline
def _prepared_sample(source: FloatArray, i: int, mean: FloatArray, slope: FloatArray,
                     fade: FloatArray, mixing: FloatArray,
                     centre: float) -> Lanes:  # pragma: no cover - compiled
    """``mixing @ (window * (source - line))[:, i]`` (the window of :func:`_window_at`)."""
    a = (source[0, i] - mean[0] - slope[0] * (i - centre),
         source[1, i] - mean[1] - slope[1] * (i - centre),
         source[2, i] - mean[2] - slope[2] * (i - centre),
         source[3, i] - mean[3] - slope[3] * (i - centre))
    w = _window_at(fade, source.shape[1], i)
    return (w * (mixing[0, 0] * a[0] + mixing[0, 1] * a[1] + mixing[0, 2] * a[2]
                 + mixing[0, 3] * a[3]),
            w * (mixing[1, 0] * a[0] + mixing[1, 1] * a[1] + mixing[1, 2] * a[2]
                 + mixing[1, 3] * a[3]),
            w * (mixing[2, 0] * a[0] + mixing[2, 1] * a[1] + mixing[2, 2] * a[2]
                 + mixing[2, 3] * a[3]),
            w * (mixing[3, 0] * a[0] + mixing[3, 1] * a[1] + mixing[3, 2] * a[2]
                 + mixing[3, 3] * a[3]))


@_kernel
def fill_block(source: FloatArray, first: int, count: int, offset: int, mean: FloatArray,
               slope: FloatArray, fade: FloatArray, mixing: FloatArray, block: FloatArray,
               highpass: Pair, backward: bool) -> None:  # pragma: no cover - compiled
    """One block of the prepared target, time-major and mapped onto the vertical coordinates:
    ``block[offset + k] = mixing @ (window * (source - line))[:, first + k]`` for
    ``k < count``, zero elsewhere (the tapered target rests outside its span), the window
    made from ``fade`` (:func:`_window_at`); with ``backward`` also through the high-pass
    from the last sample to the first, from rest."""
    centre = (source.shape[1] - 1) / 2.0
    n = block.shape[0]
    zero = (0.0, 0.0, 0.0, 0.0)
    z = (zero, zero, zero, zero)
    for step in range(n):
        j = n - 1 - step
        k = j - offset
        value = zero
        if 0 <= k < count:
            value = _prepared_sample(source, first + k, mean, slope, fade, mixing, centre)
        if backward:
            value, z = _pair(highpass, value, z)
        _store(block, j, value)


@_kernel
def backward_from_rest(x: FloatArray, highpass: Pair) -> None:  # pragma: no cover - compiled
    """Two sections over ``(n, 4)`` from the last sample to the first, from rest, in place."""
    zero = (0.0, 0.0, 0.0, 0.0)
    z = (zero, zero, zero, zero)
    for step in range(x.shape[0]):
        j = x.shape[0] - 1 - step
        y, z = _pair(highpass, _load(x, j), z)
        _store(x, j, y)


# -- steps 1-4 ----------------------------------------------------------------------------------

@_inline
def _stage(stage: IntegratorStage, x0: Lanes, x1: Lanes, total: Lanes, u: Lanes
           ) -> tuple[Lanes, Lanes, Lanes]:  # pragma: no cover - compiled
    """One trapezoidal step of an :class:`IntegratorStage` on four lanes: new states and
    output."""
    t = stage.transition
    g = stage.input_gain
    y0 = _axpy(t[0], x0, _axpy(t[1], x1, _scale(g[0], total)))
    y1 = _axpy(t[2], x0, _axpy(t[3], x1, _scale(g[1], total)))
    return y0, y1, _axpy(stage.feedback[0], y0, _axpy(stage.feedback[1], y1, u))


@_inline
def _record_pans(j: int, flying: BoolArray, countdown: npt.NDArray[np.int64], gap: int,
                 hub: tuple[Lanes, Lanes, Lanes, Lanes],
                 now: tuple[Lanes, Lanes, Lanes, Lanes],
                 before: tuple[Lanes, Lanes, Lanes, Lanes], pan: FloatArray,
                 pan_rate: FloatArray) -> None:  # pragma: no cover - compiled
    """Keep the pan and its rate where a flight path will need them: from the sample before
    a flight to ``gap + 1`` samples after it (a later flight within ``gap`` joins it).
    ``now`` and ``before`` hold ``q, qd, deflection, deflection rate`` of this sample and
    the one before."""
    position = _combine(hub, now[0], 0, now[2])
    velocity = _combine(hub, now[1], 0, now[3])
    for w in range(4):
        if flying[j, w]:
            if countdown[w] == 0 and j > 0:  # take-off: the path starts a sample back
                pan[j - 1, w] = _combine(hub, before[0], 0, before[2])[w]
                pan_rate[j - 1, w] = _combine(hub, before[1], 0, before[3])[w]
            countdown[w] = gap + 2
        if countdown[w] > 0:
            pan[j, w] = position[w]
            pan_rate[j, w] = velocity[w]
            countdown[w] -= 1


@_kernel
def causal_chain(vertical: FloatArray, c: ChainCoefficients, command: FloatArray,
                 flights: int, flying: BoolArray, pan: FloatArray, pan_rate: FloatArray,
                 gap: int) -> bool:  # pragma: no cover - compiled
    """Steps 1-4 over a block from rest: vertical accelerations ``(n, 4)`` -> command per
    wheel ``(n, 4)``.

    ``flights`` (:data:`FLIGHTS_NONE`, :data:`FLIGHTS_FIND`, :data:`FLIGHTS_GIVEN`):
    with ``FIND`` the kernel writes ``flying = force < c.flight_floor``; with ``GIVEN`` it
    reads ``flying``. Either way it records the pan and its rate where a flight path will
    need them (from the sample before each flight to ``gap + 1`` samples after it) and
    nowhere else. Returns whether any wheel flies anywhere in the block.

    The command's share of ``du/dt`` is a fourth-order central difference (second order and
    one-sided at the two samples of either end, as ``numpy.gradient``), written once the
    force two samples later is known. ``command`` may be ``vertical`` itself: sample ``j`` is
    read before its command is written, and only commands before ``j`` are revisited.
    """
    n = vertical.shape[0]
    zero = (0.0, 0.0, 0.0, 0.0)
    s0, s1, i0, i1 = zero, zero, zero, zero
    previous_shaped = zero
    lateral = zero
    previous_load0, previous_load1 = 0.0, 0.0
    deflection = zero
    u1, u2, u3, u4 = zero, zero, zero, zero  # the last four forces
    first_forces = np.zeros((3, 4))
    previous = (zero, zero, zero, zero)  # q, qd, deflection, rate of the sample before
    anywhere = False
    countdown = np.zeros(4, dtype=np.int64)
    gain = _scale(c.sample_rate, c.command_from_force_rate)
    central = _scale(1.0 / 12.0, gain)
    rate_weight, accel_weight = c.command_weights
    for j in range(n):
        a = _load(vertical, j)
        shaped, s0, s1 = _section(c.shaping, a, s0, s1)
        i0, i1, qdd = _stage(c.integrating, i0, i1, _add(previous_shaped, shaped), shaped)
        previous_shaped = shaped
        q, qd = i0, i1
        load0 = (_dot(c.lateral_load[0], q, 0) + _dot(c.lateral_load[0], qd, 4)
                 + _dot(c.lateral_load[0], qdd, 8))
        load1 = (_dot(c.lateral_load[1], q, 0) + _dot(c.lateral_load[1], qd, 4)
                 + _dot(c.lateral_load[1], qdd, 8))
        total0, total1 = previous_load0 + load0, previous_load1 + load1
        previous_load0, previous_load1 = load0, load1
        lateral = _axpy(total0, c.lateral_input[0], _axpy(
            total1, c.lateral_input[1], _product(c.lateral_transition, lateral, 0)))
        u = _combine(c.force_vertical, q, 0, _combine(
            c.force_vertical, qd, 4, _combine(c.force_vertical, qdd, 8,
                                              _product(c.force_lateral, lateral, 0))))
        deflection = _fma(c.tyre_transition, deflection, _mul(c.tyre_input, _add(u1, u)))
        rate = _fma(c.tyre_rate[0], u, _mul(c.tyre_rate[1], deflection))
        motion = _axpy(accel_weight, qdd, _axpy(rate_weight, qd, q))
        _store(command, j, _combine(c.hub, motion, 0, _fma(c.command_from_rate, rate,
                                                            deflection)))
        if j < 3:
            for w in range(4):
                first_forces[j, w] = u[w]
        if j >= 4:
            difference = _axpy(8.0, _sub(u1, u3), _sub(u4, u))
            _store(command, j - 2, _fma(central, difference, _load(command, j - 2)))
        if flights != FLIGHTS_NONE:
            if flights == FLIGHTS_FIND:
                floor = c.flight_floor
                flying[j, 0] = u[0] < floor[0]
                flying[j, 1] = u[1] < floor[1]
                flying[j, 2] = u[2] < floor[2]
                flying[j, 3] = u[3] < floor[3]
            off = flying[j, 0] | flying[j, 1] | flying[j, 2] | flying[j, 3]
            anywhere |= off
            if countdown[0] | countdown[1] | countdown[2] | countdown[3] or off:
                _record_pans(j, flying, countdown, gap, c.hub, (q, qd, deflection, rate),
                             previous, pan, pan_rate)
            previous = (q, qd, deflection, rate)
        u4, u3, u2, u1 = u3, u2, u1, u
    # The two samples at either end: the lower-order differences of numpy.gradient.
    last_forces = (u3, u2, u1)  # samples n - 3, n - 2, n - 1
    for m in range(min(2, n)):
        _add_end_rate(command, m, first_forces, last_forces, gain)
    for m in range(max(n - 2, 2), n):
        _add_end_rate(command, m, first_forces, last_forces, gain)
    return anywhere


@_inline
def _add_end_rate(command: FloatArray, m: int, first_forces: FloatArray,
                  last_forces: tuple[Lanes, Lanes, Lanes],
                  gain: Lanes) -> None:  # pragma: no cover - compiled
    n = command.shape[0]
    low, high = max(m - 1, 0), min(m + 1, n - 1)
    for w in range(4):
        high_force = first_forces[high, w] if high < 3 else last_forces[high - n + 3][w]
        low_force = first_forces[low, w] if low < 3 else last_forces[low - n + 3][w]
        command[m, w] += gain[w] * (high_force - low_force) / (high - low)


# -- flights ------------------------------------------------------------------------------------

@_kernel
def join_flights(flying: BoolArray, gap: int) -> bool:  # pragma: no cover - compiled
    """Contact of at most ``gap`` samples between two flights of a wheel becomes part of them
    (no chattering), in place; whether any wheel flies."""
    anywhere = False
    for w in range(4):
        last_stop = -1  # end (exclusive) of the previous flight
        for j in range(flying.shape[0]):
            if not flying[j, w]:
                continue
            anywhere = True
            if j > 0 and not flying[j - 1, w]:
                if last_stop >= 0 and j - last_stop <= gap:
                    for k in range(last_stop, j):
                        flying[k, w] = True
            if j + 1 == flying.shape[0] or not flying[j + 1, w]:
                last_stop = j + 1
    return anywhere


@_kernel
def fly_pans(command: FloatArray, pan: FloatArray, pan_rate: FloatArray, flying: BoolArray,
             weights: tuple[float, float], step: float) -> None:  # pragma: no cover - compiled
    """The command of a pan that takes the smooth cubic from take-off to landing (position and
    velocity matched at both ends, kept below the linear path) wherever ``flying``.

    From the sample before each flight to the sample after it, the command becomes
    ``path + w0 path' + w1 path''`` with the derivatives of ``numpy.gradient``.
    """
    n = command.shape[0]
    for w in range(4):
        j = 0
        while j < n:
            if not flying[j, w]:
                j += 1
                continue
            start = j
            while j < n and flying[j, w]:
                j += 1
            before, after = max(start - 1, 0), min(j, n - 1)
            if after > before:
                _fly(command, pan, pan_rate, w, before, after, weights, step)


@_inline
def _fly(command: FloatArray, pan: FloatArray, pan_rate: FloatArray, w: int, before: int,
         after: int, weights: tuple[float, float], step: float
         ) -> None:  # pragma: no cover - compiled
    length = after - before + 1
    duration = (after - before) * step
    p0, p1 = pan[before, w], pan[after, w]
    m0, m1 = pan_rate[before, w] * duration, pan_rate[after, w] * duration
    path = np.empty(length)
    for k in range(length):
        t = k * step / duration
        t2 = t * t
        t3 = t2 * t
        cubic = ((2 * t3 - 3 * t2 + 1) * p0 + (t3 - 2 * t2 + t) * m0
                 + (-2 * t3 + 3 * t2) * p1 + (t3 - t2) * m1)
        path[k] = min(cubic, pan[before + k, w])
    rate = _gradient(path, step)
    accel = _gradient(rate, step)
    for k in range(length):
        command[before + k, w] = path[k] + weights[0] * rate[k] + weights[1] * accel[k]
        # A flight that takes off on this flight's landing sample starts from this path.
        pan[before + k, w] = path[k]
        pan_rate[before + k, w] = rate[k]


@_inline
def _gradient(values: FloatArray, step: float) -> FloatArray:  # pragma: no cover - compiled
    """``numpy.gradient(values, step)`` of at least two samples."""
    n = values.shape[0]
    out = np.empty(n)
    out[0] = (values[1] - values[0]) / step
    out[n - 1] = (values[n - 1] - values[n - 2]) / step
    for k in range(1, n - 1):
        out[k] = (values[k + 1] - values[k - 1]) / (2.0 * step)
    return out


# -- the drive ----------------------------------------------------------------------------------

@_inline
def _advanced(taps: Lanes, y0: Lanes, y1: Lanes, y2: Lanes,
              y3: Lanes) -> Lanes:  # pragma: no cover - compiled
    """Cubic Lagrange interpolation of four consecutive samples (a fractional advance)."""
    return _axpy(taps[0], y0, _axpy(taps[1], y1, _axpy(taps[2], y2, _scale(taps[3], y3))))


@_inline
def _window_at(fade: FloatArray, n: int, k: int) -> float:  # pragma: no cover - compiled
    """Sample ``k`` of the window of ``n`` samples that rises along ``fade``, stays at one
    and falls along ``fade`` reversed (``rigdrive.inverse.cosine_taper``): no array of the
    signal's length."""
    rise = fade.shape[0]
    if k < rise:
        return float(fade[k])
    if k >= n - rise:
        return float(fade[n - 1 - k])
    return 1.0


@_inline
def _fade_into(out: FloatArray, k: int, fade: FloatArray, value: Lanes, centre: float,
               total: Lanes, moment: Lanes) -> tuple[Lanes, Lanes]:  # pragma: no cover
    """``out[:, k] = window[k] * value`` (:func:`_window_at`); the running sums of it and of
    it times ``t``."""
    faded = _scale(_window_at(fade, out.shape[1], k), value)
    for w in range(4):
        out[w, k] = faded[w]
    return _add(total, faded), _axpy(k - centre, faded, moment)


@_inline
def _sums(total: Lanes, moment: Lanes) -> FloatArray:  # pragma: no cover - compiled
    sums = np.empty((2, 4))
    for w in range(4):
        sums[0, w] = total[w]
        sums[1, w] = moment[w]
    return sums


@_kernel
def advance_and_fade(drive: FloatArray, first: int, taps: Lanes, fade: FloatArray,
                     out: FloatArray, out_first: int, count: int
                     ) -> FloatArray:  # pragma: no cover - compiled
    """``out[:, out_first + m] = window * sum_i taps[i] drive[first + m - 1 + i]`` for
    ``m < count`` (a fractional advance by cubic Lagrange taps, then the fade, its window
    made from ``fade`` as :func:`_window_at` does); returns the faded stretch's sums
    ``(2, 4)`` of ``value`` and ``value * t`` (``t`` centred on the whole signal), for the
    trend removal."""
    centre = (out.shape[1] - 1) / 2.0
    total = (0.0, 0.0, 0.0, 0.0)
    moment = (0.0, 0.0, 0.0, 0.0)
    for m in range(count):
        i = first + m - 1
        value = _advanced(taps, _load(drive, i), _load(drive, i + 1), _load(drive, i + 2),
                          _load(drive, i + 3))
        total, moment = _fade_into(out, out_first + m, fade, value, centre, total, moment)
    return _sums(total, moment)


@_kernel
def lowpass_advance_and_fade(x: FloatArray, sections: tuple[Pair, Pair],
                             steady: tuple[tuple[float, float], ...], first: int, taps: Lanes,
                             fade: FloatArray, out: FloatArray, out_first: int,
                             count: int) -> FloatArray:  # pragma: no cover - compiled
    """:func:`zero_phase_four_sections` of ``x`` (in place forward) whose backward pass writes what
    :func:`advance_and_fade` would make of it straight into ``out``; the same sums."""
    n = x.shape[0]
    _four_sections_pass(x, sections, steady, True)
    centre = (out.shape[1] - 1) / 2.0
    zero = (0.0, 0.0, 0.0, 0.0)
    total, moment = zero, zero
    start = _load(x, n - 1)
    z = _steady(steady, 0, start)
    v = _steady(steady, 2, start)
    y1, y2, y3 = zero, zero, zero  # the outputs of the three samples after this one
    for step in range(n):
        j = n - 1 - step
        y, z = _pair(sections[0], _load(x, j), z)
        y, v = _pair(sections[1], y, v)
        m = j - first + 1
        if 0 <= m < count:
            total, moment = _fade_into(out, out_first + m, fade,
                                       _advanced(taps, y, y1, y2, y3), centre, total, moment)
        y3, y2, y1 = y2, y1, y
    return _sums(total, moment)


@_kernel
def window_moments(fade: FloatArray, n: int) -> tuple[float, float, float]:  # pragma: no cover
    """``sum(w)``, ``sum(w t)``, ``sum(w t^2)`` of the window (:func:`_window_at`) of ``n``
    samples, with ``t`` centred on the signal."""
    centre = (n - 1) / 2.0
    m0, m1, m2 = 0.0, 0.0, 0.0
    for k in range(n):
        t = k - centre
        w = _window_at(fade, n, k)
        m0 += w
        m1 += w * t
        m2 += w * t * t
    return m0, m1, m2


@_kernel
def remove_faded_line(out: FloatArray, fade: FloatArray, offset: FloatArray,
                      slope: FloatArray, first: int, stop: int) -> None:  # pragma: no cover
    """``out[r, k] -= window[k] (offset[r] + slope[r] t_k)`` for ``first <= k < stop`` (the
    window of :func:`_window_at`)."""
    n = out.shape[1]
    centre = (n - 1) / 2.0
    for r in range(out.shape[0]):
        for k in range(first, stop):
            out[r, k] -= _window_at(fade, n, k) * (offset[r] + slope[r] * (k - centre))


# -- rig limits ---------------------------------------------------------------------------------

@_inline
def _pan_row(drive: FloatArray, row: int, section: Section, start: tuple[float, float],
             pan: FloatArray) -> None:  # pragma: no cover - compiled
    """The position loop's pan for one drive row (one section from the steady state of the
    row's first sample, as ``sosfilt`` with ``zi = sosfilt_zi * x[0]``)."""
    x0 = drive[row, 0]
    z0, z1 = start[0] * x0, start[1] * x0
    for k in range(drive.shape[1]):
        pan[k], z0, z1 = _row_section(section, drive[row, k], z0, z1)


@_inline
def _row_section(section: Section, x: float, z0: float, z1: float
                 ) -> tuple[float, float, float]:  # pragma: no cover - compiled
    """:func:`_section` of one lane, in the same order of operations: a row alone gives bit
    for bit what it gives among four."""
    y = section[0] * x + z0
    return y, -section[4] * y + (section[1] * x + z1), -section[5] * y + section[2] * x


@_inline
def _pan_four_rows(drive: FloatArray, row: int, section: Section, start: tuple[float, float],
                   pan: FloatArray) -> None:  # pragma: no cover - compiled
    """:func:`_pan_row` for rows ``row .. row + 3`` at once into ``pan`` ``(4, n)``: four
    independent recursions side by side, so that one does not wait for the other."""
    x = (drive[row, 0], drive[row + 1, 0], drive[row + 2, 0], drive[row + 3, 0])
    z0, z1 = _scale(start[0], x), _scale(start[1], x)
    for k in range(drive.shape[1]):
        x = (drive[row, k], drive[row + 1, k], drive[row + 2, k], drive[row + 3, k])
        y, z0, z1 = _section(section, x, z0, z1)
        for lane in range(4):
            pan[lane, k] = y[lane]


@_kernel
def predicted_pans(drive: FloatArray, section: Section, start: tuple[float, float]
                   ) -> FloatArray:  # pragma: no cover - compiled
    """The pan motion ``(rows, n)`` the position loop makes of a drive ``(rows, n)``."""
    out = np.empty(drive.shape)
    row = 0
    while row + 4 <= drive.shape[0]:
        _pan_four_rows(drive, row, section, start, out[row:row + 4])
        row += 4
    for rest in range(row, drive.shape[0]):
        _pan_row(drive, rest, section, start, out[rest])
    return out


@_inline
def _velocity_at(pan: FloatArray, k: int, step: float) -> float:  # pragma: no cover
    """``numpy.gradient(pan, step)[k]``; 0 for a single sample (no motion)."""
    n = pan.shape[0]
    if n < 2:
        return 0.0
    return _gradient_at(k, n, step, pan[max(k - 1, 0)], pan[k], pan[min(k + 1, n - 1)])


@_inline
def _row_motion(pan: FloatArray, k: int, step: float, before: float, now: float
                ) -> tuple[float, float]:  # pragma: no cover - compiled
    """Velocity at ``k + 1`` and acceleration at ``k`` (``numpy.gradient`` of the velocity),
    given the velocity at ``k - 1`` (``before``, unused at ``k = 0``) and at ``k``."""
    n = pan.shape[0]
    after = _velocity_at(pan, k + 1, step) if k + 1 < n else now
    return after, _gradient_at(k, n, step, before, now, after)


@_inline
def _gradient_at(k: int, n: int, step: float, before: float, now: float,
                 after: float) -> float:  # pragma: no cover - compiled
    """``numpy.gradient`` at ``k`` of ``n`` samples, given the samples at ``k - 1``, ``k``
    and ``k + 1`` (those beyond the ends unused)."""
    if k == 0:
        return float((after - now) / step)
    if k == n - 1:
        return float((now - before) / step)
    return float((after - before) / (2.0 * step))


@_inline
def _ring_velocity(ring: FloatArray, k: int, n: int, step: float
                   ) -> float:  # pragma: no cover - compiled
    """:func:`_velocity_at` of the pans kept in ``ring`` (sample ``j`` at ``j % 8``)."""
    if n < 2:
        return 0.0
    return _gradient_at(k, n, step, ring[(k + 7) % 8], ring[k % 8], ring[(k + 1) % 8])


@_kernel
def row_limit_peaks(drive: FloatArray, row: int, section: Section, start: tuple[float, float],
                    step: float, limits: tuple[float, float, float],
                    out: FloatArray) -> None:  # pragma: no cover - compiled
    """For one row of a drive, per quantity (stroke, velocity, acceleration as
    ``rigdrive.inverse.limit_usage`` has them): into ``out`` ``(3, 3)`` the largest
    magnitude, its first sample and how many samples exceed the limit. One pass, the pan
    made as it is needed (eight samples kept), so no array of the row's length is made."""
    n = drive.shape[1]
    out[:] = 0.0
    ring = np.empty(8)
    x0 = drive[row, 0]
    z0, z1 = start[0] * x0, start[1] * x0
    made = 0
    before = now = 0.0
    for k in range(n):
        while made <= min(k + 2, n - 1):
            ring[made % 8], z0, z1 = _row_section(section, drive[row, made], z0, z1)
            made += 1
        if k == 0:
            now = _ring_velocity(ring, 0, n, step)
        after = _ring_velocity(ring, k + 1, n, step) if k + 1 < n else now
        sizes = (abs(drive[row, k]), abs(now),
                 abs(_gradient_at(k, n, step, before, now, after)))
        for q in range(3):
            if sizes[q] > out[q, 0]:
                out[q, 0] = sizes[q]
                out[q, 1] = k
            if sizes[q] > limits[q]:
                out[q, 2] += 1
        before, now = now, after


@_kernel
def over_margin(drive: FloatArray, section: Section, start: tuple[float, float], step: float,
                limits: tuple[float, float, float], margin: float,
                over: BoolArray) -> bool:  # pragma: no cover - compiled
    """``over`` ``(rows, n)``: some magnitude of :func:`row_limit_peaks` exceeds ``margin`` of
    its limit; whether any does."""
    rows, n = drive.shape
    pans = predicted_pans(drive, section, start)
    stroke, velocity, acceleration = margin * limits[0], margin * limits[1], margin * limits[2]
    anywhere = False
    for row in range(rows):
        pan = pans[row]
        before, now = 0.0, _velocity_at(pan, 0, step)
        for k in range(n):
            after, accel = _row_motion(pan, k, step, before, now)
            excess = ((abs(drive[row, k]) > stroke) | (abs(now) > velocity)
                      | (abs(accel) > acceleration))
            over[row, k] = excess
            anywhere |= excess
            before, now = now, after
    return anywhere


@_kernel
def pan_excess(drive: FloatArray, section: Section, start: tuple[float, float], step: float,
               velocity_limit: float, acceleration_limit: float, velocity_excess: FloatArray,
               acceleration_excess: FloatArray, active: BoolArray
               ) -> tuple[float, float]:  # pragma: no cover - compiled
    """Pan velocity and acceleration of a drive ``(4, n)`` (as :func:`row_limit_peaks` has them)
    beyond the limits, signed, ``sign(v) max(|v| - limit, 0)``, into the time-major
    ``(n, 4)`` arrays; ``active`` ``(n,)``: some channel exceeds at that sample. Returns the
    largest excess of each."""
    n = drive.shape[1]
    pans = predicted_pans(drive, section, start)
    largest_v = largest_a = 0.0
    before = (0.0, 0.0, 0.0, 0.0)
    now = (_velocity_at(pans[0], 0, step), _velocity_at(pans[1], 0, step),
           _velocity_at(pans[2], 0, step), _velocity_at(pans[3], 0, step))
    for k in range(n):
        after0, accel0 = _row_motion(pans[0], k, step, before[0], now[0])
        after1, accel1 = _row_motion(pans[1], k, step, before[1], now[1])
        after2, accel2 = _row_motion(pans[2], k, step, before[2], now[2])
        after3, accel3 = _row_motion(pans[3], k, step, before[3], now[3])
        accel = (accel0, accel1, accel2, accel3)
        exceeds = False
        for lane in range(4):
            over_v = max(abs(now[lane]) - velocity_limit, 0.0)
            over_a = max(abs(accel[lane]) - acceleration_limit, 0.0)
            velocity_excess[k, lane] = over_v if now[lane] >= 0.0 else -over_v
            acceleration_excess[k, lane] = over_a if accel[lane] >= 0.0 else -over_a
            if over_v > 0.0 or over_a > 0.0:
                exceeds = True
                largest_v = max(largest_v, over_v)
                largest_a = max(largest_a, over_a)
        active[k] = exceeds
        before, now = now, (after0, after1, after2, after3)
    return largest_v, largest_a


@_inline
def _integrate_zero_phase(x: FloatArray, step: float, section: Section,
                          steady: tuple[float, float],
                          lag: float) -> None:  # pragma: no cover - compiled
    """``x <- sosfiltfilt(section, J(x), axis=0, padtype=None)`` in place, on ``(n, 4)``, ``J``
    the running integral with ``lag`` of the current sample left out: ``step (sum(x[:k + 1])
    - lag x[k])`` (0: to the current sample, 1: to the one before, 0.5: trapezoidal). It
    feeds the forward pass directly."""
    n = x.shape[0]
    running = _scale(step, _load(x, 0))
    total = _scale(1.0 - lag, running)
    z0, z1 = _scale(steady[0], total), _scale(steady[1], total)
    for k in range(n):
        if k > 0:
            current = _scale(step, _load(x, k))
            running = _add(running, current)
            total = _axpy(-lag, current, running)
        y, z0, z1 = _section(section, total, z0, z1)
        _store(x, k, y)
    last = _load(x, n - 1)
    z0, z1 = _scale(steady[0], last), _scale(steady[1], last)
    for k in range(n - 1, -1, -1):
        y, z0, z1 = _section(section, _load(x, k), z0, z1)
        _store(x, k, y)


@_inline
def _lanes_gradient_at(k: int, n: int, step: float, before: Lanes, now: Lanes,
                       after: Lanes) -> Lanes:  # pragma: no cover - compiled
    """:func:`_gradient_at` of four lanes."""
    if k == 0:
        return _scale(1.0 / step, _sub(after, now))
    if k == n - 1:
        return _scale(1.0 / step, _sub(now, before))
    return _scale(0.5 / step, _sub(after, before))


@_inline
def _rate_at(x: FloatArray, k: int, step: float) -> Lanes:  # pragma: no cover - compiled
    """``numpy.gradient(x, step, axis=0)[k]`` of ``(n, 4)`` (``n >= 2``)."""
    n = x.shape[0]
    return _lanes_gradient_at(k, n, step, _load(x, max(k - 1, 0)), _load(x, k),
                              _load(x, min(k + 1, n - 1)))


@_kernel
def limit_correction(velocity_excess: FloatArray, acceleration_excess: FloatArray, step: float,
                     velocity_pass: Section, velocity_steady: tuple[float, float],
                     acceleration_pass: Section, acceleration_steady: tuple[float, float],
                     command_weights: tuple[float, float],
                     command: FloatArray) -> None:  # pragma: no cover - compiled
    """The command ``(n, 4)`` that takes the excesses ``(n, 4)`` of :func:`pan_excess` out:
    the pan change ``-(HP(I(HP(I(a)))) + HP(I(v)))`` (``I`` a running integral, ``HP`` a
    zero-phase high-pass) through the inverse of the position loop,
    ``pan + w0 pan' + w1 pan''`` (derivatives as ``numpy.gradient`` takes them). The
    excesses are overwritten: work space the caller has is faster than fresh memory."""
    n = velocity_excess.shape[0]
    if n < 2:
        command[:] = 0.0
        return
    if n >= 3:
        # numpy.gradient's acceleration at an end sample is half the second difference one
        # sample in, which the correction there moves: what is over at the end is taken out
        # one sample in, twice over (an excess at the ends was left as it was).
        for end, inner in ((0, 1), (n - 1, n - 2)):
            _store(acceleration_excess, inner, _axpy(2.0, _load(acceleration_excess, end),
                                                     _load(acceleration_excess, inner)))
            _store(acceleration_excess, end, (0.0, 0.0, 0.0, 0.0))
    # numpy.gradient of a running integral to the current sample is the mean of that sample
    # and the next (half a sample early), of one to the sample before the mean of that and
    # the current (half a sample late). Taking one of each for the acceleration, and the
    # trapezoidal integral for the velocity, centres the correction on its excess: one
    # sample over is taken out 1/2 there and 1/4 either side, where two integrals to the
    # current sample put 1/2 on the sample before and only 1/4 on it (a pass then took out a
    # third of the excess, and the guard needed twice the passes).
    _integrate_zero_phase(acceleration_excess, step, acceleration_pass, acceleration_steady, 0.0)
    _integrate_zero_phase(acceleration_excess, step, acceleration_pass, acceleration_steady, 1.0)
    _integrate_zero_phase(velocity_excess, step, velocity_pass, velocity_steady, 0.5)
    pan = velocity_excess
    for k in range(n):
        _store(pan, k, _scale(-1.0, _add(_load(pan, k), _load(acceleration_excess, k))))
    w0, w1 = command_weights
    for k in range(n):
        rate = _rate_at(pan, k, step)
        rate_of_rate = _lanes_gradient_at(k, n, step, _rate_at(pan, max(k - 1, 0), step), rate,
                                          _rate_at(pan, min(k + 1, n - 1), step))
        _store(command, k, _axpy(w1, rate_of_rate, _axpy(w0, rate, _load(pan, k))))


@_kernel
def cut_back(alpha: FloatArray, over: BoolArray, half: int,
             factor: float) -> None:  # pragma: no cover - compiled
    """``alpha *= 1 - factor * clip(convolve(over, hanning(2 half + 1), "same"), 0, 1)`` per
    row, in place, in time linear in the length whatever the pattern of ``over``.

    The Hann bump is ``(1 + cos(pi d / half)) / 2`` at offset ``d``, so the convolution is
    half the count of ``over`` within ``half`` samples plus half the real part of
    ``exp(i pi t / half)`` times the window's sum of ``over exp(-i pi j / half)``: prefix
    sums instead of 2 half + 1 products per sample. Where no sample within ``half`` is
    over, ``alpha`` is left exactly as it is.
    """
    rows, n = over.shape
    period = 2 * half
    cosine = np.cos(np.pi * np.arange(period) / half)
    sine = np.sin(np.pi * np.arange(period) / half)
    count = np.zeros(n + 1, dtype=np.int64)
    real = np.zeros(n + 1)
    imaginary = np.zeros(n + 1)
    for row in range(rows):
        for j in range(n):
            o = over[row, j]
            count[j + 1] = count[j] + (1 if o else 0)
            real[j + 1] = real[j] + (cosine[j % period] if o else 0.0)
            imaginary[j + 1] = imaginary[j] - (sine[j % period] if o else 0.0)
        for i in range(n):
            lo, hi = max(i - half, 0), min(i + half + 1, n)
            inside = count[hi] - count[lo]
            if inside == 0:
                continue
            s_re, s_im = real[hi] - real[lo], imaginary[hi] - imaginary[lo]
            phase = i % period
            cut = 0.5 * inside + 0.5 * (cosine[phase] * s_re - sine[phase] * s_im)
            alpha[row, i] *= 1.0 - factor * min(max(cut, 0.0), 1.0)
