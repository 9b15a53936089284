"""Learning operators: what turns the error of a rig run into the next drive's correction.

Three operators, chosen by ``IterationSettings.method``:

- ``"adaptive"`` (rigdrive's default, :class:`AdaptiveInverse`): the rig's frequency response
  is *measured*, not assumed, and measured better than the textbook does it. An
  identification run plays two minutes of uncorrelated noise on every actuator, shaped to stay
  inside the rig's limits (:func:`~rigdrive.frf.identification_noise`); then every run's
  drive/response pair is added to it in a leakage-robust local fit of the response
  (:class:`~rigdrive.frf.LocalFrf`, the model file's response its prior), so the operator
  learns the rig at the amplitude the target drives it at, run by run. The first drive and
  every correction are the Tikhonov inverse of that response applied to the error, each
  output's error weighted by the fit's multiple coherence (the share of its response the
  linear fit explains: where lift-off or noise dominate, the step is smaller) and, per
  third-octave band, by the progress made there since the last step (at the noise floor a
  full gain doubles a run's noise). The gain is one; the step covers the control band with
  half-cosine edges a quarter beyond it, because the metrics' band-pass still sees errors
  there. (Measured against a first run that carries the identification noise on top of the
  model's inverse, saving the identification run: on targets of two minutes it was as good
  or worse at every run count, the model's inverse driving the rig far from where the
  target does; see ``benchmarks/bench_convergence.py``. Also measured there: learning from
  the secants between runs instead of the pairs themselves, the local Jacobian along the
  loop's path, ended lower on 6 of 8 held-out merry-go-round draws but higher on 5 of 8
  rough-road draws, up to 11.4 % where pooled pairs reach 4.9 %.)
- ``"frf"`` (:class:`FrfInverse`): the classic method as its textbook has it (RPC): an
  identification run of 120 s of uncorrelated pink noise of 3 mm rms, Welch H1 with 8 s Hann
  segments and 50 % overlap, the Tikhonov inverse (1e-3 of the largest singular value
  squared) as zero-phase FIR filters by overlap-add, the full inverse as the first drive and
  a gain of 0.7; it learns nothing after the identification. The noise is taken back inside
  the rig's limits (:func:`~rigdrive.inverse.project_into_limits`): rigdrive plays nothing
  beyond them.
- ``"model"`` (:class:`ModelInverse`): the paper's operator, the model file's linear inverse.

Operators keep what they learnt as arrays (:meth:`LearningOperator.state`), so a session
stores it and a step resumed from the command line adds only its new pair.
"""

from __future__ import annotations

import abc
from typing import Any

import numpy as np
import numpy.typing as npt
from scipy import fft

from rig_models import RigModel
from rigdrive.errors import InputError
from rigdrive.frf import (
    LOCAL_HALF_WIDTH,
    CrossSpectra,
    FirFilterBank,
    FrequencyFilter,
    LocalFrf,
    identification_noise,
    pink_noise_drive,
    tikhonov_inverse,
)
from rigdrive.inverse import InversionSettings, Inverter, cosine_taper

__all__ = [
    "BAND_ROLL_OFF", "DEFAULT_GAIN", "METHODS", "AdaptiveInverse", "FrfInverse",
    "LearningOperator", "ModelInverse", "make_operator",
]

FloatArray = npt.NDArray[np.float64]
State = dict[str, npt.NDArray[Any]]

#: Width of the correction's half-cosine edges beyond the control band, relative to it.
BAND_ROLL_OFF = 0.25
#: Gain of the adaptive correction per third-octave band and output by the progress made
#: there (:meth:`AdaptiveInverse._band_scheduled`): error power ratios to the previous step.
BAND_PROGRESS = 0.5
BAND_STALL_RATIO = 0.9
BAND_GAIN_FLOOR = 0.5
#: Length (s) of the adaptive method's identification run: two minutes resolve the body's
#: lightly damped modes (a target-length record of 20 s misses them by 25 %).
IDENTIFICATION_SECONDS = 120.0
#: The textbook identification run.
TEXTBOOK_IDENTIFICATION_SECONDS = 120.0
TEXTBOOK_IDENTIFICATION_RMS = 0.003


