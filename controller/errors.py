"""One exception tree for the whole product.

Every error says what would have been valid, so a user reading it at the
command line or in a 422 body can fix the input without reading the code.
"""

from __future__ import annotations


class PushlabError(Exception):
    """Base of every error pushlab raises on purpose."""


class ConfigError(PushlabError, ValueError):
    """A robot configuration (TOML) or a model does not validate."""


class GainsError(PushlabError, ValueError):
    """A gain set is incomplete, names an unknown group or is out of bounds."""


class SafetyError(PushlabError):
    """A command was refused for safety (e-stop, disarmed, not finite...)."""


class UsageError(PushlabError, ValueError):
    """An argument or request that parsed but does not make sense (a command-line flag, a
    backend name); the command line prints it and exits with code 2."""


class RequestError(PushlabError, ValueError):
    """A push, a push test or a simulation setting outside what is valid (it says what is)."""
