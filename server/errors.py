"""One exception root for everything the product raises on purpose."""


class TrepError(Exception):
    """Base of every error the console reports to a user (bad input, bad config...)."""


class ConfigError(TrepError):
    """A setting, preset or mode combination is invalid; the message names it."""


class InputFileError(TrepError):
    """An operator-input file is malformed; the message names the row and column."""


class PlantError(TrepError):
    """The plant backend cannot be configured or has faulted."""
