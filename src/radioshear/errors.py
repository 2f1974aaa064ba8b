"""Error types and failure flags.

Every error radioshear raises on bad input derives from :class:`RadioshearError` *and* the
matching builtin, so ``except ValueError`` keeps working (the GalSim pattern).  The CLI
prints their message, one line, without a traceback.

Policy
------
* The library names **its own parameters**: ``ConfigError("per_field", 3, ...)`` for a
  keyword argument, ``ConfigError("population.flux_min_ujy", ...)`` for a configuration
  field.  It never names a command-line flag; the CLI maps parameter names to its flags
  (``radioshear.cli``), so a Python caller reads ``per_field`` and a shell user
  ``--per-field``.
* Every error a user can cause is a :class:`RadioshearError` subclass; a bare
  ``ValueError``/``KeyError``/``OSError`` reaching the CLI is a bug.
  ``ConfigError`` -- a parameter or configuration value; ``DataError`` -- input arrays or
  tables of the wrong shape, kind or content; ``DatasetError`` / ``MeasurementSetError``
  -- a directory on disk; ``OutputError`` -- an output that cannot be written (it exists,
  the disk is full, permission denied); ``LayoutError`` -- an array-layout file.
* A failed *measurement* is not an error: it is a result with a :class:`Flag`.
"""

from __future__ import annotations

import enum


class RadioshearError(Exception):
    """Base class of every error radioshear raises on purpose."""


class ConfigError(RadioshearError, ValueError):
    """A configuration value is out of range or of the wrong kind.

    Parameters
    ----------
    name : str
        Dotted name of the parameter, e.g. ``"population.flux_min_ujy"``.
    value : object
        The value that was given.
    expected : str
        What was expected, in words.
    """

    def __init__(self, name: str, value: object, expected: str):
        self.name, self.value, self.expected = name, value, expected
        super().__init__(f"{name} = {value!r}: expected {expected}")


class LayoutError(RadioshearError, ValueError):
    """An array-layout file is missing, unreadable or malformed."""


class DatasetError(RadioshearError, OSError):
    """A dataset directory is missing, incomplete, corrupt or inconsistent."""


class MeasurementSetError(RadioshearError, OSError):
    """A Measurement Set is missing, unreadable or lacks what radioshear needs."""


class DataError(RadioshearError, ValueError):
    """Input data (arrays, tables, records) have the wrong shape, kind or content."""


class OutputError(RadioshearError, OSError):
    """An output cannot be written: it exists, or the disk is full, read-only or denied."""


class Flag(enum.IntFlag):
    """Bit flags of a per-source result; 0 means the value can be trusted."""

    OK = 0
    NO_SIGNAL = 1  # nothing above the noise where the source should be
    MEASUREMENT_FAILED = 2  # the shape algorithm did not converge or raised
    NON_FINITE = 4  # a NaN or inf entered or left the measurement
    CALIBRATION_UNTRUSTED = 8  # too few calibration injections were resolved
    BAD_INPUT = 16  # the observation record is malformed for this method
    OUTSIDE_DOMAIN = 32  # the observation lies outside the method's validated domain
