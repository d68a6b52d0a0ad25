"""Errors a user can cause, raised with one message that says what to change."""


class ConfigError(ValueError):
    """A configuration value is invalid; the message names the key, the value and what is allowed."""


class IKError(ConfigError):
    """A circle target is out of the arm's reach (inverse kinematics did not converge)."""


class MenagerieUnavailable(RuntimeError):
    """The Menagerie Panda model could not be found or downloaded."""


class CheckpointError(ConfigError):
    """A checkpoint file is missing, truncated or not a pgnn checkpoint; the message names the file."""


class NonFiniteLossError(RuntimeError):
    """The training loss became NaN or infinite; the message names the epoch and step."""
