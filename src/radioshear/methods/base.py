"""The one interface of every shape method: ``measure(observation) -> ShapeResult``.

A method subclasses :class:`ShapeMethod`, implements :meth:`ShapeMethod._measure` and is
registered by name (:mod:`radioshear.methods.registry`).  :meth:`ShapeMethod.measure` adds
what every method shares: input checks, timing, and turning any failure into a flagged
result -- a failed fit is a flagged row, never an exception and never a silent number.

Ellipticities are reduced shears g in radioshear's convention (:mod:`radioshear.conventions`).
"""

from __future__ import annotations

import dataclasses
import logging
import math
import time

import numpy as np

from ..errors import Flag
from .domain import NO_DOMAIN, Domain

__all__ = ["ShapeResult", "ShapeMethod", "flag_names", "Domain"]

log = logging.getLogger(__name__)


def flag_names(flag: int) -> str:
    """Readable ``|``-joined names of the bits set in ``flag`` (``"OK"`` for 0)."""
    flag = int(flag)
    if flag == 0:
        return "OK"
    return "|".join(f.name for f in Flag if f.value and flag & f.value)


@dataclasses.dataclass(frozen=True)
class ShapeResult:
    """What a shape method returns for one source.

    Attributes
    ----------
    e1, e2 : float
        Measured ellipticity ê, an estimate of the reduced shear g
        (:mod:`radioshear.conventions`, *Names*); NaN when ``flag`` is non-zero and no
        estimate exists.
    e1_err, e2_err : float
        1-σ uncertainties where the method has them, else NaN.
    weight : float
        Shear weight (0 for flagged sources).
    flag : int
        :class:`radioshear.errors.Flag` bits; 0 = resolved and trusted.
    seconds : float
        Wall time the measurement took.
    extra : dict
        Method-specific diagnostics (floats), e.g. measured size or flux.
    reason : str
        Why a flag was set, in one line, where the method says (e.g. why the observation
        lies outside the method's validated domain); "" otherwise.
    """

    e1: float
    e2: float
    e1_err: float = math.nan
    e2_err: float = math.nan
    weight: float = 1.0
    flag: int = 0
    seconds: float = 0.0
    extra: dict = dataclasses.field(default_factory=dict)
    reason: str = ""

    @property
    def flag_name(self) -> str:
        return flag_names(self.flag)

    @property
    def resolved(self) -> bool:
        return self.flag == 0

    @classmethod
    def failed(cls, flag: Flag, *, seconds: float = 0.0, **extra) -> ShapeResult:
        return cls(e1=math.nan, e2=math.nan, weight=0.0, flag=int(flag), seconds=seconds,
                   extra=dict(extra))