class LearningOperator(abc.ABC):
    """What turns control-channel accelerations (4, n) into drives (4, n).

    Parameters
    ----------
    model
        The model file's rig.
    settings
        Band and fades.
    """

    #: Seconds of identification run the operator wants before its first drive (0: none).
    identification_seconds: float = 0.0

    def __init__(self, model: RigModel, settings: InversionSettings) -> None:
        self.model = model
        self.settings = settings
        self.fs = float(model.rig.sample_rate)

    def identification_drive(self) -> FloatArray:
        """The drive (4, n) of the identification run (only if :attr:`identification_seconds`).

        Raises
        ------
        InputError
            If the operator wants no identification run.
        """
        raise InputError(f"the {type(self).__name__} needs no identification run")

    def identify(self, drive: FloatArray, response: FloatArray) -> None:  # noqa: B027
        """Take the identification run's measurement; nothing by default.

        Parameters
        ----------
        drive
            The identification drive played (4, n).
        response
            Its control-channel response (4, n).
        """

    @abc.abstractmethod
    def first_drive(self, target: FloatArray) -> FloatArray:
        """The drive (4, n) of the first iteration.

        Parameters
        ----------
        target
            Control-channel target accelerations (4, n).
        """

    def learn(self, drive: FloatArray, response: FloatArray) -> None:  # noqa: B027
        """Take note of one more drive/response pair; nothing by default.

        Parameters
        ----------
        drive
            The drive played (4, n).
        response
            Its control-channel response (4, n).
        """

    @abc.abstractmethod
    def increment(self, error: FloatArray, gain: float,
                  previous_error: FloatArray | None = None) -> FloatArray:
        """The drive increment (4, n) that corrects an error.

        Parameters
        ----------
        error
            Control-channel error ``target - response`` (4, n) of the run stepped from.
        gain
            Gain of the step (the method's, times the policy's scale).
        previous_error
            The error the previous step corrected (None at the first), for operators that
            adapt their gain to the progress made.
        """

    def state(self) -> State:
        """What the operator learnt, as arrays (stored by sessions); empty by default."""
        return {}

    def load_state(self, state: State) -> None:  # noqa: B027
        """Take up what :meth:`state` gave (a resumed session); nothing by default.

        Parameters
        ----------
        state
            Arrays by name.
        """

    @property
    def pairs_learned(self) -> int:
        """How many drive/response pairs :meth:`learn` has taken."""
        return 0

    def describe(self) -> dict[str, Any]:
        """A JSON-ready summary of what the operator learnt (kept per iteration)."""
        return {}

    def _faded(self, values: FloatArray) -> FloatArray:
        return values * cosine_taper(values.shape[1], self.fs, self.settings.taper)


class ModelInverse(LearningOperator):
    """The paper's operator: the model file's linear inverse, whatever the rig does.

    Parameters
    ----------
    model
        The model file's rig.
    settings
        Band and fades.
    """

    def __init__(self, model: RigModel, settings: InversionSettings) -> None:
        super().__init__(model, settings)
        self._inverter = Inverter(model, settings)

    def first_drive(self, target: FloatArray) -> FloatArray:
        return self._inverter.inverse(target, unilateral=False)

    def increment(self, error: FloatArray, gain: float,
                  previous_error: FloatArray | None = None) -> FloatArray:
        return gain * self._inverter.inverse(error, unilateral=False)


class FrfInverse(LearningOperator):
    """The classic operator: the inverse of a frequency response measured once, with pink
    noise, before the first drive (see the module).

    Parameters
    ----------
    model
        The model file's rig (its rate and limits).
    settings
        Band and fades.
    """

    identification_seconds = TEXTBOOK_IDENTIFICATION_SECONDS

    def __init__(self, model: RigModel, settings: InversionSettings) -> None:
        super().__init__(model, settings)
        self._bank: FirFilterBank | None = None
        self._state: State = {}

    def identification_drive(self) -> FloatArray:
        from drivefiles import TimeHistory
        from rig_models import DRIVE_CHANNELS
        from rigdrive.inverse import project_into_limits

        noise = pink_noise_drive(round(self.identification_seconds * self.fs), self.fs,
                                 TEXTBOOK_IDENTIFICATION_RMS, self.settings.band)
        history = TimeHistory(noise, self.fs, DRIVE_CHANNELS, ("m",) * 4)
        return project_into_limits(history, self.model).values

    def identify(self, drive: FloatArray, response: FloatArray) -> None:
        spectra = CrossSpectra.from_pair(drive, response, self.fs)
        self.load_state({"frequencies": spectra.frequencies, "response": spectra.h1()})

    def _inverse(self) -> FirFilterBank:
        if self._bank is None:
            raise InputError("the classic FRF method needs its identification run first")
        return self._bank

    def first_drive(self, target: FloatArray) -> FloatArray:
        return self._faded(self._inverse().apply(self._faded(target)))

    def increment(self, error: FloatArray, gain: float,
                  previous_error: FloatArray | None = None) -> FloatArray:
        return gain * self._faded(self._inverse().apply(self._faded(error)))

    def state(self) -> State:
        return {name: value.copy() for name, value in self._state.items()}

    def load_state(self, state: State) -> None:
        frequencies = np.asarray(state["frequencies"], dtype=np.float64)
        response = np.asarray(state["response"], dtype=np.complex128)
        self._bank = FirFilterBank(frequencies, tikhonov_inverse(response), self.settings.band)
        self._state = {"frequencies": frequencies, "response": response}

    def describe(self) -> dict[str, Any]:
        return {"frf_frequencies": int(self._state["frequencies"].size)} if self._state else {}


