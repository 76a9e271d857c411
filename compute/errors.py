"""Exceptions raised by :mod:`compute`."""

from __future__ import annotations


class ComputeError(Exception):
    """Root of every error raised by :mod:`compute`."""


class DeviceUnavailable(ComputeError):
    """No usable OpenCL device (pyopencl missing, no platform, or the chosen device is absent)."""


class KernelBuildError(ComputeError):
    """An OpenCL program failed to build; carries the program name, the options and the log."""

    def __init__(self, program: str, options: list[str], log: str, device: str = "") -> None:
        self.program = program
        self.options = list(options)
        self.log = log
        self.device = device
        super().__init__(
            f"OpenCL program {program!r} failed to build on {device or 'the device'} "
            f"with options {' '.join(self.options)!r}:\n{log.strip()}"
        )


class InvalidParameter(ComputeError, ValueError):
    """A caller's parameter or input is out of range or malformed (the message names it).

    Raised by every parameter check in :mod:`compute`; a ``ValueError`` too, so callers that caught
    ``ValueError`` keep working, while the edges can tell bad input from internal errors.
    """


class Cancelled(ComputeError):
    """Work stopped at a checkpoint because its caller asked (the ``stop`` callable of a long job said so)."""