class ShapeMethod:
    """Base class of shape methods.

    Class attributes
    ----------------
    name : str
        Registry name.
    needs_visibilities : bool
        The method reads ``observation.visibilities`` (the harness then provides them).
    domain : Domain
        Where the method is validated (:mod:`radioshear.methods.domain`); every result of
        an observation outside it gets :attr:`Flag.OUTSIDE_DOMAIN` and a ``reason``, its
        values unchanged.  :data:`~radioshear.methods.domain.NO_DOMAIN` (the default):
        a direct measurement with nothing to check.
    """

    name = "base"
    needs_visibilities = False
    #: The method measures shear-field galaxies on the fast visibility path
    #: (:meth:`fast_pointing`) without their visibilities.
    has_fast_path = False
    #: How many observations :meth:`measure_many` profits from at once (1: no batching).
    batch_size = 1
    domain: Domain = NO_DOMAIN

    def measure(self, obs) -> ShapeResult:
        """Measure one source; never raises for a bad source, returns a flagged result."""
        t0 = time.perf_counter()
        problem = self._check(obs)
        if problem is not None:
            log.debug("%s: source %s: %s", self.name, getattr(obs, "source_id", "?"), problem)
            return ShapeResult.failed(Flag.BAD_INPUT, seconds=time.perf_counter() - t0)
        try:
            res = self._measure(obs)
        except Exception as exc:  # noqa: BLE001 - a failed fit is a flagged row
            log.debug("%s: source %s failed: %s", self.name, obs.source_id, exc)
            return self._in_domain(ShapeResult.failed(Flag.MEASUREMENT_FAILED,
                                                      seconds=time.perf_counter() - t0), obs)
        return self._in_domain(self._finish(res, time.perf_counter() - t0), obs)

    def _domain_problem(self, obs, res: ShapeResult) -> str | None:
        """Why ``obs`` lies outside :attr:`domain` (None: inside, or nothing to check);
        a method whose domain includes what it measures (SuperCALS' flux) overrides it."""
        return self.domain.problem(obs)

    def _in_domain(self, res: ShapeResult, obs) -> ShapeResult:
        """``res``, with :attr:`Flag.OUTSIDE_DOMAIN` and the reason added when ``obs`` lies
        outside :attr:`domain`.  No value of ``res`` changes (not even the weight): a
        flagged row simply stops counting as resolved."""
        if not self.domain.trained:
            return res
        reason = self._domain_problem(obs, res)
        if reason is None:
            return res
        log.debug("%s: source %s outside the validated domain: %s", self.name,
                  getattr(obs, "source_id", "?"), reason)
        text = f"outside the validated domain: {reason}"
        return dataclasses.replace(res, flag=int(res.flag) | int(Flag.OUTSIDE_DOMAIN),
                                   reason=f"{res.reason}; {text}" if res.reason else text)

    @staticmethod
    def _finish(res: ShapeResult, seconds: float) -> ShapeResult:
        """``res`` with its time, flagged if it claims success with a non-finite or
        |e| ≥ 1 estimate (shared by :meth:`measure` and batching methods)."""
        if res.flag == 0 and not (math.isfinite(res.e1) and math.isfinite(res.e2)):
            return ShapeResult.failed(Flag.NON_FINITE, seconds=seconds)
        if res.flag == 0 and math.hypot(res.e1, res.e2) >= 1.0:
            return dataclasses.replace(res, flag=int(Flag.MEASUREMENT_FAILED), weight=0.0,
                                       seconds=seconds)
        return dataclasses.replace(res, seconds=seconds)

    def fast_pointing(self, *, uvw_m, freq_hz, sigma, pixel_scale_arcsec: float,
                      image_size: int, extras: bool = False):
        """The method on one pointing's fast visibility path, or None (it has none).

        What it returns has ``draw_noise(rng)`` (one noise realisation of the pointing)
        and ``measure(image, noise) -> (ShapeResult, snr)`` for a sky model (N×N,
        Jy/pixel, phase centre at ``[N//2, N//2]``); see
        :class:`radioshear.methods.lensfit.fieldcells.CellPath`.
        """
        return None

    def measure_many(self, observations) -> list[ShapeResult]:
        """Measure several sources; the same results as :meth:`measure` on each.

        Methods that batch (``batch_size > 1``) override it; ``seconds`` is then each
        source's share of the batch's wall time.
        """
        return [self.measure(obs) for obs in observations]

    def _check(self, obs) -> str | None:
        d = getattr(obs, "dirty", None)
        if d is None or np.ndim(d) != 2 or d.shape[0] != d.shape[1]:
            return "dirty image missing or not square"
        if not np.all(np.isfinite(d)):
            return "dirty image has non-finite pixels"
        p = getattr(obs, "psf", None)
        if p is None or p.shape != (2 * d.shape[0], 2 * d.shape[1]) or \
                not np.all(np.isfinite(p)):
            return "PSF missing, non-finite or not 2N x 2N"
        if self.needs_visibilities and getattr(obs, "visibilities", None) is None:
            return "no visibilities"
        return None

    def _measure(self, obs) -> ShapeResult:  # pragma: no cover - abstract
        raise NotImplementedError

    def __repr__(self) -> str:
        fields = getattr(self, "options", None)
        return f"{type(self).__name__}({fields!r})" if fields is not None else \
            f"{type(self).__name__}()"