class AdaptiveInverse(LearningOperator):
    """rigdrive's operator: the measured response's inverse, weighted by coherence and by
    progress (see the module).

    Parameters
    ----------
    model
        The model file's rig: its limits shape the identification noise, its response is the
        prior of the measured one.
    settings
        Band and fades.
    """

    def __init__(self, model: RigModel, settings: InversionSettings) -> None:
        super().__init__(model, settings)
        low, high = settings.band
        self.estimate_band = (low / (1 + BAND_ROLL_OFF), high * (1 + BAND_ROLL_OFF))
        # The identification record resolves the band's low edge with the fit's window of
        # LOCAL_HALF_WIDTH bins when it lasts 1.5 LOCAL_HALF_WIDTH / low_edge seconds.
        self.identification_seconds = max(IDENTIFICATION_SECONDS,
                                          1.5 * LOCAL_HALF_WIDTH / self.estimate_band[0])
        self._frf: LocalFrf | None = None
        self._identified = False
        self._skipped = 0
        self._filter: FrequencyFilter | None = None
        self._coherence: npt.NDArray[np.float64] | None = None
        low_edge, high_edge = self.estimate_band
        count = int(np.ceil(3 * np.log2(high_edge / low_edge)))
        self._band_edges = np.geomspace(low_edge, high_edge, count + 1)
        self._band_gain = np.ones((4, count))

    def identification_drive(self) -> FloatArray:
        return identification_noise(round(self.identification_seconds * self.fs), self.model,
                                    self.settings.band)

    def identify(self, drive: FloatArray, response: FloatArray) -> None:
        self._local_frf(drive.shape[1]).add(drive, response)
        self._identified = True
        self._filter = None

    def first_drive(self, target: FloatArray) -> FloatArray:
        first: FloatArray = self._faded(
            self.correction_filter().apply(self._faded(target), self.fs))
        return first

    def _local_frf(self, n_samples: int) -> LocalFrf:
        if self._frf is None:
            self._frf = LocalFrf.for_record(n_samples, self.fs, self.estimate_band, self.model)
        return self._frf

    def learn(self, drive: FloatArray, response: FloatArray) -> None:
        """Add the pair to the fit (a record shorter than the fit's window, after a longer
        identification run, adds nothing and is only counted).

        Parameters
        ----------
        drive
            The drive played (4, n).
        response
            Its control-channel response (4, n).
        """
        frf = self._local_frf(drive.shape[1])
        if drive.shape[1] * frf.half_width >= self.fs:
            frf.add(drive, response)
        else:
            self._skipped += 1
        self._filter = None

    def correction_filter(self) -> FrequencyFilter:
        """Error -> drive increment: ``H^+ diag(coherence)`` of the pairs so far.

        Raises
        ------
        InputError
            If no pair was learnt yet.
        """
        if self._filter is None:
            if self._frf is None:
                raise InputError("no drive/response pair learnt yet")
            response, coherence = self._frf.solve()
            inverse = tikhonov_inverse(response)
            self._coherence = coherence
            self._filter = FrequencyFilter(self._frf.frequencies,
                                           inverse * coherence[:, None, :],
                                           self.settings.band, BAND_ROLL_OFF)
        return self._filter

    def increment(self, error: FloatArray, gain: float,
                  previous_error: FloatArray | None = None) -> FloatArray:
        faded = self._faded(error)
        if previous_error is not None:
            faded = self._band_scheduled(faded, self._faded(previous_error))
        step = self.correction_filter().apply(faded, self.fs)
        return gain * self._faded(step)

    def _band_powers(self, values: FloatArray
                     ) -> tuple[npt.NDArray[np.complex128], FloatArray, FloatArray]:
        """``(spectrum, frequencies, power per output and third-octave band)``."""
        spectrum = fft.rfft(values, axis=-1, workers=-1)
        f = np.asarray(np.fft.rfftfreq(values.shape[-1], 1.0 / self.fs), dtype=np.float64)
        edges = self._band_edges
        index = np.clip(np.searchsorted(edges, f) - 1, 0, edges.size - 2)
        power = np.stack([np.bincount(index, np.abs(row) ** 2, minlength=edges.size - 1)
                          for row in spectrum]).astype(np.float64)
        return spectrum, f, power

    def _band_scheduled(self, error: FloatArray, previous: FloatArray) -> FloatArray:
        """``error`` with each output's third-octave bands weighted by the progress made
        there since the previous correction: full gain where the error power fell below
        :data:`BAND_PROGRESS` of what it was, :data:`BAND_GAIN_FLOOR` where it fell by less
        than :data:`BAND_STALL_RATIO` (noise, or what the rig cannot follow), linear in
        between. At the noise floor a gain of one doubles a run's noise power in the next
        run's error; at a half, a third of it is added."""
        spectrum, f, power = self._band_powers(error)
        _, _, before = self._band_powers(previous)
        ratio = power / np.maximum(before, 1e-300)
        gain = np.interp(ratio, (BAND_PROGRESS, BAND_STALL_RATIO), (1.0, BAND_GAIN_FLOOR))
        self._band_gain = gain
        edges = self._band_edges
        centres = np.sqrt(edges[:-1] * edges[1:])
        log_f = np.log(np.maximum(f, edges[0]))
        weights = np.stack([np.interp(log_f, np.log(centres), row) for row in gain])
        scheduled: FloatArray = fft.irfft(spectrum * weights, error.shape[-1], axis=-1,
                                                 workers=-1)
        return scheduled

    @property
    def pairs_learned(self) -> int:
        return (0 if self._frf is None
                else self._frf.pairs - int(self._identified) + self._skipped)

    def state(self) -> State:
        if self._frf is None:
            return {}
        frf = self._frf
        return {"half_width": np.array(frf.half_width), "pairs": np.array(frf.pairs),
                "identified": np.array(self._identified), "skipped": np.array(self._skipped),
                "normal": frf.normal.copy(),
                "right": frf.right.copy(), "response_power": frf.response_power.copy(),
                "bins_seen": frf.bins_seen.copy()}

    def load_state(self, state: State) -> None:
        if not state:
            return
        frf = LocalFrf(self.fs, self.estimate_band, self.model, float(state["half_width"]))
        for name in ("normal", "right", "response_power", "bins_seen"):
            stored = np.asarray(state[name])
            if stored.shape != getattr(frf, name).shape:
                raise InputError(f"stored operator state '{name}' has shape {stored.shape}, "
                                 f"expected {getattr(frf, name).shape}")
            setattr(frf, name, stored.astype(getattr(frf, name).dtype))
        frf.pairs = int(state["pairs"])
        self._frf = frf
        self._identified = bool(state["identified"])
        self._skipped = int(state["skipped"])
        self._filter = None

    def describe(self) -> dict[str, Any]:
        if self._frf is None:
            return {}
        self.correction_filter()
        assert self._coherence is not None
        inside = ((self._frf.frequencies >= self.settings.band[0])
                  & (self._frf.frequencies <= self.settings.band[1]))
        coherence = self._coherence[inside]
        return {"pairs": self._frf.pairs, "coherence_median": float(np.median(coherence)),
                "coherence_min": float(coherence.min()),
                "band_gain_min": float(self._band_gain.min())}


METHODS: tuple[str, ...] = ("adaptive", "frf", "model")
#: The gain each method is run at by default.
DEFAULT_GAIN: dict[str, float] = {"adaptive": 1.0, "frf": 0.7, "model": 0.7}


def make_operator(method: str, model: RigModel, settings: InversionSettings
                  ) -> LearningOperator:
    """The operator of ``method`` (one of :data:`METHODS`).

    Parameters
    ----------
    method
        ``"adaptive"``, ``"frf"`` or ``"model"``.
    model, settings
        The model file's rig; band and fades.

    Raises
    ------
    InputError
        If ``method`` is unknown.
    """
    if method == "adaptive":
        return AdaptiveInverse(model, settings)
    if method == "frf":
        return FrfInverse(model, settings)
    if method == "model":
        return ModelInverse(model, settings)
    raise InputError(f"method must be one of {METHODS}, got {method!r}")
