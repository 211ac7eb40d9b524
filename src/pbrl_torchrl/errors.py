"""The package's user-facing error base, importable without torch.

An error of this kind carries a message meant for the person who ran the command (it names the
key, value or file and what is allowed); ``pbrl`` prints it as one line and exits 2 instead of
showing a traceback.
"""


class PbrlError(Exception):
    """An error whose message is for the user; the CLI prints it as one line."""


class ConfigError(PbrlError, ValueError):
    """A configuration key or value is invalid; the message names it and what is allowed."""


class UnsupportedEnvError(PbrlError, ValueError):
    """An algorithm cannot act in this env (its action or observation kind); the message says what
    it takes."""
