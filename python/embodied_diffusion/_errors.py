"""The engine's exceptions. Every error the engine reports is an ``Error`` (with the engine's
message: what was wrong and what to do); catch a subclass to react to one kind."""

import builtins


class Error(Exception):
    """An error the engine reported."""


class InputError(Error, ValueError):
    """A bad argument: a shape, a value out of its domain (a NaN pose, an unknown
    embodiment), an option the engine does not implement. Also a ``ValueError``."""


class WeightsError(Error):
    """The weights file cannot be read or does not match the model (missing or unexpected
    tensors, a bad format, a path that does not exist)."""


class NoAdapterError(Error):
    """No GPU adapter matched, or the adapter refused a device: use ``backend="cpu"``."""


class DeviceError(Error):
    """The GPU device was lost, ran out of memory, or reported an internal error."""


class TimeoutError(Error, builtins.TimeoutError):
    """An inference did not finish within ``timeout_s``. It stays in flight; the engine's
    next call waits for it first. Also the built-in ``TimeoutError``."""
