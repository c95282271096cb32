"""The one error type the CLI turns into a single line and exit code 2."""


class FtdError(Exception):
    """Bad input or an unusable environment: the message is shown to the user as is."""
